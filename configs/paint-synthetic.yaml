# PaintGym, CPU preset: the embedded synthetic targets (no download), 64×64 canvas, one stroke
# per step, 50-step episodes, the small CoordConv CNN, the cVAE world model. Updates are the
# cost on a CPU (~0.23 s per AS-DDPG update at batch 32 on one core), so a quarter update per env
# step. Evaluation paints 20 held-out targets and writes eval/step_<N>.png (Fig. 3).
task:
  env: afterstate_rl/PaintGym-v0
  num_envs: 16
  max_episode_steps: 50
  canvas_size: 64
  strokes_per_step: 1
  dataset: synthetic
algo:
  algo: as-ddpg
  # The AR form (reported as AS-DDPG-AR): the actor ascends f_rew + γV. The paper's base form
  # (`--algo as-ddpg` over this preset, or false here) paints the canvas over: PaintGym's reward
  # telescopes, so V(s, s₁) alone grows the worse C₁ is (26.8 ± 1.4 final L_T/L_0 against AR's
  # 0.57 ± 0.02 on the small cut, 3 seeds; the ledger's paint-reward-in-actor).
  reward_in_actor: true
  encoder: small
  # The paper's γ (Table 4). The earlier γ = 0 CPU setting (a greedy painter, the afterstate
  # critic unused) is kept in BENCHMARKS.md only as a labelled ablation; it predates the terminal
  # horizon and eval-mode targets. The pre-tanh penalty (not the paper's) keeps the actor's
  # opacity off tanh's bound at 0, where it would paint nothing and get no gradient to come back.
  gamma: 0.99
  action_penalty: 0.01
  batch_size: 32  # cut: Table 4 has 256; updates are the cost on a CPU
  hidden_sizes: [256]
  actor_lr: 1.0e-4  # Table 4
  critic_lr: 1.0e-3  # Table 4
  # Table 4 gives no target rate; the paper's PaintGym agent is Learning to Paint's, whose τ is 0.001.
  # At the library default 0.005 the single DDPG critic runs away at γ 0.99 (BENCHMARKS.md, PaintGym).
  tau: 0.001
  model_lr: 1.0e-3
  exploration_noise: 0.2
runtime:
  total_steps: 20000  # cut: Table 4 has 2.5M
  buffer_size: 100000  # cut: Table 4 has 500K
  warmup_steps: 1000
  updates_per_step: 0.25
  eval_interval: 2000
  eval_episodes: 20
  checkpoint_interval: 2000  # every 10% of the budget
