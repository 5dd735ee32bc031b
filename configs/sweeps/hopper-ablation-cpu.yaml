# `afterstate sweep` grid: the Table 2 ablation on Hopper-v5, CPU budget, 3 seeds: AS-SAC
# ("Ours"), SingleInput, Latent and AR.
#   afterstate sweep configs/sweeps/hopper-ablation-cpu.yaml --out runs/mujoco-cpu --jobs 2
#   afterstate report runs/mujoco-cpu --columns AS-SAC,AS-SAC-SingleInput,AS-SAC-Latent,AS-SAC-AR
config: configs/mujoco-cpu.yaml
algos: [as-sac, as-sac-singleinput, as-sac-latent, as-sac-ar]
envs: [Hopper-v5]
seeds: 3
