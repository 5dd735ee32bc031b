# MBPO on Hopper-v5, a CPU CUT of configs/mbpo-hopper.yaml (the original settings, for a GPU) for
# a 2-core machine: the question is sample efficiency, so env steps and the model stay as the
# original's and the work per env step is cut. benchmarks/speed/mbpo.py measured the parts on one
# thread of a loaded 2-core box: SAC ~70 updates/s (mbpo) and ~30/s (mbpo-as), one model-fit
# epoch ~0.16 s per 1000 training rows, rollouts ~25K transitions/s.
#   afterstate train --config configs/mbpo-hopper-cpu.yaml [--algo mbpo-as | --algo mbpo-as-ar]
#
# Kept: one env, 1000-step episodes, 5000 random-action warm-up steps, the 7 x 4 x 200 ensemble
# with 5 elites and its held-out early stopping, the Hopper rollout schedule (k = 1 until epoch 20
# after the warm-up, i.e. env step 25K; int(1.9) = 1 at 30K, so k stays 1 in this cut: a one-step
# MBPO), 1 epoch of rollouts retained, 5% real data, SAC's settings.
# Cut (labelled): 30K env steps instead of 125K; 2 policy updates per env step instead of 20;
# the model refit every 1000 env steps instead of 250, and at most 5 epochs per fit; 10K rollout
# start states instead of 100K. Expect it to be less sample-efficient than the original MBPO.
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
  model_train_every: 1000
  model_max_epochs: 5
  rollout_batch_size: 10000
  rollout_schedule: [20, 100, 1, 15]
  epoch_length: 1000
  model_retain_epochs: 1
  real_ratio: 0.05
runtime:
  total_steps: 30000
  buffer_size: 1000000
  warmup_steps: 5000
  updates_per_step: 2
  eval_interval: 2500
  eval_episodes: 5
  log_interval: 1000
  checkpoint_interval: 5000
  keep_checkpoints: 1
  torch_threads: 1
