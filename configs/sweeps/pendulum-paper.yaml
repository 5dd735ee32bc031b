# `afterstate sweep` grid: Pendulum-v1 at the paper's 1M steps, 5 seeds: SAC, AS-SAC ("Ours"),
# AS-SAC-AR and AS-SAC-GT (Fig. 2, Fig. 4, Fig. 6). Paths are relative to the repository root.
#   afterstate sweep configs/sweeps/pendulum-paper.yaml --address auto --out /app/runs/pendulum-paper
#   afterstate report /app/runs/pendulum-paper --out report
config: configs/pendulum-paper.yaml
algos: [sac, as-sac, as-sac-ar, as-sac-gt]
envs: [Pendulum-v1]
seeds: 5
