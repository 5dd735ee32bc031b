"""The distributed runtime: the coordinator (this driver process) and the actors it wires.

Same learners, same task kind, same run folder and checkpoint format as the local runtime;
`afterstate eval` reads either. Resources are explicit and fractional (env workers and the
replay 0.25 CPU, learners `*_learner_cpus` and `*_learner_gpus`, the weight store 0), so 2
workers fit `ray.init(num_cpus=2)`; a request the cluster cannot hold fails within
`resource_wait_s`, naming what is missing. Without an `address` a local Ray instance is started
and shut down; with one, the run joins that cluster ("auto", "ray://host:port" or "host:port").
"""

from __future__ import annotations

import errno
import json
import os
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
from tqdm import tqdm  # the type of the run loop's bar

from afterstate_rl.distributed.actor_common import learner_state_path
from afterstate_rl.distributed.actor_table import ActorEntry, actor_name, actor_requests, actor_table, driver_node_actors
from afterstate_rl.distributed.learner_actors import reward_owner
from afterstate_rl.distributed.replay_shards import merge_stats, replay_shards
from afterstate_rl.distributed.resources import ResourceError, check_address, check_resources, placement_bundles
from afterstate_rl.envs import NonFiniteTransitionError, task_kind
from afterstate_rl.learners import build, configure_torch, make_policy
from afterstate_rl.learners.agent_state import merge_states, split_state
from afterstate_rl.replay.buffer import load_replay
from afterstate_rl.run.checkpoint import latest_checkpoint, list_checkpoints, load_agent_state, save_checkpoint
from afterstate_rl.run.config import RunConfig
from afterstate_rl.run.folder import EVAL_SEED_OFFSET, check_resumable, checkpoint_meta, open_run_folder, write_evaluation
from afterstate_rl.run.interrupts import NodeLostError, NonFiniteEnvError
from afterstate_rl.run.loop import run_loop
from afterstate_rl.run.memory import check_memory
from afterstate_rl.run.schedule import Schedule
from afterstate_rl.run.storage import RunStore, run_location

RESTART = {"max_restarts": -1, "max_task_retries": -1}
POLL_S = 0.5
CALL_TIMEOUT_S = 60.0


def _start_failure(name: str, exc: Exception) -> None:
    """Raise what made an actor's constructor fail (a GPU it cannot use, ...): ResourceError if it was one."""
    reason = next((line.split("ResourceError:", 1)[1].strip() for line in str(exc).splitlines() if "ResourceError:" in line), None)
    if reason is not None:
        raise ResourceError(f"{name} could not start: {reason}") from None
    raise RuntimeError(f"{name} could not start: {exc}") from exc


def _raise_write_failure(exc: ray.exceptions.RayTaskError) -> None:
    """The OSError of a write that failed in an actor (a full disk), raised as the driver's own so
    that the run loop reports it as a failed write; nothing for other failures."""
    if isinstance(exc.cause, OSError):
        raise exc.cause from None


class RayRuntime:
    """Train one agent as Ray actors; `resume=True` continues the run folder's latest checkpoint."""

    def __init__(self, config: RunConfig, run_dir: str | Path, resume: bool = False, run_store: RunStore | None = None) -> None:
        if run_store is None:  # a path or a store URI (afterstate_rl.run.storage): the actors write the local copy, on this node
            run_dir, run_store = run_location(run_dir, resume)
        # Absolute before any actor sees it: an actor's working directory is not the driver's.
        self.config, self.run_dir, self.run_store = config, Path(run_dir).resolve(), run_store
        rt = config.runtime
        check_address(config.ray.address, config.ray.resource_wait_s)  # before anything is made: an unreachable cluster leaves no folder
        configure_torch(rt.torch_threads)
        self.kind = task_kind(config.task, rt.seed)
        check_memory(self.kind, rt.buffer_size, config.ray_plan.envs_per_worker, dataset_copies=2)  # the driver's and the replay actor's, one node
        self.eval_env = self.kind.make_eval_env(rt.eval_episodes, rt.seed + EVAL_SEED_OFFSET)
        self.reward = self.kind.learned_reward()  # the eval env's: loaded from its owner's (reward_owner) before each evaluation
        self.reward_owner = reward_owner(config)
        self.roles = ("model", "policy") if config.algo.has_model_learner else ("policy",)
        self.initial_parts: dict[str, dict] | None = None  # a resumed run's learner states, by role
        self.resumed: dict | None = None  # what a resume restored, for events.jsonl
        self.env_step = 0
        self.wall_before = 0.0  # seconds this run trained before the checkpoint it resumed from
        self.schedule = Schedule.of(rt)
        self.last_eval: float | None = None
        if resume:
            storage = self.kind.storage(config.ray_plan.envs_per_worker)
            # Every shard's snapshot must load (the replay actors restore from them).
            shards = replay_shards(config)
            ckpt = latest_checkpoint(self.run_dir, self.meta,
                                     lambda path: [load_replay(s.in_checkpoint(path.parent) / path.name, storage) for s in shards])
            agent = build(config.algo, self.kind.obs_shape, self.kind.act_dim, self.kind.spec)
            load_agent_state(agent, ckpt)  # proves the state fits before anything is started or written
            self.initial_parts = self._newer_learner_states(agent, ckpt)
            if self.reward is not None and "reward" not in self.initial_parts[self.reward_owner]:
                self.initial_parts[self.reward_owner]["reward"] = ckpt.runtime["wgan"]
            self.resumed = {"checkpoint": ckpt.path.name, "checkpoint_policy_updates": int(ckpt.agent["counters"]["policy_updates"]),
                            **{f"{role}_updates": int(part["counters"][f"{role}_updates"]) for role, part in self.initial_parts.items()}}
            self.policy = agent.policy
            s = ckpt.runtime
            self.env_step = int(s["env_step"])
            self.schedule.load_state_dict(s)
            self.last_eval = s["last_eval"]
            self.wall_before = float(s.get("wall_time", 0.0))
            check_resumable(self.run_dir, config, self.env_step)
        else:
            self.policy = make_policy(config.algo, self.kind.obs_shape, self.kind.act_dim, self.kind.spec)  # the driver's copy, for evaluation
        self.lock, self.metrics = open_run_folder(self.run_dir, config, self.env_step if resume else None)
        self.started = time.perf_counter()
        self.events: list[dict] = []

    @property
    def meta(self) -> dict[str, Any]:
        return checkpoint_meta(self.config, self.kind)

    def _newer_learner_states(self, agent: Any, ckpt: Any) -> dict[str, dict]:
        """Each learner's state (by role): the checkpoint's, or the one it last published to the
        run folder when that one is newer (a driver killed after the checkpoint)."""
        policy_part, model_part = split_state(ckpt.agent)
        parts = {"policy": policy_part, "model": model_part}
        for role in self.roles:
            path = learner_state_path(self.run_dir, role)
            if not path.is_file():
                continue
            try:
                newer = torch.load(path, map_location="cpu", weights_only=True)
                if newer["counters"][f"{role}_updates"] > parts[role]["counters"][f"{role}_updates"]:
                    learner_part = {k: v for k, v in newer.items() if k != "reward"}  # the learned reward's state is not the agent's
                    candidate = merge_states(*(learner_part if r == role else parts[r] for r in ("policy", "model")))
                    agent.load_state_dict(candidate)  # proves it fits this agent
                    parts[role] = newer
            except Exception as exc:  # a foreign or damaged file: the checkpoint's state is used, and said so
                print(f"afterstate: {path} is not usable ({type(exc).__name__}: {exc}); resuming the {role} learner from {ckpt.path}")
        return {role: parts[role] for role in self.roles}

    # ----- actors --------------------------------------------------------------------------
    def resource_requests(self) -> dict[str, dict[str, float]]:
        """Every actor's Ray resource request, by the name errors and events use (actor_table.actor_table)."""
        return actor_requests(self.config)

    def _options(self, entry: ActorEntry, placed: Any, driver_node: str) -> dict[str, Any]:
        """An actor's Ray options: its table entry's request and name; in a sweep's placement group
        its bundle, else the driver's node for the pinned actors and a spread for the env workers."""
        request = dict(entry.request)
        options: dict[str, Any] = {**RESTART, "name": actor_name(self.run_id, entry.name), "num_cpus": request.pop("CPU", 0.0),
                                   "num_gpus": request.pop("GPU", 0.0), **({"resources": request} if request else {})}
        if placed:
            options["scheduling_strategy"] = placed(entry.name)
        elif entry.on_driver_node:
            options["scheduling_strategy"] = NodeAffinitySchedulingStrategy(driver_node, soft=False)
        elif entry.kind == "worker":
            options["scheduling_strategy"] = "SPREAD"
        return options

    def _placement(self) -> Any:
        """actor name -> its scheduling strategy inside the placement group this driver runs in
        (`afterstate sweep` reserves one per run: `resources.placement_bundles`), or None outside one."""
        from ray.util.placement_group import get_current_placement_group
        from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

        group = get_current_placement_group()
        if group is None:
            return None
        _, index = placement_bundles(self.resource_requests(), {}, driver_node_actors(self.config))
        return lambda name: PlacementGroupSchedulingStrategy(group, placement_group_bundle_index=index.get(name, 0),
                                                             placement_group_capture_child_tasks=False)

    def _start_actors(self) -> None:
        check_resources(self.resource_requests(), self.config.ray.resource_wait_s)
        # Actors find each other by name (actor_table.actor_name), unique to this run: a sweep runs several on one cluster.
        self.run_id = uuid.uuid4().hex[:12]
        self.table = actor_table(self.config, str(self.run_dir), self.run_id)
        placed = self._placement()
        self.driver_node = ray.get_runtime_context().get_node_id()
        self.actors: dict[str, Any] = {}

        def start(kinds: tuple[str, ...]) -> None:
            for entry in (e for e in self.table if e.kind in kinds):
                self.actors[entry.name] = entry.actor_class.options(**self._options(entry, placed, self.driver_node)).remote(*entry.args)

        start(("store", "replay"))
        self.store = self.actors["weight store"]
        self.shards = replay_shards(self.config)
        self.replays = [self.actors[s.name] for s in self.shards]
        if self.initial_parts is not None:  # the store owns the resumed state: a learner restarted at any moment finds it
            ray.get([self.store.publish.remote(f"{role}_state", int(part["counters"][f"{role}_updates"]), part)
                     for role, part in self.initial_parts.items()], timeout=CALL_TIMEOUT_S)
        start(("learner",))
        self.learners = {e.role: self.actors[e.name] for e in self.table if e.kind == "learner"}
        for name in (e.name for e in self.table if e.kind in ("replay", "learner")):
            try:  # constructed, or the reason it could not be
                ray.get(self.actors[name].stats.remote(), timeout=CALL_TIMEOUT_S)
            except ray.exceptions.RayActorError as exc:
                _start_failure(name, exc)
        if not list_checkpoints(self.run_dir):
            # A checkpoint at step 0 (empty replay, initial learners), before any worker collects: a
            # driver killed before the first scheduled one resumes from it, the replay's log and the
            # learners' newest states.
            self.save()
        start(("worker",))
        self.workers = [self.actors[e.name] for e in self.table if e.kind == "worker"]
        self.running = {self.actors[e.name].run.remote(): e.name for e in self.table if e.kind in ("worker", "learner")}
        self.pids: dict[str, int] = {}
        self.collected: dict[int, int] = {}  # per worker: transitions collected, all its incarnations, at the last poll

    def _stop_actors(self, graceful: bool = True) -> None:
        # Workers first, while the learners still sample (a rate-limited insert in flight would
        # otherwise wait for them forever); then the learners; then everything is released.
        # After a failure nothing is waited for.
        for kind in ("worker", "learner") if graceful else ():
            names = {e.name for e in self.table if e.kind == kind}
            for name in names:
                self.actors[name].stop.remote()
            refs = [ref for ref, name in self.running.items() if name in names]
            if refs:
                ray.wait(refs, num_returns=len(refs), timeout=CALL_TIMEOUT_S)
        for actor in self.actors.values():
            ray.kill(actor, no_restart=True)

    def _await_workers(self) -> None:
        workers = {e.name for e in self.table if e.kind == "worker"}
        refs = [ref for ref, name in self.running.items() if name in workers]
        if refs:
            ray.wait(refs, num_returns=len(refs), timeout=CALL_TIMEOUT_S)

    def _event(self, bar: tqdm, kind: str, **detail: Any) -> None:
        record = {"time": time.time(), "env_step": self.env_step, "event": kind, **detail}
        self.events.append(record)
        with open(self.run_dir / "events.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        bar.write(f"[{kind}] " + ", ".join(f"{k}={v}" for k, v in detail.items()))

    def _check_finished(self) -> None:
        done, _ = ray.wait(list(self.running), num_returns=len(self.running), timeout=0)
        for ref in done:
            name = self.running.pop(ref)
            try:
                ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                if isinstance(exc.cause, NonFiniteTransitionError) or "NonFiniteTransitionError" in str(exc):
                    path = self.save()
                    raise NonFiniteEnvError(f"{exc.cause if exc.cause else exc}; the run stopped and checkpoint {path} "
                                            f"holds the replay and weights up to env step {self.env_step}") from None
                _raise_write_failure(exc)
                raise RuntimeError(f"{name} failed: {exc}") from exc
            except ray.exceptions.RayActorError as exc:
                if self.stats is None:
                    _start_failure(name, exc)
                reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise NodeLostError(f"the {name} died and Ray cannot restart it ({reason})") from None

    def _replay_stats(self) -> dict[str, Any]:
        """The replay's stats, over all its shards (replay_shards.merge_stats)."""
        return merge_stats(ray.get([r.stats.remote() for r in self.replays], timeout=CALL_TIMEOUT_S))

    def _watch(self, bar: tqdm) -> dict[str, Any] | None:
        """One round of stats; logs restarts with what they lost. None if an actor is restarting."""
        began = time.monotonic()
        try:
            # Workers before the replay: what a worker saw acknowledged must be in the replay polled after it.
            workers = ray.get([w.stats.remote() for w in self.workers], timeout=CALL_TIMEOUT_S)
            replay = self._replay_stats()
            learners = dict(zip(self.learners, ray.get([l.stats.remote() for l in self.learners.values()], timeout=CALL_TIMEOUT_S)))
            store = ray.get(self.store.stats.remote(), timeout=CALL_TIMEOUT_S)
        except (ray.exceptions.GetTimeoutError, ray.exceptions.RayActorError):
            self.unreachable_since = self.unreachable_since or began
            self._check_nodes()
            return None
        self.unreachable_since = None
        if "weight store" in self.pids and store["pid"] != self.pids["weight store"]:
            # Until each learner publishes again, consumers get the states it read back from the run folder.
            self._event(bar, "weight store restarted", restored_states=store["restored"])
        self.pids["weight store"] = store["pid"]
        if store["write_error"] is not None:  # a learner's state the store could not write to the run folder
            path, reason = store["write_error"]
            raise OSError(errno.EIO, f"{reason} (a learner's newest state, written by the weight store)", path)
        # Transitions a worker had acknowledged that the replay does not hold: lost by the replay (0 with its log).
        replay["lost_acknowledged"] = int(sum(max(0, w["acknowledged_total"] - replay["inserted_by_source"].get(i, 0))
                                              for i, w in enumerate(workers)))
        for shard, part in zip(self.shards, replay["shards"]):
            if shard.name in self.pids and part["pid"] != self.pids[shard.name]:
                self._event(bar, "replay restarted", **({"shard": shard.index} if shard.count > 1 else {}),
                            restored_snapshot=part["restored_snapshot"], restored_from_log=part["restored_inserted"] - part["restored_snapshot"],
                            restored_transitions=part["restored_inserted"], lost_transitions=replay["lost_acknowledged"])
            self.pids[shard.name] = part["pid"]
        for i, w in enumerate(workers):
            key = f"env worker {i}"
            if key in self.pids and w["pid"] != self.pids[key]:
                # What the dead incarnation collected (at the last poll) against what reached the replay from it.
                seen = self.collected.get(i, w["inserted_base"])
                self._event(bar, "env worker restarted", worker=i, replay_size=replay["size"],
                            lost_transitions_at_least=max(0, seen - w["inserted_base"]))
            self.pids[key] = w["pid"]
            self.collected[i] = w["collected_total"]
        for role, l in learners.items():
            key = f"{role} learner"
            if key in self.pids and l["pid"] != self.pids[key]:
                lost = l["lost_updates"] or (0, 0)
                self._event(bar, f"{role} learner restarted", restored_updates=l["restored_updates"], updates=l["updates"],
                            lost_updates_min=lost[0], lost_updates_max=lost[1])
            self.pids[key] = l["pid"]
        if not any(e["event"] == "actors placed" for e in self.events):
            short = {n: n[:12] for n in {w["node"] for w in workers} | {l["node"] for l in learners.values()}}  # as `ray status` abbreviates
            self._event(bar, "actors placed", worker_nodes=[short[w["node"]] for w in workers],
                        learners={role: {"node": short[l["node"]], "device": l["device"]} for role, l in learners.items()})
        if replay["inserted"] < self.env_step:  # never silently: the metrics would rewind
            self._event(bar, "env step went back", from_step=self.env_step, to_step=replay["inserted"])
        self.env_step = replay["inserted"]
        return {"replay": replay, "workers": workers, "learners": learners}

    def _check_nodes(self) -> None:
        """NodeLostError once an actor has been out of reach for `resource_wait_s` and a node that
        held some of the run's actors is dead: Ray restarts them elsewhere where the cluster has
        room (a restart is an event, the run goes on), and a run whose actors cannot come back
        stops instead of waiting for ever."""
        now = time.monotonic()
        if now - self.unreachable_since < self.config.ray.resource_wait_s or self.stats is None:
            return
        dead = {n["NodeID"]: n.get("NodeManagerAddress", "?") for n in ray.nodes() if not n["Alive"]}
        held = {**{e.name: self.driver_node for e in self.table if e.on_driver_node},
                **{f"env worker {i}": w["node"] for i, w in enumerate(self.stats["workers"])},
                **{f"{role} learner": l["node"] for role, l in self.stats["learners"].items()}}
        lost: dict[str, list[str]] = {}
        for name, node in held.items():
            if node in dead:
                lost.setdefault(node, []).append(name)
        if lost:
            nodes = "; ".join(f"node {node[:12]} ({dead[node]}), which held {', '.join(names)}" for node, names in lost.items())
            raise NodeLostError(f"Ray lost {nodes}: its raylet is gone, and {now - self.unreachable_since:.0f} s later those actors "
                                f"have not restarted on another node (none offers what they need)")

    # ----- evaluation, checkpoints ----------------------------------------------------------
    def _learner_states(self) -> dict[str, dict]:
        return dict(zip(self.learners, ray.get([l.state.remote() for l in self.learners.values()], timeout=CALL_TIMEOUT_S)))

    def _evaluate(self, states: dict[str, dict] | None) -> float:
        """Evaluate the policy learner's actor as it is now, or as in `states` (the checkpoint
        written at this step), so an evaluation and a checkpoint of one step agree."""
        if states is not None:
            version, actor = int(states["policy"]["counters"]["policy_updates"]), states["policy"]["actor"]
        else:
            version, actor = ray.get(self.learners["policy"].current_weights.remote(), timeout=CALL_TIMEOUT_S)
        self.policy.actor.load_state_dict(actor)
        if self.reward is not None:  # the eval env pays the rewards its owner's discriminator gives
            owner = self.reward_owner
            reward = states[owner]["reward"] if states is not None else ray.get(self.learners[owner].reward_state.remote(),
                                                                                 timeout=CALL_TIMEOUT_S)
            self.reward.load_state_dict(reward)
        evaluation = self.kind.evaluate(self.policy.act_deterministic, self.eval_env, self.config.runtime.seed + EVAL_SEED_OFFSET)
        record = write_evaluation(self.run_dir, f"step_{self.env_step:012d}", self.kind, evaluation,
                                  env_step=self.env_step, actor_version=version)
        self.last_eval = record["mean"]
        return self.last_eval

    def wall_time(self) -> float:
        """Seconds since the run started, summed over its resumed parts."""
        return self.wall_before + time.perf_counter() - self.started

    def save(self, states: dict[str, dict] | None = None, stats: dict | None = None) -> Path:
        parts = states if states is not None else self._learner_states()
        stats = stats if stats is not None else getattr(self, "stats", None)  # the newest poll's
        agent_parts = {role: {k: v for k, v in part.items() if k != "reward"} for role, part in parts.items()}
        agent_state = merge_states(agent_parts["policy"], agent_parts.get("model"))
        runtime_state = {"env_step": self.env_step, **self.schedule.state_dict(), "last_eval": self.last_eval, "runtime": "ray",
                         "wall_time": self.wall_time()}
        if "reward" in parts.get(self.reward_owner, {}):  # where the local runtime keeps it too
            runtime_state["wgan"] = parts[self.reward_owner]["reward"]
        if stats is not None:  # every counter, for the record (a resume restores the learners' own from agent_state)
            runtime_state["counters"] = json.dumps({
                "replay": {k: stats["replay"][k] for k in ("inserted", "samples", "inserted_by_source", "consumer_updates", "duplicates_dropped")},
                "workers": [{k: w[k] for k in ("collected_total", "epoch", "version")} for w in stats["workers"]],
                "learners": {role: {"updates": l["updates"], "model_version": l.get("model_version")} for role, l in stats["learners"].items()}})

        def write_replay(path: Path) -> int:
            """Every shard's snapshot, at once; the transitions they hold together."""
            targets = [str(s.in_checkpoint(path.parent).resolve() / path.name) for s in self.shards]
            try:
                return int(sum(ray.get([r.save.remote(t) for r, t in zip(self.replays, targets)], timeout=CALL_TIMEOUT_S)))
            except ray.exceptions.RayTaskError as exc:
                _raise_write_failure(exc)
                raise

        return save_checkpoint(self.run_dir, self.env_step, self.meta, agent_state, runtime_state, write_replay,
                               self.config.runtime.keep_checkpoints)

    # ----- the phases the run loop drives ------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Train to `total_steps` (afterstate_rl.run.loop: the actors move the run on, the driver
        polls them); returns the last metrics row."""
        address = self.config.ray.address
        started = not ray.is_initialized()
        if started:
            if address is None:  # a new local instance, even where a cluster runs on this machine (ray.init would join it)
                ray.init(address="local", num_cpus=os.cpu_count() or 2, include_dashboard=False)
            else:
                ray.init(address=address)
        try:
            return run_loop(self)
        finally:
            if started:
                ray.shutdown()

    def start(self) -> None:
        self.window, self.returns, self.settled, self.stats = (time.perf_counter(), self.env_step, 0), [], False, None
        self.unreachable_since: float | None = None  # since when an actor has not answered a poll
        self._start_actors()
        if self.resumed is not None:
            replay = self._replay_stats()
            self._event(self.bar, "resumed", **self.resumed, restored_snapshot=replay["restored_snapshot"],
                        restored_from_log=replay["restored_inserted"] - replay["restored_snapshot"])

    def advance(self) -> bool:
        """One poll of the actors; False while one restarts, or while the last chunks land."""
        time.sleep(POLL_S)
        self._check_finished()
        stats = self._watch(self.bar)
        if stats is None:
            return False
        self.stats = stats
        if self.env_step >= self.config.runtime.total_steps and not self.settled:
            # The workers stop on their own at total_steps; their last chunks in flight land
            # first, so the final row and checkpoint count every transition collected.
            self._await_workers()
            self.settled = True
            return False
        for w in stats["workers"]:
            self.returns.extend(w["episode_returns"])
        return True

    def checkpoint_states(self) -> dict[str, dict]:
        return self._learner_states()

    def evaluate(self, states: dict[str, dict] | None) -> float:
        return self._evaluate(states)

    def log(self, evaluated: bool) -> dict[str, Any]:
        self.window = self._log(self.stats, self.window, self.returns, evaluated)
        self.returns = []
        return self.metrics.rows[-1]

    def stop(self, failed: bool) -> None:
        self._stop_actors(graceful=not failed)

    def _log(self, stats: dict, window: tuple[float, int, int], returns: list[float], evaluated: bool) -> tuple[float, int, int]:
        now = time.perf_counter()
        policy = stats["learners"]["policy"]
        elapsed = max(now - window[0], 1e-9)
        replay = stats["replay"]
        row: dict[str, Any] = {
            "env_step": self.env_step, "updates": policy["updates"], "wall_time": self.wall_time(),
            "env_steps_per_s": (self.env_step - window[1]) / elapsed, "updates_per_s": (policy["updates"] - window[2]) / elapsed,
            "train_return": float(np.mean(returns)) if returns else None, "eval_return": self.last_eval if evaluated else None,
            "replay_size": replay["size"], "replay_duplicates_dropped": replay["duplicates_dropped"],
            "replay_lost_acknowledged": replay["lost_acknowledged"],
            "workers_collected": int(sum(w["collected_total"] for w in stats["workers"])),
            "replay_blocked_insert_s": replay["blocked_insert_s"],
            "replay_blocked_sample_s": replay["blocked_sample_s"], "replay_busy_fraction": replay["busy_fraction"],
            "workers_blocked_s": float(sum(w["blocked_s"] for w in stats["workers"])),
            "workers_busy_fraction": float(np.mean([w["busy_fraction"] for w in stats["workers"]])),
            "workers_blocked_fraction": float(np.mean([w["blocked_fraction"] for w in stats["workers"]])),
        }
        for role, l in stats["learners"].items():
            row[f"{role}_updates"] = l["updates"]
            row[f"{role}_learner_blocked_s"] = l["blocked_s"]
            row[f"{role}_learner_busy_fraction"] = l["busy_fraction"]
            row[f"{role}_learner_blocked_fraction"] = l["blocked_fraction"]
            row[f"{role}_learner_update_cpu_fraction"] = l["update_cpu_s"] / l["wall_s"]  # of busy: the rest was waiting for a core
            row[f"{role}_samples_per_insert"] = replay["samples_per_insert"].get(role)
            row.update(l["losses"])
        if "reward_version" in policy:  # a learned reward the model learner trains: the version the policy's rewards came from
            row["policy_reward_version"] = policy["reward_version"]
        if "model_lag_mean" in policy:
            row["model_lag_mean"], row["model_lag_max"] = policy["model_lag_mean"], policy["model_lag_max"]
        model = stats["learners"].get("model", {})
        if "fits" in model:  # a model learner that refits on the whole replay: its fits, and how far the replay has moved past the newest one's data
            row["model_fits"], row["model_fit_lag_env_steps"] = model["fits"], model["model_fit_lag_env_steps"]
        self.metrics.append(row)
        self.metrics.flush()
        return now, self.env_step, policy["updates"]
