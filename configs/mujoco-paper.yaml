# The MuJoCo v5 suite at the paper's full budget (Table 4), for a GPU cluster: the paper's method
# ("Ours": AS-SAC, state + afterstate input, learned models, reward_in_actor: false, the
# code default too). Variants as in configs/mujoco.yaml, or by name with
# `afterstate sweep --algo sac as-sac as-sac-ar ...`.
#
# Table 4 values kept: 10M env steps, 16 parallel envs, 1000-step episodes, one update per vector
# step of the 16 envs (updates_per_step 0.0625 per env step), batch 256, actor / critic / model
# lr 1e-3, replay 500K, γ 0.99, [256, 256] networks.
# Cut: nothing. Not from Table 4: 25K warm-up steps, evaluation every 50K steps on 10 episodes,
# a checkpoint every 250K steps; each run is one process on one GPU (device: cuda; a sweep
# reserves 1 GPU and torch_threads CPUs per run; --set device=cpu runs on CPU nodes instead).
#   ray up deploy/ray-aws.yaml -y && afterstate sweep configs/sweeps/mujoco-paper.yaml --address auto --out /app/runs/mujoco-paper
task:
  env: HalfCheetah-v5
  num_envs: 16
  max_episode_steps: 1000
algo:
  algo: as-sac
  reward_in_actor: false
  # The paper's model forms (configs/departures.yaml): the dynamics model reconstructs s₁ (D.2),
  # and V′ is bootstrapped at every imagined next state (no termination function is assumed).
  dynamics_target: next_state
  imagined_termination: value
  gamma: 0.99
  batch_size: 256
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
  model_lr: 1.0e-3
runtime:
  total_steps: 10000000
  buffer_size: 500000
  warmup_steps: 25000
  updates_per_step: 0.0625
  eval_interval: 50000
  eval_episodes: 10
  log_interval: 10000
  checkpoint_interval: 250000
  torch_threads: 2
  device: cuda
