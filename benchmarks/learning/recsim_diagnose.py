"""RecSim's final agents against the greedy-affinity oracle, and the reward model's noise floor.

For every RecSim run folder of an `afterstate sweep` (configs/sweeps/recsim-cpu.yaml), from its
final checkpoint, acting greedily on --episodes fresh evaluation users: how often the agent
picks the oracle's item (argmax ⟨e_u, e_i⟩), the click probability it gives away per step, and the
scale of Q against its spread over the candidates. Beside it, the lowest reward-model loss any
model can reach (clicks are Bernoulli: the click-noise floor, in the model's normalised units).

    python -m benchmarks.learning.recsim_diagnose runs/recsim-cpu --json runs/recsim-cpu/diagnosis.json
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from afterstate_rl.report import find_run_folders
from benchmarks.harness import finish, parse, parser


def _mean_std(values: list[float]) -> str:
    a = np.asarray(values, float)
    return f"{a.mean():.2f} ± {a.std():.2f}"


def reward_noise_floor(samples: int = 200_000) -> dict[str, float]:
    """The lowest reward-model loss any model can reach, in the model's normalised units: clicks are
    Bernoulli(p(s, a)), so E[(r − f)²] ≥ E[p(1 − p)], over Var(r) = p̄(1 − p̄). For users drawn as
    at an episode start and the items a random or a greedy recommender picks (no model can beat it)."""
    from afterstate_rl.envs import recsim
    from afterstate_rl.envs.kinds import greedy_affinity

    params = recsim.RecSimParams()
    env = recsim.RecSimVectorEnv(samples, params)
    obs, _ = env.reset(seed=0)
    user, items = recsim.split_observation(obs, params.candidates, params.categories)
    floors = {}
    for name, choice in (("random", np.random.default_rng(0).integers(params.candidates, size=samples)),
                         ("greedy", greedy_affinity(params.candidates, params.categories)(obs))):
        score = np.einsum("nd,nd->n", user, items[np.arange(samples), choice])
        p = 1.0 / (1.0 + np.exp(params.score_skip - score))
        floors[name] = float((p * (1 - p)).mean() / (p.mean() * (1 - p.mean())))
    return floors


def diagnose(run_dirs: list[Path], episodes: int = 200) -> dict[str, list[dict]]:
    """What the final agents' values say, from each run's final checkpoint, on `episodes` fresh
    evaluation users acting greedily: how often the agent picks the greedy-affinity oracle's
    item, the click probability it gives away per step (p of the oracle's item − p of its own),
    and the scale of Q against its spread over the candidates; by report label."""
    import torch
    from afterstate_rl.run.checkpoint import latest_checkpoint, load_agent_state
    from afterstate_rl.run.folder import (
        checkpoint_meta,
        read_run_config,
        read_stored_flat,
    )
    from afterstate_rl.envs import recsim, task_kind
    from afterstate_rl.envs.kinds import greedy_affinity
    from afterstate_rl.learners import build

    from afterstate_rl.report import variant_label

    found: dict[str, list[dict]] = {}
    for run_dir in run_dirs:
        variant = variant_label(read_stored_flat(run_dir))
        config = read_run_config(run_dir)
        kind = task_kind(config.task, config.runtime.seed)
        agent = build(config.algo, kind.obs_shape, kind.act_dim, kind.spec)
        load_agent_state(agent, latest_checkpoint(run_dir, checkpoint_meta(config, kind), load_replay=None))
        p = kind.params
        oracle = greedy_affinity(p.candidates, p.categories)
        env = kind.make_eval_env(episodes, 12345)
        obs, _ = env.reset(seed=12345)
        agree, regret, q_mean, q_std = [], [], [], []
        for _ in range(recsim.EPISODE_STEPS):
            user, items = recsim.split_observation(obs, p.candidates, p.categories)
            click = 1.0 / (1.0 + np.exp(p.score_skip - np.einsum("nd,nkd->nk", user, items)))
            with torch.no_grad():
                q = agent.policy.actor.scores(torch.as_tensor(obs)).numpy()
            mine, best = q.argmax(1), oracle(obs)
            agree.append(mine == best)
            regret.append(click[np.arange(len(obs)), best] - click[np.arange(len(obs)), mine])
            q_mean.append(q.mean(1))
            q_std.append(q.std(1))
            obs = env.step(mine)[0]
        found.setdefault(variant, []).append({"seed": config.runtime.seed, "agreement": float(np.mean(agree)),
                                              "click_regret": float(np.mean(regret)), "q_mean": float(np.mean(q_mean)),
                                              "q_std": float(np.mean(q_std))})
    return found


def table(found: dict[str, list[dict]]) -> str:
    lines = ["| recommender | seeds | picks the oracle's item | click probability given away per step (points) | mean Q | std of Q over candidates |",
             "|---|---|---|---|---|---|"]
    for variant, runs in found.items():
        cell = {k: _mean_std([r[k] for r in runs]) for k in ("click_regret", "q_mean", "q_std")}
        agreement = np.array([r["agreement"] for r in runs]) * 100
        lines.append(f"| {variant} | {len(runs)} | {agreement.mean():.0f} ± {agreement.std():.0f} % | "
                     f"{_mean_std([r['click_regret'] * 100 for r in runs])} | {cell['q_mean']} | {cell['q_std']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("runs", nargs="+", type=Path, help="RecSim run folders with a checkpoint, or folders holding them")
    p.add_argument("--episodes", type=int, default=200)
    args = parse(p, argv, __spec__.name)
    samples = 200_000
    if args.tiny:
        args.episodes, samples = 8, 1_000
    notes: list[str] = []
    found = diagnose(find_run_folders(args.runs, notes), args.episodes)
    print(table(found))
    floor = reward_noise_floor(samples)
    print(f"reward-model loss floor set by click noise (normalised MSE): {floor['random']:.3f} on random picks, "
          f"{floor['greedy']:.3f} on greedy picks")
    return finish(args, {"tiny": args.tiny, "episodes": args.episodes, "agents": found, "reward_noise_floor": floor, "notes": notes})


if __name__ == "__main__":
    main()
