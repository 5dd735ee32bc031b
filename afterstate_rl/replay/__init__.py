"""Replay storage: the flat ring and the canvas ring (chosen by the task's storage spec), the
sample-to-insert rate limiter and the replay actor's write-ahead log."""

from afterstate_rl.replay.buffer import (
    ReplayBuffer,
    load_replay,
    make_replay,
    transition_fields,
)

__all__ = ["ReplayBuffer", "load_replay", "make_replay", "transition_fields"]
