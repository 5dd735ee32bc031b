"""The Ray runtime's actors in one table (README, Architecture: the data flow), each a thin wrapper
around the same objects the local runtime composes (a file each: env_worker.py, replay_actor.py,
learner_actors.py, weight_store.py):

    EnvWorker ×N (a TaskKind collector) --Chunks--> ReplayActor (a replay) --Batches--> LearnerActor ×2
    model LearnerActor (ModelLearner) --model weights--> policy LearnerActor (PolicyLearner) --actor weights--> EnvWorkers

An algorithm with a data model (its spec's `data_model`: a model refitted on the whole replay that
supplies imagined transitions) has a DataModelActor in place of the model LearnerActor; it reads
the whole replay at each fit and serves the policy LearnerActor imagined batches from its buffer:

    ReplayActor --contents--> DataModelActor --imagined Batches, model weights--> policy LearnerActor

With `replay_shards` = N > 1 the replay is N ReplayActors ("replay <k>"): env worker i inserts
into shard i mod N, and each learner's sample call draws from all of them (replay_shards.py).

A reward the task trains alongside the agent (the task kind's `learned_reward`) lives in one
learner (`learner_actors.reward_owner`): the model learner where the algorithm has one, else
the policy learner. The owner recomputes each sampled batch's rewards with it, steps it once per
update of its own, keeps it in its full state (so restarts and checkpoints carry it), and
publishes the target weights that pay rewards as "reward" (before its model, at every
publication). Env workers load them for the rewards they store and report; a policy learner
that does not own the reward recomputes its batches' rewards with them.

Weights travel through a WeightStore: a publisher hands it a CPU state dict with a version (the
publisher's update count), the store `ray.put`s it once (so the store, which outlives learner
restarts, owns the object) and consumers receive the ref and fetch it only when the version is
newer than theirs.

Model freshness: the policy learner makes no update until the model learner has published a
model trained for `model_warmup_updates` updates, and before its update p it holds a model with
at least p − `max_model_lag` updates, waiting for a newer publish if need be; the lag it saw
(its updates minus its model's) is in its stats.

Every actor is created with `max_restarts=-1, max_task_retries=-1`: Ray restarts a dead actor by
calling its constructor again with the same arguments and re-runs its interrupted `run` call.
Each constructor therefore recovers its own state, and none from an object-store argument Ray
may have freed: the replay actor from the newest snapshot plus its write-ahead log (replay_log),
a learner from the newest full state in the WeightStore (every `publish_every` updates; also on
disk, for a resumed driver), an env worker from what the replay holds (a new chunk-id epoch,
the warm-up already done, seeds derived from the replay's count).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


from afterstate_rl.distributed.env_worker import EnvWorker
from afterstate_rl.distributed.learner_actors import DataModelActor, LearnerActor
from afterstate_rl.distributed.replay_actor import ReplayActor
from afterstate_rl.distributed.replay_shards import replay_shards, shard_of_worker
from afterstate_rl.distributed.resources import REPLAY_CPUS, WORKER_CPUS
from afterstate_rl.distributed.weight_store import WeightStore
from afterstate_rl.run.config import RunConfig


@dataclass(frozen=True)
class ActorEntry:
    """One actor of a Ray-runtime run, as start, stop, restart detection, events and the
    resource checks know it.

    name: as errors, events and resource checks say it ("weight store", "replay" (or
        "replay <k>", shard k of several), "model learner", "policy learner", "env worker <i>").
    kind: "store", "replay", "learner" or "worker": the group it starts and stops with (the
        replay's shards, replay_shards.py, are one "replay" entry each).
    actor_class: the @ray.remote class; args: its constructor's arguments (peers by their Ray
        name, never a handle: a restart calls the constructor again with them).
    request: Ray resources in units, e.g. {"CPU": 0.25} or a learner's {"CPU": 0.5, "GPU": 1}.
    on_driver_node: pinned to the driver's node (the replay restores from the run folder's
        snapshots there; the weight store writes the learners' states there).
    """

    name: str
    kind: str
    actor_class: Any = field(repr=False)
    args: tuple = field(repr=False)
    request: dict[str, float]
    on_driver_node: bool

    @property
    def role(self) -> str:
        """A learner's role ("model" or "policy"); "" for the others."""
        return self.name.split()[0] if self.kind == "learner" else ""


def actor_name(run_id: str, name: str) -> str:
    """The Ray name of a run's actor (ray.get_actor finds it): unique to the run, as a sweep runs several on one cluster."""
    return f"afterstate-{run_id}-{name.replace(' ', '-')}"


def actor_table(config: RunConfig, run_dir: str = "", run_id: str = "run") -> list[ActorEntry]:
    """Every actor of a Ray-runtime run of `config`, in the order they start: the weight store,
    the replay's shards, the learners (a data model's actor before the policy learner that samples its
    buffer), the env workers. `run_dir` and `run_id` only fill the constructors' arguments. A
    learner is given every shard's name, an env worker its own shard's."""
    rt, algo = config.ray, config.algo
    shards = replay_shards(config)
    peer_of = {role: actor_name(run_id, name) for role, name in (("store", "weight store"), ("model", "model learner"))}
    peer_of["replay"] = tuple(actor_name(run_id, s.name) for s in shards)
    roles = ("model", "policy") if algo.has_model_learner else ("policy",)
    data_model = algo.spec.data_model is not None
    consumers = ("policy",) if data_model else roles  # a data model reads the whole replay at each fit, outside the limiter
    table = [ActorEntry("weight store", "store", WeightStore, (run_dir,), {}, True),
             *(ActorEntry(s.name, "replay", ReplayActor, (config, consumers, run_dir, s.index), {"CPU": REPLAY_CPUS}, True) for s in shards)]
    for role in roles:
        request = {"CPU": getattr(rt, f"{role}_learner_cpus"), "GPU": getattr(rt, f"{role}_learner_gpus")}
        if role == "model" and data_model:
            cls, args = DataModelActor, (config, peer_of["replay"], peer_of["store"])
        else:
            cls, args = LearnerActor, (role, config, peer_of["replay"], peer_of["store"], *((peer_of["model"],) if data_model else ()))
        table.append(ActorEntry(f"{role} learner", "learner", cls, args, request, False))
    worker = {"CPU": WORKER_CPUS, **({rt.worker_resource: 1.0} if rt.worker_resource else {})}
    table += [ActorEntry(f"env worker {i}", "worker", EnvWorker, (config, i, peer_of["replay"][shard_of_worker(i, len(shards))],
                                                                 peer_of["store"]), dict(worker), False)
              for i in range(rt.num_workers)]
    return table


def actor_requests(config: RunConfig) -> dict[str, dict[str, float]]:
    """Every actor's Ray resource request in a Ray-runtime run of `config`, by name (actor_table):
    "env worker <i>" ({"CPU": 0.25} and one unit of `worker_resource` if set), "replay" or each
    "replay <k>" ({"CPU": 0.25}), "<role> learner" (`<role>_learner_cpus`, `<role>_learner_gpus`; the model
    learner only for algorithms with learned models or a data model); the weight store asks for nothing."""
    return {e.name: dict(e.request) for e in actor_table(config) if e.request}


def driver_node_actors(config: RunConfig) -> tuple[str, ...]:
    """The names of the actors pinned to the driver's node."""
    return tuple(e.name for e in actor_table(config) if e.on_driver_node)
