"""Samples-per-insert rate limiting, as Reverb's SampleToInsertRatio, with several consumers.

Each consumer (the model learner, the policy learner) must sample `samples_per_insert`
transitions per transition inserted, within ± `tolerance` sampled transitions. Inserting is
refused while any consumer is too far behind; a consumer's sampling is refused while it is too
far ahead. Only transitions inserted after the first `min_size` count, so warm-up data is not
owed updates (as in Algorithm 1, where updates start after warm-up). Pure Python: the replay
actor wraps it, tests drive it directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field


class RateLimiterConfigError(ValueError):
    pass


@dataclass
class SampleToInsertRatio:
    samples_per_insert: float  # transitions sampled per transition inserted, per consumer
    min_size: int  # no sampling below this many stored transitions
    tolerance: float  # the band, in sampled transitions, either side of the exact ratio
    consumers: tuple[str, ...]
    inserts: int = 0
    samples: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.samples = {c: self.samples.get(c, 0) for c in self.consumers}

    @staticmethod
    def check(samples_per_insert: float, tolerance: float, min_size: int, capacity: int, insert_chunk: int, sample_chunk: int) -> None:
        """Refuse settings that can deadlock, naming the numbers that make them do so.

        Both sides can be blocked at once iff 2·tolerance < insert_chunk·spi + sample_chunk:
        then the insert side waits for samples and the sample side for inserts, forever.
        """
        if min_size > capacity:
            raise RateLimiterConfigError(f"the minimum replay size to sample ({min_size}) is above the replay capacity ({capacity}): sampling would never start")
        if samples_per_insert <= 0:
            raise RateLimiterConfigError(f"samples_per_insert must be > 0, got {samples_per_insert}")
        needed = (insert_chunk * samples_per_insert + sample_chunk) / 2
        if tolerance < needed:
            raise RateLimiterConfigError(
                f"rate limiter tolerance {tolerance:g} sampled transitions is too small for inserts of {insert_chunk} transitions "
                f"at {samples_per_insert:g} samples per insert and samples of {sample_chunk} transitions: it can deadlock; "
                f"it must be at least ({insert_chunk}·{samples_per_insert:g} + {sample_chunk})/2 = {needed:g}")

    def _counted(self, inserts: int) -> int:
        return max(0, inserts - self.min_size)

    def can_insert(self, n: int, size: int) -> bool:
        if size < self.min_size:
            return True
        owed = self._counted(self.inserts + n) * self.samples_per_insert
        return all(owed - s <= self.tolerance for s in self.samples.values())

    def can_sample(self, consumer: str, n: int, size: int) -> bool:
        if size < self.min_size:
            return False
        owed = self._counted(self.inserts) * self.samples_per_insert
        return owed - (self.samples[consumer] + n) >= -self.tolerance

    def ratio(self, consumer: str) -> float | None:
        counted = self._counted(self.inserts)
        return self.samples[consumer] / counted if counted else None
