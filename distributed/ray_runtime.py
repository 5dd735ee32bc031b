"""The distributed runtime: the coordinator (this driver process) and the actors it wires.

Same algorithms, same Agent update calls, same run folder and checkpoint format as the local
runtime; `afterstate eval` reads either. Resources are explicit and fractional (env workers and
the replay 0.25 CPU, learners 0.5, the weight store 0), so 2 workers fit `ray.init(num_cpus=2)`.
Without an `address` a local Ray instance is started and shut down; with one, the run joins
that cluster ("auto", "ray://host:port" or "host:port").
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
from tqdm import tqdm

from afterstate_rl.distributed.checkpoint import latest_checkpoint, load_agent_state, save_checkpoint
from afterstate_rl.distributed.config import RunConfig
from afterstate_rl.distributed.local import EVAL_SEED_OFFSET, NonFiniteEnvError, env_dims, evaluate, open_run_folder
from afterstate_rl.distributed.ray_actors import EnvWorker, Learner, NonFiniteTransitionError, ReplayActor, WeightStore
from afterstate_rl.distributed.canvas_replay import CanvasReplay
from afterstate_rl.distributed.paint_runtime import GRID_IMAGES, paint_evaluate, paint_vector, relative_l2, task_images
from afterstate_rl.distributed.replay import ReplayBuffer, transition_fields
from afterstate_rl.envs.paint import save_grid
from afterstate_rl.envs import make_eval_vector
from afterstate_rl.learners import Policy, build

RESTART = {"max_restarts": -1, "max_task_retries": -1}
POLL_S = 0.5
CALL_TIMEOUT_S = 60.0


def merge_learner_states(policy_part: dict, model_part: dict | None) -> dict:
    """The full Agent.state_dict() from the two learners' parts (the model learner owns the model)."""
    state = dict(policy_part)
    if model_part:
        state.update(model_part)
        state["counters"] = {**policy_part["counters"], "model_updates": model_part.get("counters", {}).get("model_updates", 0)}
    return state


class RayRuntime:
    """Train one agent as Ray actors; `resume=True` continues the run folder's latest checkpoint."""

    def __init__(self, config: RunConfig, run_dir: str | Path, resume: bool = False) -> None:
        self.config, self.run_dir = config, Path(run_dir)
        rt = config.runtime
        torch.set_num_threads(rt.torch_threads)
        self.rng = np.random.default_rng(rt.seed)
        self.paint_images = task_images(config.task, rt.seed) if config.task.is_paint else None
        if self.paint_images is not None:  # PaintGym evaluates on the held-out targets
            self.eval_env = paint_vector(config.task, rt.eval_episodes, self.paint_images.test)
        else:
            self.eval_env = make_eval_vector(config.task, rt.eval_episodes, rt.seed + EVAL_SEED_OFFSET)
        self.obs_dim, self.act_dim = env_dims(self.eval_env)
        self.policy = Policy(config.algo, self.obs_dim, self.act_dim)  # the driver's copy, for evaluation
        self.has_model_learner = "model" in build(config.algo, self.obs_dim, self.act_dim, config.task.spec()).modules()
        self.initial_state: dict | None = None
        self.env_step = 0
        self.next_eval, self.next_log, self.next_checkpoint = rt.eval_interval, rt.log_interval, rt.checkpoint_interval
        self.last_eval: float | None = None
        if resume:
            load_replay = (lambda path: CanvasReplay.load(path, self.paint_images.train)) if self.paint_images is not None else ReplayBuffer.load
            ckpt = latest_checkpoint(self.run_dir, self.meta, load_replay)
            # Prove the state fits before anything is started or written.
            load_agent_state(build(config.algo, self.obs_dim, self.act_dim, config.task.spec()), ckpt)
            self.initial_state = ckpt.agent
            s = ckpt.runtime
            self.env_step = int(s["env_step"])
            self.next_eval, self.next_log = int(s["next_eval"]), int(s["next_log"])
            self.next_checkpoint, self.last_eval = int(s["next_checkpoint"]), s["last_eval"]
        self.metrics = open_run_folder(self.run_dir, config, self.env_step if resume else None)
        self.events: list[dict] = []

    @property
    def meta(self) -> dict[str, Any]:
        return {"algo": self.config.algo.algo, "env": self.config.task.env, "obs_dim": self.obs_dim, "act_dim": self.act_dim}

    # ----- actors --------------------------------------------------------------------------
    def _start_actors(self) -> None:
        c, rt = self.config, self.config.runtime
        flat = c.to_flat()
        roles = ("model", "policy") if self.has_model_learner else ("policy",)
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        self.store = WeightStore.options(**RESTART, scheduling_strategy=here).remote()
        # The replay lives on the driver's node: it restores from snapshots in the run folder.
        paint = c.task.is_paint
        self.replay = ReplayActor.options(**RESTART, scheduling_strategy=here).remote(
            rt.buffer_size, None if paint else transition_fields(self.obs_dim, self.act_dim), c.rate_limiter(), c.min_replay_size,
            roles, rt.seed, str(self.run_dir), flat if paint else None)
        initial = [ray.put(self.initial_state)] if self.initial_state is not None else None
        self.learners = {role: Learner.options(**RESTART).remote(role, flat, self.obs_dim, self.act_dim, self.replay, self.store, initial)
                         for role in roles}
        worker_options: dict[str, Any] = {**RESTART, "scheduling_strategy": "SPREAD"}
        if rt.worker_resource:
            worker_options["resources"] = {rt.worker_resource: 1}
        self.workers = [EnvWorker.options(**worker_options).remote(flat, i, self.replay, self.store) for i in range(rt.num_workers)]
        self.running = {w.run.remote(): f"worker {i}" for i, w in enumerate(self.workers)}
        self.running.update({l.run.remote(): f"{role} learner" for role, l in self.learners.items()})
        self.pids: dict[str, int] = {}

    def _stop_actors(self) -> None:
        # Workers first, while the learners still sample (a rate-limited insert in flight would
        # otherwise wait for them forever); then the learners; then everything is released.
        for group in (self.workers, list(self.learners.values())):
            for actor in group:
                actor.stop.remote()
            names = {f"worker {i}" for i in range(len(self.workers))} if group is self.workers else {f"{r} learner" for r in self.learners}
            refs = [ref for ref, name in self.running.items() if name in names]
            if refs:
                ray.wait(refs, num_returns=len(refs), timeout=CALL_TIMEOUT_S)
        for actor in [*self.workers, *self.learners.values(), self.replay, self.store]:
            ray.kill(actor, no_restart=True)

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
                raise RuntimeError(f"{name} failed: {exc}") from exc

    def _watch(self, bar: tqdm) -> dict[str, Any] | None:
        """One round of stats; logs restarts with what they lost. None if an actor is restarting."""
        try:
            replay = ray.get(self.replay.stats.remote(), timeout=CALL_TIMEOUT_S)
            workers = ray.get([w.stats.remote() for w in self.workers], timeout=CALL_TIMEOUT_S)
            learners = dict(zip(self.learners, ray.get([l.stats.remote() for l in self.learners.values()], timeout=CALL_TIMEOUT_S)))
        except (ray.exceptions.GetTimeoutError, ray.exceptions.RayActorError):
            return None
        if "replay" in self.pids and replay["pid"] != self.pids["replay"]:
            lost = self.env_step - replay["restored_inserted"]
            self._event(bar, "replay restarted", restored_transitions=replay["restored_inserted"], lost_transitions=lost)
        self.pids["replay"] = replay["pid"]
        for i, w in enumerate(workers):
            key = f"worker {i}"
            if key in self.pids and w["pid"] != self.pids[key]:
                self._event(bar, "env worker restarted", worker=i, replay_size=replay["size"], lost_transitions=0)
            self.pids[key] = w["pid"]
        for role, l in learners.items():
            key = f"{role} learner"
            if key in self.pids and l["pid"] != self.pids[key]:
                self._event(bar, f"{role} learner restarted", from_version=l["version"], updates=l["updates"])
            self.pids[key] = l["pid"]
        if not any(e["event"] == "actors placed" for e in self.events):
            self._event(bar, "actors placed", worker_nodes=[w["node"] for w in workers])
        self.env_step = replay["inserted"]
        return {"replay": replay, "workers": workers, "learners": learners}

    # ----- evaluation, checkpoints ----------------------------------------------------------
    def _evaluate(self) -> float | None:
        found = ray.get(self.store.get.remote("actor"), timeout=CALL_TIMEOUT_S)
        if found is None:
            return None
        self.policy.actor.load_state_dict(ray.get(found[1][0]))
        seed = self.config.runtime.seed + EVAL_SEED_OFFSET
        extra: dict[str, Any] = {}
        if self.paint_images is not None:
            returns, targets, canvases = paint_evaluate(self.policy, self.eval_env, self.config.task.episode_steps, seed)
            relative = relative_l2(targets, canvases)
            extra = {"relative_l2": float(relative.mean()), "relative_l2_std": float(relative.std())}
            save_grid(self.run_dir / "eval" / f"step_{self.env_step:012d}.png", targets[:GRID_IMAGES], canvases[:GRID_IMAGES])
        else:
            returns = evaluate(self.policy, self.eval_env, seed)
        self.last_eval = float(returns.mean())
        record = {"env_step": self.env_step, "mean": self.last_eval, "std": float(returns.std()), "returns": returns.tolist(),
                  "actor_version": found[0], **extra}
        (self.run_dir / "eval" / f"step_{self.env_step:012d}.json").write_text(json.dumps(record))
        return self.last_eval

    def save(self) -> Path:
        parts = dict(zip(self.learners, ray.get([l.state.remote() for l in self.learners.values()], timeout=CALL_TIMEOUT_S)))
        agent_state = merge_learner_states(parts["policy"], parts.get("model"))
        runtime_state = {"env_step": self.env_step, "next_eval": self.next_eval, "next_log": self.next_log,
                         "next_checkpoint": self.next_checkpoint, "last_eval": self.last_eval, "runtime": "ray"}

        def write_replay(path: Path) -> None:
            ray.get(self.replay.save.remote(str(path.resolve())), timeout=CALL_TIMEOUT_S)

        return save_checkpoint(self.run_dir, self.env_step, self.meta, agent_state, runtime_state, write_replay,
                               self.config.runtime.keep_checkpoints)

    # ----- the loop ------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        rt = self.config.runtime
        started = not ray.is_initialized()
        if started:
            if rt.address is None:
                ray.init(num_cpus=os.cpu_count() or 2, include_dashboard=False)
            else:
                ray.init(address=rt.address)
        bar = tqdm(total=rt.total_steps, initial=self.env_step, unit="step", disable=not rt.progress, dynamic_ncols=True)
        window = (time.perf_counter(), self.env_step, 0)
        returns: list[float] = []
        try:
            self._start_actors()
            stats = None
            while True:
                time.sleep(POLL_S)
                self._check_finished()
                seen = self._watch(bar)
                if seen is None:
                    continue
                stats = seen
                bar.update(self.env_step - bar.n)
                for w in stats["workers"]:
                    returns.extend(w["episode_returns"])
                finished = self.env_step >= rt.total_steps
                evaluated = False
                if self.env_step >= self.next_eval or finished:
                    value = self._evaluate()
                    if value is not None:
                        evaluated = True
                        bar.write(f"step {self.env_step}: eval return {value:.1f} over {rt.eval_episodes} episodes")
                    while self.next_eval <= self.env_step:
                        self.next_eval += rt.eval_interval
                if self.env_step >= self.next_log or evaluated or finished:
                    window = self._log(stats, window, returns, evaluated)
                    returns = []
                    while self.next_log <= self.env_step:
                        self.next_log += rt.log_interval
                    last = self.metrics.rows[-1]
                    bar.set_postfix({"sps": f"{last['env_steps_per_s']:.0f}", "ups": f"{last['updates_per_s']:.0f}",
                                     "eval": "-" if self.last_eval is None else f"{self.last_eval:.1f}"}, refresh=False)
                if self.env_step >= self.next_checkpoint or finished:
                    self.save()
                    while self.next_checkpoint <= self.env_step:
                        self.next_checkpoint += rt.checkpoint_interval
                if finished:
                    break
            self._stop_actors()
        finally:
            bar.close()
            self.metrics.flush()
            if started:
                ray.shutdown()
        return self.metrics.rows[-1] if self.metrics.rows else {}

    def _log(self, stats: dict, window: tuple[float, int, int], returns: list[float], evaluated: bool) -> tuple[float, int, int]:
        now = time.perf_counter()
        policy = stats["learners"]["policy"]
        elapsed = max(now - window[0], 1e-9)
        replay = stats["replay"]
        row: dict[str, Any] = {
            "env_step": self.env_step, "updates": policy["updates"], "wall_time": now,
            "env_steps_per_s": (self.env_step - window[1]) / elapsed, "updates_per_s": (policy["updates"] - window[2]) / elapsed,
            "train_return": float(np.mean(returns)) if returns else None, "eval_return": self.last_eval if evaluated else None,
            "replay_size": replay["size"], "replay_blocked_insert_s": replay["blocked_insert_s"],
            "replay_blocked_sample_s": replay["blocked_sample_s"],
            "workers_blocked_s": float(sum(w["blocked_s"] for w in stats["workers"])),
        }
        for role, l in stats["learners"].items():
            row[f"{role}_updates"] = l["updates"]
            row[f"{role}_learner_blocked_s"] = l["blocked_s"]
            row[f"{role}_samples_per_insert"] = replay["samples_per_insert"].get(role)
            row.update(l["losses"])
        self.metrics.append(row)
        self.metrics.flush()
        return now, self.env_step, policy["updates"]
