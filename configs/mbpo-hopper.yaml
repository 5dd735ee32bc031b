# MBPO on Hopper-v5 with the original settings (Janner et al. 2019, examples/config/mujoco/hopper.py,
# and the PyTorch port Xingyu-Lin/mbpo_pytorch that the afterstate paper's Fig. 5 compares with).
# FOR A GPU MACHINE: 20 SAC updates per env step and rollouts of 100K states every 250 steps are
# hours of GPU time per seed and far too slow on a few CPU cores (configs/mbpo-hopper-cpu.yaml is
# the CPU cut). MBPO + AS: --algo mbpo-as (AS-SAC's afterstate critic on the same mixed buffer,
# imagining with the ensemble's elite mean, the paper's "Ours" form; mbpo-as-ar adds the AR term).
#   afterstate train --config configs/mbpo-hopper.yaml [--algo mbpo-as | --algo mbpo-as-ar]
# On a Ray cluster with a GPU, the model learner fitting and rolling out beside the policy learner
# (GPU placement not measured here: no GPU was lent):
#   afterstate train --config configs/mbpo-hopper.yaml --runtime ray --num-workers 1 --set device=cpu \
#     --set policy_learner_gpus=0.5 --set model_learner_gpus=0.5 [--address auto]
#
# Kept from the original: one env; 1000-step episodes; 5000 random-action steps first; 125 epochs
# of 1000 env steps (125K steps); 7 Gaussian networks of 4 x 200 (SiLU), 5 elites, model lr 1e-3,
# refit every 250 env steps on all real data (20% held out, at most 5000; early stopping);
# rollouts of 100K start states, length 1 -> 15 over epochs 20 -> 100 (the built-in Hopper
# schedule, written out here); model buffer of 1 epoch of rollouts; policy batches 5% real;
# 20 SAC updates per env step; SAC batch 256, [256, 256] networks, lr 3e-4, gamma 0.99, tau 0.005,
# automatic temperature (target entropy -|A|); real replay 1M.
# Not from the original: evaluation on 5 deterministic episodes every 5000 steps (the port runs
# 1 episode every 1000); checkpoints every 5000 steps (each holds the model buffer, up to 6M rows).
task:
  env: Hopper-v5
  num_envs: 1
  max_episode_steps: 1000
algo:
  algo: mbpo
  gamma: 0.99
  tau: 0.005
  batch_size: 256
  hidden_sizes: [256, 256]
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
  alpha_lr: 3.0e-4
  model_lr: 1.0e-3
  ensemble_size: 7
  elites: 5
  ensemble_hidden: 200
  model_train_every: 250
  rollout_batch_size: 100000
  rollout_schedule: [20, 100, 1, 15]
  epoch_length: 1000
  model_retain_epochs: 1
  real_ratio: 0.05
runtime:
  device: cuda
  total_steps: 125000
  buffer_size: 1000000
  warmup_steps: 5000
  updates_per_step: 20
  eval_interval: 5000
  eval_episodes: 5
  log_interval: 1000
  checkpoint_interval: 5000
  keep_checkpoints: 1
