# `afterstate sweep` grid: the MuJoCo CPU-budget runs on a 2-core CPU, 500K env steps each at the
# paper's update ratio (configs/mujoco-cpu.yaml): SAC, AS-SAC ("Ours") and AS-SAC-AR on Hopper,
# Walker2d and HalfCheetah, 3 seeds. The sweep's resume carries it across interruptions: run the
# same command again. TD3 vs AS-TD3 on Walker2d and the Hopper ablation are their own grids
# (configs/sweeps/walker2d-td3-cpu.yaml, configs/sweeps/hopper-ablation-cpu.yaml).
#   afterstate sweep configs/sweeps/mujoco-cpu.yaml --out runs/mujoco-cpu --jobs 2
config: configs/mujoco-cpu.yaml
algos: [sac, as-sac, as-sac-ar]
envs: [Hopper-v5, Walker2d-v5, HalfCheetah-v5]
seeds: 3
