# The MuJoCo v5 suite on a CPU budget (the runs of BENCHMARKS.md on a 2-core machine): the paper's method
# ("Ours": AS-SAC, state + afterstate input, learned models, reward_in_actor: false, the
# code default too) at the paper's update ratio. Variants as in configs/mujoco.yaml,
# or by name with `afterstate sweep --algo sac as-sac as-sac-ar ...`.
#
# Table 4 values kept: 16 parallel envs, 1000-step episodes, one update per vector step of the
# 16 envs (updates_per_step 1/16 = 0.0625 per env step), batch 256, actor / critic / model lr
# 1e-3, replay 500K, γ 0.99, [256, 256] networks.
# Cut: 500K env steps per run instead of 10M (20x fewer; configs/mujoco-paper.yaml has 10M).
# Not from Table 4: 10K warm-up steps; evaluation every 25K steps on 5 episodes (each is 1000
# steps); a checkpoint every 25K steps, so an interrupted sweep loses little; one torch thread
# per run, so a sweep runs one trial per core.
#   afterstate sweep configs/sweeps/mujoco-cpu.yaml --out runs/mujoco-cpu --jobs 2
task:
  env: Hopper-v5
  num_envs: 16
  max_episode_steps: 1000
algo:
  algo: as-sac
  reward_in_actor: false
  gamma: 0.99
  batch_size: 256
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
  model_lr: 1.0e-3
runtime:
  total_steps: 500000
  buffer_size: 500000
  warmup_steps: 10000
  updates_per_step: 0.0625
  eval_interval: 25000
  eval_episodes: 5
  log_interval: 5000
  checkpoint_interval: 25000
  keep_checkpoints: 1
  torch_threads: 1
