# `afterstate sweep` grid: TD3 vs AS-TD3 on Walker2d-v5 (a Table 3 pair), CPU budget, 3 seeds.
#   afterstate sweep configs/sweeps/walker2d-td3-cpu.yaml --out runs/mujoco-cpu --jobs 2
config: configs/mujoco-cpu.yaml
algos: [td3, as-td3]
envs: [Walker2d-v5]
seeds: 3
