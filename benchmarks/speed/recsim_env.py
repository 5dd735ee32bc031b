"""RecSim's env speed, random actions, one thread: the batched numpy users (`RecSimVectorEnv`)
against a Gymnasium SyncVectorEnv of one-user envs, in interleaved rounds.

    python -m benchmarks.speed.recsim_env --json benchmarks/results/recsim/throughput.json
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from afterstate_rl.envs import recsim

from benchmarks.harness import finish, interleaved_medians, parse, parser, rate_of


def throughput(lanes_list: tuple[int, ...] = (16, 256), calls: int = 2000, rounds: int = 3) -> dict:
    """Env steps/s with random actions: the batched numpy users against a SyncVectorEnv of one-user envs."""

    def contender(env: gym.vector.VectorEnv):
        env.reset(seed=0)
        actions = np.random.default_rng(0).integers(env.single_action_space.n, size=(4096, env.num_envs))
        steps = iter(range(10**12))
        return rate_of(lambda: env.step(actions[next(steps) % 4096]), env.num_envs)

    results = {}
    for lanes in lanes_list:
        sync_env = gym.vector.SyncVectorEnv([lambda i=i: gym.make(recsim.ENV_ID, catalogue_seed=i) for i in range(lanes)],
                                            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        rates = interleaved_medians({"batched": contender(recsim.RecSimVectorEnv(lanes)), "sync": contender(sync_env)}, calls, rounds,
                                    warmup=1)
        batched, sync = rates["batched"]["median"], rates["sync"]["median"]
        results[lanes] = {"batched_steps_per_s": batched, "sync_vector_steps_per_s": sync, "ratio": batched / sync}
        print(f"{lanes} users: batched {batched:,.0f} env steps/s, SyncVectorEnv {sync:,.0f} ({batched / sync:.1f}x)", flush=True)
    return results


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__)
    p.add_argument("--calls", type=int, default=2000, help="vector steps per round")
    p.add_argument("--rounds", type=int, default=3)
    args = parse(p, argv, __spec__.name)
    lanes = (16,) if args.tiny else (16, 256)
    if args.tiny:
        args.calls, args.rounds = 20, 1
    return finish(args, {"tiny": args.tiny, "calls": args.calls, "rounds": args.rounds,
                         "results": throughput(lanes, args.calls, args.rounds)})


if __name__ == "__main__":
    main()
