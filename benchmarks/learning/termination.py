"""The learned termination classifier (`imagined_termination: learned`) on transitions it never
trained on: fresh episodes of the run's own env, played by the trained policy (exploring, as the
replay was collected) and by uniform random actions (which fall far more often), scored against
the env's own `terminated` flags (time-limit truncations are not terminations).

Per run folder, at its latest checkpoint: the confusion counts, precision and recall of the
classifier P(d | s₁) > 0.5 on the true next states, and for a task with a known termination
function the same for it (a check of the scoring: it should be exact).

    python -m benchmarks.learning.termination runs/termination-cpu/as-sac-learnedterm-Hopper-v5-s* \
        --episodes 20 --random-episodes 200 --json benchmarks/results/termination_heldout.json
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from afterstate_rl.run.checkpoint import latest_checkpoint, load_agent_state
from afterstate_rl.run.folder import checkpoint_meta, read_run_config
from afterstate_rl.envs import task_kind
from afterstate_rl.learners import build

from benchmarks.harness import finish, parse, parser

SOURCES = ("policy", "random")


def counted(transitions: int, tp: int, fp: int, fn: int) -> dict:
    """The confusion counts with their precision and recall (None where undefined)."""
    return {"transitions": transitions, "terminations": tp + fn, "tp": tp, "fp": fp, "fn": fn,
            "precision": tp / (tp + fp) if tp + fp else None, "recall": tp / (tp + fn) if tp + fn else None}


def scores(predicted: np.ndarray, terminated: np.ndarray) -> dict:
    return counted(len(terminated), int((predicted & terminated).sum()), int((predicted & ~terminated).sum()),
                   int((~predicted & terminated).sum()))


def held_out(run_dir: Path, episodes: dict[str, int], seed: int) -> dict:
    config = read_run_config(run_dir)
    if config.algo.imagined_termination != "learned":
        raise SystemExit(f"{run_dir}: imagined_termination={config.algo.imagined_termination!r}, not learned")
    kind = task_kind(config.task, config.runtime.seed)
    ckpt = latest_checkpoint(run_dir, checkpoint_meta(config, kind), None)
    agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
    load_agent_state(agent, ckpt)
    model = agent.model_learner.model.eval()
    known = kind.spec.termination_fn  # None where the task has no known function
    env = gym.make(config.task.env, **config.task.env_kwargs)
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng(seed)
    result = {"run": str(run_dir), "checkpoint": ckpt.path.name, "env": config.task.env}
    for source in SOURCES:
        next_obs, flags = [], []
        for episode in range(episodes[source]):
            obs, _ = env.reset(seed=seed + episode)
            done = False
            while not done:
                if source == "policy":
                    action = agent.policy.act(np.asarray(obs, dtype=np.float32)[None], deterministic=False)[0]
                else:
                    action = rng.uniform(-1.0, 1.0, size=low.shape)
                obs, _, terminated, truncated, _ = env.step(low + (action + 1.0) * 0.5 * (high - low))
                next_obs.append(obs)
                flags.append(terminated)
                done = terminated or truncated
        states = torch.as_tensor(np.asarray(next_obs), dtype=torch.float32)
        truth = np.asarray(flags, dtype=bool)
        with torch.no_grad():
            result[source] = scores(model.terminal(states).numpy() > 0.5, truth)
            if known is not None:
                result[f"{source}_known_function"] = scores(known(states).float().numpy() > 0.5, truth)
    env.close()
    return result


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("runs", nargs="+", type=Path, help="run folders trained with imagined_termination: learned")
    p.add_argument("--episodes", type=int, default=20, help="episodes of the trained policy per run")
    p.add_argument("--random-episodes", type=int, default=200, help="episodes of random actions per run (short: they fall early)")
    p.add_argument("--seed", type=int, default=10_000, help="the first episode's reset seed (never a training seed's range)")
    args = parse(p, argv, __spec__.name)
    episodes = {"policy": 1, "random": 2} if args.tiny else {"policy": args.episodes, "random": args.random_episodes}
    rows = [held_out(run, episodes, args.seed) for run in args.runs]
    print("| run | source | transitions | terminations | precision | recall | known function: precision / recall |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        for source in SOURCES:
            s, k = r[source], r.get(f"{source}_known_function")
            fmt = lambda v: "-" if v is None else f"{v:.3f}"
            known = f"{fmt(k['precision'])} / {fmt(k['recall'])}" if k else "-"
            print(f"| {Path(r['run']).name} | {source} | {s['transitions']} | {s['terminations']} | {fmt(s['precision'])} | "
                  f"{fmt(s['recall'])} | {known} |")
    total = {}
    for source in SOURCES:
        t = total[source] = counted(*(sum(r[source][key] for r in rows) for key in ("transitions", "tp", "fp", "fn")))
        per_run = [r[source]["recall"] for r in rows if r[source]["recall"] is not None]
        t["recall_per_run_mean"], t["recall_per_run_std"] = (float(np.mean(per_run)), float(np.std(per_run))) if per_run else (None, None)
    print(f"all runs: {total}")
    return finish(args, {"tiny": args.tiny, "episodes": episodes, "runs": rows, "total": total})


if __name__ == "__main__":
    main()
