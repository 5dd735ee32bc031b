"""RecSim (the paper's appendix C, Fig. 7): DQN against AS-DQN and AS-DQN-Latent, and the env's speed.

Learning: configs/recsim.yaml (Table 4's RecSim column) with a CPU cut of the budget, labelled:
--steps env steps per run (the paper: 1M) and an evaluation every --steps/20 env steps. Each
evaluation plays 100 episodes of 20 steps with ε = 0 and, on the same users, the greedy-affinity
oracle (argmax ⟨e_u, e_i⟩, the ceiling) and a uniformly random recommender. A finished run leaves
OUT/<variant>-s<seed>.json (resumable sweep); --report prints the table and draws Fig. 7
(OUT/fig7.png: return, reward-model loss, Q-value std over the candidates; mean ± std over seeds).

    python -m benchmarks.learning.recsim --seeds 4 --jobs 2 --steps 200000
    python -m benchmarks.learning.recsim --report
    python -m benchmarks.learning.recsim --diagnose            # the final agents' choices against the oracle's
    python -m benchmarks.learning.recsim --throughput          # batched numpy users against SyncVectorEnv
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from benchmarks.learning.sweep import missing_runs, run_all, sweep_parser

PRESET = "configs/recsim.yaml"
VARIANTS = {"dqn": {"algo": "dqn"}, "as-dqn": {"algo": "as-dqn", "critic_input": "afterstate"},
            "as-dqn-latent": {"algo": "as-dqn", "critic_input": "latent"},
            "dqn-double": {"algo": "dqn", "double_q": True}}  # an ablation, not the paper's: is DQN's late drop overestimation?
LABELS = {"dqn": "DQN", "as-dqn": "AS-DQN", "as-dqn-latent": "AS-DQN-Latent", "dqn-double": "Double DQN (ablation)"}
CURVES = ("reward_loss", "dynamics_loss", "q_std", "critic_loss")
COLORS = {"dqn": "tab:blue", "as-dqn": "tab:orange", "as-dqn-latent": "tab:green", "dqn-double": "tab:purple"}


def run_config(variant: str, seed: int, steps: int):
    import yaml
    from afterstate_rl.distributed import RunConfig
    from afterstate_rl.distributed.config import flatten_yaml

    flat = flatten_yaml(yaml.safe_load(Path(PRESET).read_text()), PRESET)
    flat.update(VARIANTS[variant], seed=seed, total_steps=steps, eval_interval=max(steps // 20, 1), log_interval=max(steps // 40, 1),
                checkpoint_interval=steps, keep_checkpoints=1, progress=False)
    return RunConfig.from_flat(flat)


def _job(args: tuple[str, int, str, int]) -> None:
    variant, seed, out, steps = args
    import pyarrow.parquet as pq
    import torch
    from afterstate_rl.distributed import LocalRuntime

    torch.set_num_threads(1)
    out_path = Path(out)
    run_dir = out_path / "runs" / f"{variant}-s{seed}"
    start = time.perf_counter()
    runtime = LocalRuntime(run_config(variant, seed, steps), run_dir)
    runtime.run()
    evals = [json.loads(p.read_text()) for p in sorted((run_dir / "eval").glob("step_*.json"))]
    rows = pq.read_table(run_dir / "metrics.parquet").to_pylist()
    logged = [r for r in rows if r.get("q_std") is not None]
    result = {"variant": variant, "seed": seed, "env_steps": steps, "updates": runtime.updates, "wall_s": time.perf_counter() - start,
              "eval_steps": [e["env_step"] for e in evals], "eval_return": [e["mean"] for e in evals],
              "greedy_return": [e["greedy_return"] for e in evals], "random_return": [e["random_return"] for e in evals],
              "log_steps": [r["env_step"] for r in logged], **{k: [r.get(k) for r in logged] for k in CURVES}}
    (out_path / f"{variant}-s{seed}.json").write_text(json.dumps(result))
    print(f"{variant} seed {seed}: clicks {evals[-1]['mean']:.2f} (greedy {evals[-1]['greedy_return']:.2f}) "
          f"in {result['wall_s']:.0f} s", flush=True)


def _runs(out: Path, variant: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(out.glob(f"{variant}-s*.json"))]


def _mean_std(values: list[float]) -> str:
    a = np.asarray(values, float)
    return f"{a.mean():.2f} ± {a.std():.2f}"


def report(out: Path) -> str:
    lines = ["| recommender | seeds | env steps | clicks per episode (final eval) | best eval | reward-model loss (last) | Q std (last) | wall s/run |",
             "|---|---|---|---|---|---|---|---|"]
    everyone: list[dict] = []
    for variant in VARIANTS:
        runs = _runs(out, variant)
        if not runs:
            continue
        everyone += runs
        loss = [r["reward_loss"][-1] for r in runs if r["reward_loss"][-1] is not None]
        lines.append(f"| {LABELS[variant]} | {len(runs)} | {runs[0]['env_steps']} | {_mean_std([r['eval_return'][-1] for r in runs])} | "
                     f"{_mean_std([max(r['eval_return']) for r in runs])} | {_mean_std(loss) if loss else '-'} | "
                     f"{_mean_std([r['q_std'][-1] for r in runs])} | {np.mean([r['wall_s'] for r in runs]):.0f} |")
    if everyone:  # the references play the same evaluation users as every run: one value per seed
        by_seed = {r["seed"]: r for r in everyone}
        for key, label in (("random_return", "random (reference)"), ("greedy_return", "greedy ⟨e_u, e_i⟩ oracle (ceiling)")):
            lines.append(f"| {label} | {len(by_seed)} | - | {_mean_std([np.mean(r[key]) for r in by_seed.values()])} | - | - | - | - |")
    return "\n".join(lines)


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


def figure(out: Path) -> Path | None:
    """Fig. 7: three panels, mean line and ± std band over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    drawn = False
    for variant in VARIANTS:
        runs = _runs(out, variant)
        if not runs:
            continue
        drawn = True
        for ax, x_key, y_key in ((axes[0], "eval_steps", "eval_return"), (axes[1], "log_steps", "reward_loss"), (axes[2], "log_steps", "q_std")):
            if y_key == "reward_loss" and not variant.startswith("as-"):
                continue  # DQN has no reward model
            length = min(len(r[y_key]) for r in runs)
            y = np.array([[np.nan if v is None else v for v in r[y_key][:length]] for r in runs], float)
            x = np.array(runs[0][x_key][:length])
            mean, std = np.nanmean(y, 0), np.nanstd(y, 0)
            ax.plot(x, mean, label=LABELS[variant], color=COLORS[variant])
            ax.fill_between(x, mean - std, mean + std, alpha=0.25, color=COLORS[variant])
    if not drawn:
        plt.close(fig)
        return None
    reference = _runs(out, "dqn") or _runs(out, "as-dqn")
    for key, label, style in (("greedy_return", "greedy oracle", "--"), ("random_return", "random", ":")):
        axes[0].axhline(np.mean([np.mean(r[key]) for r in reference]), color="gray", linestyle=style, label=label)
    for ax, title in zip(axes, ("episode return (clicks / 20 steps)", "reward-model loss (normalised MSE)", "std of Q over the candidates")):
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.legend()
    fig.tight_layout()
    path = out / "fig7.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def diagnose(out: Path, episodes: int = 200) -> str:
    """What the final agents' values say, from each run's final checkpoint, on `episodes` fresh
    evaluation users acting greedily: how often the agent picks the greedy-affinity oracle's
    item, the click probability it gives away per step (p of the oracle's item − p of its own),
    and the scale of Q against its spread over the candidates (OUT/diagnosis.json)."""
    import torch
    from afterstate_rl.distributed.checkpoint import latest_checkpoint, load_agent_state
    from afterstate_rl.distributed.run_folder import checkpoint_meta, read_run_config
    from afterstate_rl.envs import recsim, task_kind
    from afterstate_rl.envs.kinds import greedy_affinity
    from afterstate_rl.learners import build

    found: dict[str, list[dict]] = {}
    for run_dir in sorted((out / "runs").glob("*-s*")):
        variant = run_dir.name.rsplit("-s", 1)[0]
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
    (out / "diagnosis.json").write_text(json.dumps(found, indent=1))
    lines = ["| recommender | seeds | picks the oracle's item | click probability given away per step (points) | mean Q | std of Q over candidates |",
             "|---|---|---|---|---|---|"]
    for variant, runs in found.items():
        cell = {k: _mean_std([r[k] for r in runs]) for k in ("click_regret", "q_mean", "q_std")}
        agreement = np.array([r["agreement"] for r in runs]) * 100
        lines.append(f"| {LABELS.get(variant, variant)} | {len(runs)} | {agreement.mean():.0f} ± {agreement.std():.0f} % | "
                     f"{_mean_std([r['click_regret'] * 100 for r in runs])} | {cell['q_mean']} | {cell['q_std']} |")
    return "\n".join(lines)


def throughput(seconds: float = 3.0) -> dict:
    """Env steps/s with random actions: the batched numpy users against a SyncVectorEnv of one-user envs."""
    import gymnasium as gym
    from afterstate_rl.envs import recsim

    def rate(env: gym.vector.VectorEnv) -> float:
        env.reset(seed=0)
        actions = np.random.default_rng(0).integers(env.single_action_space.n, size=(4096, env.num_envs))
        steps, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            env.step(actions[steps % 4096])
            steps += 1
        return steps * env.num_envs / (time.perf_counter() - start)

    results = {}
    for lanes in (16, 256):
        batched = rate(recsim.RecSimVectorEnv(lanes))
        sync = rate(gym.vector.SyncVectorEnv([lambda i=i: gym.make(recsim.ENV_ID, catalogue_seed=i) for i in range(lanes)],
                                             autoreset_mode=gym.vector.AutoresetMode.SAME_STEP))
        results[lanes] = {"batched_steps_per_s": batched, "sync_vector_steps_per_s": sync, "ratio": batched / sync}
        print(f"{lanes} users: batched {batched:,.0f} env steps/s, SyncVectorEnv {sync:,.0f} ({batched / sync:.1f}x)", flush=True)
    return results


def main() -> None:
    parser = sweep_parser(4, 200_000, ["dqn", "as-dqn", "as-dqn-latent"], "benchmarks/results/recsim")
    parser.add_argument("--throughput", action="store_true", help="measure the env's speed (writes OUT/throughput.json)")
    parser.add_argument("--diagnose", action="store_true", help="the final agents' choices against the oracle's (OUT/diagnosis.json)")
    args = parser.parse_args()
    if args.diagnose:
        print(diagnose(args.out))
        return
    if args.throughput:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "throughput.json").write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "results": throughput()}, indent=1))
        return
    if not args.report:
        for variant in args.variants:  # a bad variant or preset fails here, before anything runs
            run_config(variant, 0, args.steps)
        run_all(_job, missing_runs(args), args.jobs)
    print(report(args.out))
    floor = reward_noise_floor()
    print(f"reward-model loss floor set by click noise (normalised MSE): {floor['random']:.3f} on random picks, "
          f"{floor['greedy']:.3f} on greedy picks")
    path = figure(args.out)
    if path is not None:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
