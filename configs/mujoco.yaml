# The MuJoCo v5 suite, the paper's method ("Ours", Table 2's first column): AS-SAC with state +
# afterstate input, learned models, and NO reward in the actor (reward_in_actor: false, the code
# default too, written out). Choose the task with --env (Hopper-v5,
# Walker2d-v5, ...). Variants as in configs/pendulum.yaml: --set reward_in_actor=true (AR),
# critic_input=afterstate (SingleInput), critic_input=state-latent (Latent); GT has no MuJoCo
# models. `--algo sac` / `--algo td3` leave this preset's afterstate-only keys out.
#
# Table 4 values kept: 16 parallel envs, 1000-step episodes, actor / critic / model lr 1e-3,
# batch 256, replay 500K, γ 0.99, [256, 256] networks.
# Cut: 1M env steps instead of 10M (configs/mujoco-paper.yaml), and 1 update per env step instead
# of the paper's one per vector step of 16 envs (configs/mujoco-cpu.yaml keeps that ratio).
# Not from Table 4: 10K warm-up steps, evaluation every 10K steps, a checkpoint every 50K.
task:
  env: HalfCheetah-v5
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
  total_steps: 1000000
  buffer_size: 500000
  warmup_steps: 10000
  updates_per_step: 1.0
  eval_interval: 10000
  eval_episodes: 10
  checkpoint_interval: 50000
