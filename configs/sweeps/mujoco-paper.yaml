# `afterstate sweep` grid: the paper's MuJoCo comparison at 10M steps (Tables 1 and 3) on a GPU
# cluster: SAC / AS-SAC / AS-SAC-AR and TD3 / AS-TD3 on the MuJoCo v5 suite, 5 seeds.
#   afterstate sweep configs/sweeps/mujoco-paper.yaml --address auto --out /app/runs/mujoco-paper
config: configs/mujoco-paper.yaml
algos: [sac, as-sac, as-sac-ar, td3, as-td3]
envs:
  Ant-v5: {env_kwargs: {include_cfrc_ext_in_observation: false}}  # D.2's 27 dimensions, no contact forces
  HalfCheetah-v5:
  Hopper-v5:
  Humanoid-v5:
  Pusher-v5:
  Reacher-v5:
  Swimmer-v5:
  Walker2d-v5:
seeds: 5
