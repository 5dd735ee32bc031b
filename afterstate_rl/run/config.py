"""The runtime's configuration and the run's, which composes task + algorithm + runtime.

`RunConfig.from_flat` is the one place a flat mapping of keys (YAML presets, `--set key=value`)
becomes a validated config: unknown keys, ill-typed values and inconsistent combinations fail
here, naming the bad value and what is allowed, before any env or network is built.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import functools
import inspect
import io
import textwrap
import tokenize
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from afterstate_rl.envs import TASK_SECTIONS, TASKS, TaskConfig, task_spec
from afterstate_rl.learners import AlgoConfig
from afterstate_rl.learners.algorithms import (
    UnknownVariantError,
    algorithm_spec,
    algorithms,
    readers,
)
from afterstate_rl.learners.algorithms.afterstate import PAINT_MODEL_KEYS
from afterstate_rl.replay.rate_limiter import (
    RateLimiterConfigError,
    SampleToInsertRatio,
)

RUNTIMES = ("local", "ray")
DEFAULT_MODEL_WARMUP = 50
# Keys an earlier version of the config had, and what replaced them (a run folder's config.yaml
# may still hold them: afterstate_rl.run.folder translates those).
RETIRED_KEYS: dict[str, str] = {
    "samples_per_insert": "the Ray runtime's rate limiter holds each learner at updates_per_step × batch_size sampled transitions "
                          "per inserted one: set updates_per_step (the replay ratio of both runtimes), or rate_limiter=false to turn it off",
}


# What other libraries (Stable-Baselines3, CleanRL, RLlib) call a setting, for the "did you mean" of
# an unknown key that spelling alone does not find.
OTHER_LIBRARIES_NAMES: dict[str, list[str]] = {
    "learning_rate": ["actor_lr", "critic_lr", "model_lr"], "lr": ["actor_lr", "critic_lr", "model_lr"],
    "q_lr": ["critic_lr"], "policy_lr": ["actor_lr"], "total_timesteps": ["total_steps"], "n_envs": ["num_envs"],
    "learning_starts": ["warmup_steps"], "gradient_steps": ["updates_per_step"], "train_freq": ["train_every"],
    "ent_coef": ["init_alpha"], "net_arch": ["hidden_sizes"], "buffer_capacity": ["buffer_size"],
    "num_env_runners": ["num_workers"], "train_batch_size": ["batch_size"], "policy_frequency": ["policy_delay"],
}


class ConfigError(ValueError):
    pass


@dataclass(frozen=True)
class RuntimeConfig:
    """How a run is driven (each key's meaning beside it). Step counts are env steps summed over
    all parallel envs.

    updates_per_step is the replay ratio of both runtimes: C/T of Algorithm 1 locally, and on Ray
    the rate limiter holds each learner at updates_per_step × batch_size sampled transitions per
    inserted one (RunConfig.ray_plan).
    """

    runtime: str = "local"  # local (one process) or ray (Ray actors: the ray section's keys)
    total_steps: int = 10_000  # env steps to train for
    seed: int = 0  # the run seed (envs, networks, replay sampling)
    warmup_steps: int = 1_000  # uniform random actions for this many env steps; updates start after them
    updates_per_step: float = 1.0  # gradient updates (model + critic (+ actor)) per env step: the replay ratio
    train_every: int = 1  # the local runtime: vector-env steps between two update phases
    buffer_size: int = 500_000  # replay capacity in transitions
    eval_interval: int = 1_000  # env steps between two evaluations
    eval_episodes: int = 10  # deterministic episodes per evaluation
    log_interval: int = 1_000  # env steps between two metrics rows
    checkpoint_interval: int = 10_000  # env steps between two checkpoints
    keep_checkpoints: int = 2  # checkpoints kept in the run folder (the newest)
    torch_threads: int = 1  # torch threads of each process
    device: str = "cpu"  # the local runtime's learner (and PaintGym renderer): "cpu", "cuda", "cuda:N" or "auto"
    progress: bool = True  # a progress bar

    def __post_init__(self) -> None:
        if self.runtime not in RUNTIMES:
            raise ConfigError(f"runtime={self.runtime!r} is not one of {', '.join(RUNTIMES)}")
        for name in ("total_steps", "train_every", "buffer_size", "eval_interval", "eval_episodes",
                     "log_interval", "checkpoint_interval", "keep_checkpoints", "torch_threads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if not (self.device in ("cpu", "cuda", "auto") or (self.device.startswith("cuda:") and self.device[5:].isdigit())):
            raise ConfigError(f"device={self.device!r} is not one of cpu, cuda, cuda:N, auto")
        if self.warmup_steps < 0:
            raise ConfigError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.warmup_steps >= self.total_steps:
            raise ConfigError(f"warmup_steps={self.warmup_steps} must be < total_steps={self.total_steps}: "
                              "updates start after the warm-up, so this run would never train")
        if not 0 <= self.seed < 2**32:
            raise ConfigError(f"seed must be an integer in [0, 2**32), got {self.seed}")
        if self.updates_per_step <= 0:
            raise ConfigError(f"updates_per_step must be > 0, got {self.updates_per_step}")


@dataclass(frozen=True)
class RayConfig:
    """The Ray runtime's own keys (runtime: ray; refused under runtime: local when changed)."""

    address: str | None = None  # None: start a local Ray instance; "auto", "ray://host:port" or "host:port"
    num_workers: int = 2  # EnvWorker actors
    envs_per_worker: int | None = None  # None: num_envs split over the workers (rounded up)
    # The replay's rate limiter holds each learner at updates_per_step × batch_size sampled transitions
    # per inserted one (the local runtime's updates per env step); off: learners sample as fast as they can.
    rate_limiter: bool = True  # hold each learner at updates_per_step × batch_size sampled transitions per inserted one
    limiter_tolerance: float | None = None  # in sampled transitions; None: twice the smallest deadlock-free band
    # Transitions per insert call of an EnvWorker. The limiter's slack is about chunk_size ×
    # updates_per_step updates (one insert owes that many), so small chunks keep the learners on
    # Algorithm 1's schedule: at 256 the Pendulum policy learner ran ~250 updates behind local.
    chunk_size: int = 64  # transitions per insert call of an env worker
    sample_batches: int = 4  # batches per sample call of a learner
    publish_every: int = 50  # policy learner updates between actor weight publications (to the env workers)
    model_publish_every: int = 4  # model learner updates between model weight publications (to the policy learner)
    model_warmup_updates: int | None = None  # the policy learner starts once a model this trained is published; None: 50, or fewer if the limiter allows fewer
    max_model_lag: int = 8  # the policy learner's model has at least (its own updates − this) model updates
    worker_resource: str | None = None  # a custom Ray resource each EnvWorker needs one unit of
    policy_learner_gpus: float = 0.0  # GPUs (fractional allowed) Ray reserves for the policy learner
    policy_learner_cpus: float = 0.5  # CPUs Ray reserves for the policy learner
    model_learner_gpus: float = 0.0  # GPUs (fractional allowed) Ray reserves for the model learner
    model_learner_cpus: float = 0.5  # CPUs Ray reserves for the model learner
    resource_wait_s: float = 10.0  # how long to wait for the cluster to offer what the actors need
    replay_log: bool = True  # the replay actor's write-ahead log: a restarted replay loses nothing (off: back to the last snapshot)
    replay_shards: int = 1  # replay actors, each with its env workers (worker i: shard i mod N), its log and its share of the capacity

    def __post_init__(self) -> None:
        if self.model_warmup_updates is not None and self.model_warmup_updates < 0:
            raise ConfigError(f"model_warmup_updates must be >= 0 or null, got {self.model_warmup_updates}")
        for name in ("num_workers", "chunk_size", "sample_batches", "publish_every", "model_publish_every", "replay_shards"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if self.envs_per_worker is not None and self.envs_per_worker < 1:
            raise ConfigError(f"envs_per_worker must be >= 1 or null, got {self.envs_per_worker}")
        if self.max_model_lag < self.model_publish_every:
            raise ConfigError(f"max_model_lag={self.max_model_lag} must be >= model_publish_every={self.model_publish_every}: "
                              "a lag below the publication interval can leave the policy learner waiting for a model never published")
        for name in ("policy_learner_gpus", "policy_learner_cpus", "model_learner_gpus", "model_learner_cpus", "resource_wait_s"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")


# The config's sections, each owned by what reads it: the task (with PaintGym's and RecSim's own
# sections inside it), the algorithm, the run, the Ray runtime. Keys are unique across sections,
# so flat keys (`--set batch_size=64`, flat presets) are unambiguous.
SECTIONS: dict[str, type] = {"task": TaskConfig, **{name: cls for name, (cls, _) in TASK_SECTIONS.items()}, "algo": AlgoConfig,
                             "runtime": RuntimeConfig, "ray": RayConfig}
# Where a section's object sits in a RunConfig (the task's sub-sections inside the task's).
SECTION_PATH: dict[str, tuple[str, ...]] = {name: ("task", name) if name in TASK_SECTIONS else (name,) for name in SECTIONS}
_NESTED_FIELDS = ("options", *TASK_SECTIONS)  # fields that are not keys: AlgoConfig's own-key pairs, the task's sub-sections
# Flat key -> section.
KEY_SECTION: dict[str, str] = {}
for _section, _cls in SECTIONS.items():
    for _f in dataclasses.fields(_cls):
        if _f.name in _NESTED_FIELDS:
            continue
        assert _f.name not in KEY_SECTION, f"config key {_f.name} is defined twice"
        KEY_SECTION[_f.name] = _section
RAY_ONLY_KEYS = tuple(k for k, s in KEY_SECTION.items() if s == "ray")


def field_docs(cls: type) -> dict[str, str]:
    """What each field of a section's dataclass means: the comment beside it in the source of the
    class that declares it (the class or a base: AlgoConfig's key sections), or the comment lines
    just above it. The one place a key is explained: `afterstate config` and README's key
    reference read it from there."""
    docs: dict[str, str] = {}
    for declaring in reversed([c for c in cls.__mro__ if dataclasses.is_dataclass(c)]):
        source = textwrap.dedent(inspect.getsource(declaring))
        lines = source.splitlines()
        comments = {tok.start[0]: tok.string.lstrip("#").strip()
                    for tok in tokenize.generate_tokens(io.StringIO(source).readline) if tok.type == tokenize.COMMENT}
        for node in ast.parse(source).body[0].body:
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                line, above = node.lineno, []
                while line - 1 - len(above) in comments and lines[line - 2 - len(above)].lstrip().startswith("#"):
                    above.insert(0, comments[line - 1 - len(above)])
                docs[node.target.id] = comments.get(line) or " ".join(above)
    return docs


def section_keys(section: str) -> list[str]:
    """The flat keys of one section, in declaration order."""
    return [k for k, s in KEY_SECTION.items() if s == section]


def _coerce(key: str, value: Any, annotation: Any) -> Any:
    """`value` (from YAML or a `--set` string) as the field's declared type, or ConfigError."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(annotation) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            return None
        return _coerce(key, value, options[0])
    if origin is dict:
        if isinstance(value, str):
            try:
                value = yaml.safe_load(value)
            except yaml.YAMLError:
                raise ConfigError(f"{key}={value!r} is not a YAML mapping (written {{name: value, ...}})") from None
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise ConfigError(f"{key}={value!r} is not a mapping (written {{name: value, ...}})")
        return dict(value)
    if origin is tuple:
        item_type = typing.get_args(annotation)[0]
        if isinstance(value, str):
            value = [v for v in value.strip("[]() ").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}={value!r} is not a list")
        return tuple(_coerce(key, v, item_type) for v in value)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on", "false", "0", "no", "off"):
            return value.lower() in ("true", "1", "yes", "on")
        raise ConfigError(f"{key}={value!r} is not a boolean (true/false)")
    if annotation is int:
        if isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} is not an integer")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        try:
            return int(str(value).replace("_", ""))
        except ValueError:
            try:
                as_float = float(str(value))
            except ValueError:
                as_float = None
            if as_float is not None and as_float.is_integer():
                return int(as_float)
            raise ConfigError(f"{key}={value!r} is not an integer") from None
    if annotation is float:
        if isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} is not a number")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{key}={value!r} is not a number") from None
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}={value!r} is not a string")
        return value
    raise TypeError(f"unsupported config annotation {annotation} for {key}")


@dataclass(frozen=True)
class RayPlan:
    """The Ray runtime's derived settings (RunConfig.ray_plan).

    envs_per_worker: envs in each EnvWorker's vector env (envs_per_worker, or num_envs split over
        the workers, rounded up); insert_chunk: transitions per insert call (chunk_size rounded up
        to whole vector steps); min_replay_size: transitions before any sample (warm-up or one
        batch); limiter: (sampled transitions per inserted one, tolerance in sampled transitions),
        the first updates_per_step × batch_size, None when the limiter is off; model_lead: model updates the limiter surely allows before the policy learner's
        first; model_warmup: model updates the policy learner waits for.
    """

    envs_per_worker: int
    insert_chunk: int
    min_replay_size: int
    limiter: tuple[float, float] | None
    model_lead: int
    model_warmup: int

    @classmethod
    def of(cls, config: RunConfig) -> RayPlan:
        rt, ray, batch = config.runtime, config.ray, config.algo.batch_size
        envs_per_worker = ray.envs_per_worker or -(-config.task.num_envs // ray.num_workers)
        insert_chunk = -(-ray.chunk_size // envs_per_worker) * envs_per_worker
        limiter = None
        if ray.rate_limiter:
            spi = rt.updates_per_step * batch  # the replay ratio in the limiter's unit: sampled transitions per inserted one
            smallest = (insert_chunk * spi + batch * ray.sample_batches) / 2
            limiter = (spi, 2 * smallest if ray.limiter_tolerance is None else ray.limiter_tolerance)
        k = ray.sample_batches
        model_lead = 2**62 if limiter is None else int(limiter[1] // (batch * k)) * k
        wanted = ray.model_warmup_updates
        return cls(envs_per_worker, insert_chunk, max(rt.warmup_steps, batch), limiter, model_lead,
                   min(DEFAULT_MODEL_WARMUP, model_lead) if wanted is None else wanted)


@dataclass(frozen=True)
class RunConfig:
    task: TaskConfig = field(default_factory=TaskConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    ray: RayConfig = field(default_factory=RayConfig)

    def __post_init__(self) -> None:
        self._refuse_keys_that_do_not_apply()
        candidate_task = task_spec(self.task.env).candidates is not None
        if self.algo.discrete != candidate_task:
            discrete = [name for name, spec in algorithms().items() if spec.discrete]
            if candidate_task:
                raise ConfigError(f"algo={self.algo.algo!r} needs continuous actions; env={self.task.env!r} offers candidate "
                                  f"items to choose from: use one of {', '.join(discrete)}")
            raise ConfigError(f"algo={self.algo.algo!r} chooses among candidate items; env={self.task.env!r} has continuous "
                              f"actions: use one of {', '.join(a for a in algorithms() if a not in discrete)}")
        if self.task.is_paint and self.algo.dynamics_target != "delta":
            raise ConfigError(f"dynamics_target={self.algo.dynamics_target!r} is the state-vector world model's; PaintGym's cVAE "
                              "predicts the next canvas itself")
        if self.task.is_paint and self.algo.imagined_termination == "learned":
            raise ConfigError("imagined_termination='learned' is the vector world model's classifier; PaintGym's episodes end at "
                              "a known step: use known")
        if task_spec(self.task.env).termination_fn is None:  # an env outside this project's tasks: nothing known about its ends
            if self.algo.spec.reads("imagined_termination") and self.algo.imagined_termination == "known":
                raise ConfigError(f"imagined_termination='known' needs the env's termination function, which env={self.task.env!r} "
                                  "(outside this project's tasks) lacks: use learned (a classifier trained with the world model, "
                                  "the default there) or value (V alone values terminal afterstates at zero)")
            if self.algo.mbpo:
                raise ConfigError(f"algo={self.algo.algo!r} rolls its model out through the env's termination function, which "
                                  f"env={self.task.env!r} (outside this project's tasks) lacks")
        if self.algo.mbpo and (self.task.is_paint or task_spec(self.task.env).kind != "vector"):
            raise ConfigError(f"algo={self.algo.algo!r} needs a state-vector task (Pendulum-v1 or a MuJoCo task), not env={self.task.env!r}")
        if self.runtime.runtime == "ray" and self.ray_plan.limiter is not None:
            spi, tolerance = self.ray_plan.limiter
            try:
                SampleToInsertRatio.check(spi, tolerance, self.ray_plan.min_replay_size, self.runtime.buffer_size,
                                          self.ray_plan.insert_chunk, self.algo.batch_size * self.ray.sample_batches)
            except RateLimiterConfigError as exc:
                raise ConfigError(str(exc)) from exc
        gpu_learners = self.runtime.device.startswith("cuda") or self.ray.policy_learner_gpus > 0 or self.ray.model_learner_gpus > 0
        if self.algo.fp32_precision != "ieee" and gpu_learners:
            raise ConfigError(f"fp32_precision={self.algo.fp32_precision!r} is oneDNN's CPU path and does not reach learners on a GPU "
                              f"(device={self.runtime.device!r}, policy_learner_gpus={self.ray.policy_learner_gpus:g}, "
                              f"model_learner_gpus={self.ray.model_learner_gpus:g}); use 'ieee' there")
        if self.runtime.runtime == "ray" and self.runtime.device != "cpu":
            raise ConfigError(f"device={self.runtime.device!r} is the local runtime's; on the Ray runtime each learner runs on "
                              "the device Ray assigns it: set policy_learner_gpus / model_learner_gpus (fractions allowed)")
        wanted = self.ray.model_warmup_updates
        if self.runtime.runtime == "ray" and wanted is not None and wanted > self.ray_plan.model_lead:
            raise ConfigError(f"model_warmup_updates={wanted}: the rate limiter lets the model learner run at most "
                              f"{self.ray_plan.model_lead} updates ahead of the policy learner (limiter_tolerance="
                              f"{self.ray_plan.limiter[1]:g} sampled transitions); lower model_warmup_updates or raise limiter_tolerance")
        if self.task.is_paint and self.algo.critic_input in ("state-latent", "latent"):
            raise ConfigError(f"critic_input={self.algo.critic_input!r} is not available on PaintGym: the cVAE's latent is inferred "
                              "from the next canvas, which imagination does not have; use state-afterstate or afterstate")
        if self.task.num_envs > self.runtime.buffer_size:
            raise ConfigError(f"num_envs={self.task.num_envs} is larger than buffer_size={self.runtime.buffer_size}: one step of "
                              "the vector env would not fit in the replay")
        shards = self.ray.replay_shards
        if shards > self.ray.num_workers:
            raise ConfigError(f"replay_shards={shards} needs at least as many env workers (num_workers={self.ray.num_workers}): "
                              "each shard is fed by its own workers")
        if self.runtime.runtime == "ray" and shards > 1 and self.runtime.buffer_size // shards < self.ray_plan.envs_per_worker:
            raise ConfigError(f"buffer_size={self.runtime.buffer_size} over replay_shards={shards} leaves a shard less than one "
                              f"step of an env worker's {self.ray_plan.envs_per_worker} envs")
        if self.algo.batch_size > self.runtime.buffer_size:
            raise ConfigError(f"batch_size={self.algo.batch_size} is larger than buffer_size={self.runtime.buffer_size}")
        if self.algo.afterstate and self.algo.models == "ground-truth":
            if task_spec(self.task.env).gt_dynamics is None:
                with_gt = [t for t, spec in TASKS.items() if spec.gt_dynamics is not None]
                raise ConfigError(f"models='ground-truth' needs exact models, which env={self.task.env!r} lacks; tasks with them: {', '.join(with_gt)}")

    def _refuse_keys_that_do_not_apply(self) -> None:
        if self.runtime.runtime == "local":
            changed = _changed(self.ray, RayConfig())
            if changed:
                what = ", ".join(f"{k}={v!r}" for k, v in changed.items())
                raise ConfigError(f"{what} would be ignored: {'it applies' if len(changed) == 1 else 'they apply'} to runtime: ray "
                                  "only, and this run is runtime='local'; remove it or add --runtime ray")
        for changed, who in _unused_settings(self.task, self.algo):
            what = ", ".join(f"{k}={v!r}" for k, v in changed.items())
            one = len(changed) == 1
            raise ConfigError(f"{what} would be ignored: {'it applies' if one else 'they apply'} to {who} only, "
                              f"and this run is algo={self.algo.algo!r} on env={self.task.env!r}; remove {'it' if one else 'them'}")

    def section(self, name: str) -> Any:
        """One section's object (`SECTIONS`): self.task.paint for "paint"."""
        obj: Any = self
        for attr in SECTION_PATH[name]:
            obj = getattr(obj, attr)
        return obj

    @functools.cached_property
    def ray_plan(self) -> RayPlan:
        """What the Ray runtime derives from this config, worked out once per config object (and
        carried with it to the actors, which receive the object)."""
        return RayPlan.of(self)

    @classmethod
    def from_flat(cls, values: dict[str, Any]) -> "RunConfig":
        """Build from flat `key: value` pairs (any subset of the keys of the sections)."""
        per_section: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
        values = {**_filled_termination(values), **values}
        own = _algorithm_options(values)
        options = {}
        for key, value in values.items():
            section = KEY_SECTION.get(key)
            if section is None and key in own:  # a key of the algorithm's own (AlgorithmSpec.options)
                options[key] = _coerce(key, value, type(own[key]))
                continue
            if section is None and key in RETIRED_KEYS:
                raise ConfigError(f"{key} is no longer a config key: {RETIRED_KEYS[key]}")
            if section is None:
                close = OTHER_LIBRARIES_NAMES.get(str(key)) or difflib.get_close_matches(str(key), list(KEY_SECTION), n=3, cutoff=0.6)
                hint = f" (did you mean {' or '.join(close)}?)" if close else ""
                raise ConfigError(f"unknown config key {key!r}{hint}; known keys: {', '.join(sorted(KEY_SECTION))}")
            hints = typing.get_type_hints(SECTIONS[section])
            per_section[section][key] = _coerce(key, value, hints[key])
        if options:
            per_section["algo"]["options"] = tuple(options.items())
        try:
            built = {s: SECTIONS[s](**per_section[s]) for s in SECTIONS if s != "task"}
            task = TaskConfig(**per_section["task"], **{name: built.pop(name) for name in TASK_SECTIONS})
            return cls(task=task, **built)
        except ConfigError:
            raise
        except ValueError as exc:  # the sections' own validation
            raise ConfigError(str(exc)) from exc

    def to_flat(self) -> dict[str, Any]:
        flat: dict[str, Any] = {}
        for name in SECTIONS:
            flat.update(self.section_flat(name))
        return flat

    def section_flat(self, name: str) -> dict[str, Any]:
        """One section's keys and values (the algorithm's own keys with algo's)."""
        obj = self.section(name)
        flat = {k: getattr(obj, k) for k in section_keys(name)}
        flat = {k: list(v) if isinstance(v, tuple) else v for k, v in flat.items()}
        if name == "algo":
            flat.update(self.algo.options)
        return flat

    def replace(self, **changes: Any) -> "RunConfig":
        return RunConfig.from_flat({**self.to_flat(), **changes})

    def sections_read(self) -> list[str]:
        """The sections this run reads: the task's own sub-section, and Ray's on the Ray runtime."""
        unread = set(self.task.unread_sections()) | ({"ray"} if self.runtime.runtime != "ray" else set())
        return [name for name in SECTIONS if name not in unread]

def _filled_termination(values: dict[str, Any]) -> dict[str, Any]:
    """imagined_termination=learned where it is not given, the algorithm reads it with a learned
    world model, and the env has no known termination function (an env outside this project's
    tasks); {} otherwise, or where the algorithm or env is unknown (their sections report it)."""
    try:
        spec = algorithm_spec(str(values.get("algo", AlgoConfig.algo)))
        known = task_spec(str(values.get("env", TaskConfig.env))).termination_fn is not None
    except ValueError:
        return {}
    learned_model = str(values.get("models", AlgoConfig.models)) == "learned" and spec.data_model is None
    if "imagined_termination" in values or known or not learned_model or not spec.reads("imagined_termination"):
        return {}
    return {"imagined_termination": "learned"}


def _algorithm_options(values: dict[str, Any]) -> dict[str, Any]:
    """The own keys (name → default) of the algorithm flat `values` name; {} for an unknown one,
    which AlgoConfig reports."""
    try:
        return dict(algorithm_spec(str(values.get("algo", AlgoConfig.algo))).options)
    except UnknownVariantError:
        return {}


def _changed(section: Any, defaults: Any) -> dict[str, Any]:
    """The keys of a section object set away from its defaults, key -> value."""
    return {f.name: getattr(section, f.name) for f in dataclasses.fields(section)
            if f.name not in _NESTED_FIELDS and getattr(section, f.name) != getattr(defaults, f.name)}


def _listed(names: list[str]) -> str:
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def _unused_settings(task: TaskConfig, algo: AlgoConfig) -> list[tuple[dict[str, Any], str]]:
    """Settings changed from their defaults that this algorithm and task would not read: one
    (key -> value, who reads them) per group of keys with the same readers."""
    spec, defaults = algo.spec, AlgoConfig()
    by_readers: dict[str, dict[str, Any]] = {}
    for key in (f.name for f in dataclasses.fields(AlgoConfig) if f.name != "options"):
        value = getattr(algo, key)
        if value != getattr(defaults, key) and not spec.reads(key):
            by_readers.setdefault(_listed(readers(key)), {})[key] = value
    unused = list((changed, who) for who, changed in by_readers.items())
    paint_model = {k: getattr(algo, k) for k in PAINT_MODEL_KEYS if spec.reads(k) and getattr(algo, k) != getattr(defaults, k)}
    if paint_model and not (task.is_paint and algo.learned_models):
        unused.append((paint_model, f"the learned PaintGym world model ({algo.algo} with models=learned on afterstate_rl/PaintGym-v0)"))
    for name, settings in task.unread_sections().items():
        changed = _changed(settings, SECTIONS[name]())
        if changed:
            unused.append((changed, f"env {TASK_SECTIONS[name][1]}"))
    return unused


def keys_that_do_not_apply(values: dict[str, Any]) -> list[str]:
    """The keys of flat `values` (task and algorithm keys, as `RunConfig.from_flat` takes them) that
    the run they describe would not read, which `RunConfig` refuses: e.g. `reward_in_actor=False`
    with `algo=sac`. Raises ConfigError for a value the task or algorithm section itself refuses."""
    sections: dict[str, dict[str, Any]] = {"task": {}, **{name: {} for name in TASK_SECTIONS}, "algo": {}}
    for key, value in values.items():
        section = KEY_SECTION.get(key)
        if section in sections:
            sections[section][key] = _coerce(key, value, typing.get_type_hints(SECTIONS[section])[key])
    try:
        task = TaskConfig(**sections["task"], **{name: SECTIONS[name](**sections[name]) for name in TASK_SECTIONS})
        algo = AlgoConfig(**sections["algo"])
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    return list(dict.fromkeys(k for changed, _ in _unused_settings(task, algo) for k in changed))


def compose_preset(preset: dict[str, Any], overrides: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """Flat keys of a preset with `overrides` on top (later wins), and the preset keys left out.

    A preset's algorithm or task settings belong to the algorithm and task it names: when
    `overrides` choose another `algo` or `env` (e.g. `--algo sac` over a preset for AS-SAC that
    sets `reward_in_actor: false`), the preset's keys the chosen run would not read are dropped
    instead of refused; keys given in `overrides` are never dropped, so `--algo sac --set
    critic_input=afterstate` is still refused by `RunConfig`.
    """
    flat = {**preset, **overrides}
    moved = [k for k in ("algo", "env") if k in overrides and str(overrides[k]) != str(preset.get(k, getattr(
        AlgoConfig() if k == "algo" else TaskConfig(), k)))]
    if not moved:
        return flat, []
    dropped = [k for k in keys_that_do_not_apply(flat) if k in preset and k not in overrides]
    for key in dropped:
        del flat[key]
    return flat, dropped


def read_yaml_config(path: Path) -> dict[str, Any]:
    """The flat keys of a YAML preset or config.yaml, or ConfigError naming the file and the line
    where it is not valid YAML."""
    try:
        document = yaml.safe_load(Path(path).read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path} is not valid YAML{where}: {problem}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path} cannot be read: {exc}") from None
    return flatten_yaml(document, str(path))


def flatten_yaml(document: Any, source: str) -> dict[str, Any]:
    """A YAML preset as flat keys: either flat, or nested under section names (SECTIONS: task,
    paint, recsim, algo, runtime, ray; a task's sub-section may also sit inside `task`)."""
    if document is None:
        return {}
    if not isinstance(document, dict):
        raise ConfigError(f"{source}: expected a mapping of config keys, got {type(document).__name__}")
    flat: dict[str, Any] = {}
    for key, value in document.items():
        if key in SECTIONS and isinstance(value, dict):
            flat.update(flatten_yaml(value, source))
        else:
            flat[key] = value
    return flat


def key_readers(key: str) -> str:
    """Who reads a config key: every run, the algorithms that read it, one task, or the Ray runtime."""
    section = KEY_SECTION[key]
    if section == "algo":
        names = readers(key)
        return "every algorithm" if names == list(algorithms()) else ", ".join(names)
    if section in TASK_SECTIONS:
        return f"env {TASK_SECTIONS[section][1]}"
    return "runtime: ray" if section == "ray" else "every run"


def describe_keys(config: "RunConfig | None" = None, source: dict[str, str] | None = None) -> list[dict[str, str]]:
    """Every config key as rows of section, key, type, default, who reads it and what it means;
    with `config`, also its value there and (`source`: key -> where it was set) where it came from."""
    rows = []
    own = dict(config.algo.spec.options) if config is not None else {}
    flat = config.to_flat() if config is not None else {}
    for section, cls in SECTIONS.items():
        hints, defaults, docs = typing.get_type_hints(cls), cls(), field_docs(cls)
        for key in section_keys(section) + (list(own) if section == "algo" else []):
            default = getattr(defaults, key) if key in hints else own[key]
            kind = hints[key] if key in hints else type(own[key])
            row = {"section": section, "key": key, "type": _type_name(kind), "default": _show(default),
                   "read by": key_readers(key) if key in hints else f"{config.algo.algo} (its own key)",
                   "meaning": docs.get(key, "")}
            if config is not None:
                value = flat[key]
                row["value"] = _show(value)
                row["from"] = (source or {}).get(key, "default")
            rows.append(row)
    return rows


def key_reference_markdown() -> str:
    """README's key reference: every key of every section, as `describe_keys` gives it."""
    lines = ["| section | key | type | default | read by | meaning |", "|---|---|---|---|---|---|"]
    for r in describe_keys():
        cells = [r["section"], f"`{r['key']}`", r["type"].replace("|", "or"), f"`{r['default']}`", r["read by"], r["meaning"]]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def _type_name(annotation: Any) -> str:
    if typing.get_origin(annotation) is tuple:  # written as a YAML list
        return f"list[{_type_name(typing.get_args(annotation)[0])}]"
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(annotation)).replace("NoneType", "null")
    return getattr(annotation, "__name__", None) or str(annotation)


def _show(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(map(str, value)) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {v}" for k, v in value.items()) + "}"
    return "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)
