# The MuJoCo v5 suite, the paper's Table 4: as Pendulum but with 1000-step episodes.
task:
  env: HalfCheetah-v5
  num_envs: 16
  max_episode_steps: 1000
algo:
  algo: as-sac
  gamma: 0.99
  batch_size: 256
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
  model_lr: 1.0e-3
runtime:
  total_steps: 1000000
  buffer_size: 500000
  warmup_steps: 10000
  updates_per_step: 1.0
  eval_interval: 10000
  eval_episodes: 10
  checkpoint_interval: 50000
