# `afterstate sweep` grid: how AS-SAC masks V′ at imagined terminal states, CPU budget, 3 seeds:
# the task's known termination function (the grid mujoco-cpu.yaml's AS-SAC runs), the world
# model's learned classifier, or V alone.
#   afterstate sweep configs/sweeps/termination-cpu.yaml --out runs/mujoco-cpu --jobs 1
#   afterstate report runs/mujoco-cpu --columns AS-SAC,AS-SAC-LearnedTerm,AS-SAC-ValueTerm
config: configs/mujoco-cpu.yaml
algos: [as-sac-learnedterm, as-sac-valueterm]
variants:
  as-sac-learnedterm: {algo: as-sac, reward_in_actor: false, imagined_termination: learned}
  as-sac-valueterm: {algo: as-sac, reward_in_actor: false, imagined_termination: value}
envs: [Hopper-v5, Walker2d-v5]
seeds: 3
