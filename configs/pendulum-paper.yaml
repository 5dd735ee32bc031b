# Pendulum-v1 at the paper's full budget (Table 4), for a cluster: the paper's method ("Ours":
# AS-SAC, state + afterstate input, learned models, reward_in_actor: false, the code default
# too). Variants as in configs/pendulum.yaml (--set reward_in_actor=true for AR,
# critic_input=afterstate for SingleInput, critic_input=state-latent for Latent,
# models=ground-truth for GT), or by name with `afterstate sweep --algo as-sac-ar ...`.
#
# Table 4 values kept: 1M env steps, 16 parallel envs, 100-step training episodes, one update
# per vector step of the 16 envs (updates_per_step 1/16 per env step), actor / critic / model lr
# 1e-3, batch 256, replay 500K, γ 0.99, [256, 256] networks.
# Cut: nothing. Not from Table 4: 10K warm-up steps, evaluation every 10K steps on 10 episodes of
# Gymnasium's 200 steps, a checkpoint every 50K steps. The local runtime on CPU (the networks are
# small: a GPU gains little at batch 256), one process per run; a sweep reserves torch_threads
# CPUs for each.
#   ray up deploy/ray-aws.yaml -y && afterstate sweep configs/sweeps/pendulum-paper.yaml --address auto --out /app/runs/pendulum-paper
task:
  env: Pendulum-v1
  num_envs: 16
  max_episode_steps: 100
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
  total_steps: 1000000
  buffer_size: 500000
  warmup_steps: 10000
  updates_per_step: 0.0625
  eval_interval: 10000
  eval_episodes: 10
  checkpoint_interval: 50000
  torch_threads: 1
