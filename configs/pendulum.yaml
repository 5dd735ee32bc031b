# Pendulum-v1, the paper's Table 4: 16 parallel envs, 100-step training episodes, actor and
# critic learning rate 1e-3, batch 256, replay 500K, γ 0.99. Evaluation keeps Gymnasium's
# default 200-step episodes so returns compare with other libraries.
task:
  env: Pendulum-v1
  num_envs: 16
  max_episode_steps: 100
algo:
  algo: as-sac
  gamma: 0.99
  batch_size: 256
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
  model_lr: 1.0e-3
runtime:
  total_steps: 10000
  buffer_size: 500000
  warmup_steps: 1000
  updates_per_step: 1.0
  eval_interval: 1000
  eval_episodes: 10
