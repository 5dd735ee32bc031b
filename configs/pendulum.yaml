# Pendulum-v1, the paper's method ("Ours", Table 2's first column): AS-SAC with state +
# afterstate input V(s, s₁), learned models, and NO reward in the actor (reward_in_actor: false
# below, the code default too, written out).
# Variants, named as the paper and `afterstate report` name them (or by name, `afterstate train
# --algo as-sac-ar` or `afterstate sweep --algo as-sac-ar ...`, see learners/variants.py):
#   AS-SAC-AR:           --set reward_in_actor=true
#   AS-SAC-SingleInput:  --set critic_input=afterstate
#   AS-SAC-Latent:       --set critic_input=state-latent
#   AS-SAC-GT:           --set models=ground-truth        (exact Pendulum models)
#   SAC, TD3, ...:       --algo sac   (the afterstate-only keys of this preset are then left out)
#
# Table 4 values kept: 16 parallel envs, 100-step training episodes, actor / critic / model lr
# 1e-3, batch 256, replay 500K, γ 0.99, [256, 256] networks (the code defaults).
# Cut for a 2-core CPU: 10k env steps instead of the paper's 1M (configs/pendulum-paper.yaml has
# the full budget), and to learn within them 1 update per env step (16 per vector step) instead
# of the paper's one update per vector step of 16 envs.
# Not from Table 4 (this project's choice): 1,000 random warm-up steps; evaluation on 10
# episodes of Gymnasium's default 200 steps, so returns compare with other libraries.
task:
  env: Pendulum-v1
  num_envs: 16
  max_episode_steps: 100
algo:
  algo: as-sac
  reward_in_actor: false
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
  checkpoint_interval: 1000  # every 10% of the budget: a crash loses at most that
