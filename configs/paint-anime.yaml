# PaintGym, the paper's scale (GPU): any folder of images (the anime frames) in data/anime, split 90/10.
# 128×128 canvas, ResNet-18 CoordConv actor and critic (as Learning to Paint), the cVAE world
# model, 5 strokes per step as Huang et al. Point data_path at your copy (--set data_path=...).
task:
  env: afterstate_rl/PaintGym-v0
  num_envs: 16  # Table 4
  max_episode_steps: 50  # Table 4 (Learning to Paint: 40 steps of 5 strokes)
  canvas_size: 128
  strokes_per_step: 5
  dataset: folder
  data_path: data/anime
algo:
  algo: as-ddpg
  # The AR form (reported as AS-DDPG-AR): the actor ascends f_rew + γV. The paper's base form
  # (`--algo as-ddpg` over this preset, or false here) paints the canvas over: PaintGym's reward
  # telescopes, so V(s, s₁) alone grows the worse C₁ is (26.8 ± 1.4 final L_T/L_0 against AR's
  # 0.57 ± 0.02 on the small cut, 3 seeds; the ledger's paint-reward-in-actor).
  reward_in_actor: true
  encoder: resnet18
  gamma: 0.99  # the paper's (Table 4)
  action_penalty: 0.01  # not the paper's: keeps the DDPG actor off tanh's bounds (see paint-synthetic.yaml)
  batch_size: 256  # Table 4
  hidden_sizes: [256]
  actor_lr: 1.0e-4  # Table 4
  critic_lr: 1.0e-3  # Table 4
  # Table 4 gives no target rate; the paper's PaintGym agent is Learning to Paint's, whose τ is 0.001.
  # The library default 0.005 lets the single DDPG critic run away at γ 0.99 (BENCHMARKS.md, PaintGym).
  tau: 0.001
  model_lr: 1.0e-3
  exploration_noise: 0.2
runtime:
  total_steps: 2500000  # Table 4
  buffer_size: 300000  # cut: Table 4 has 500K; 300K canvas pairs at 128×128 already take ~15 GB of RAM
  warmup_steps: 2560
  updates_per_step: 0.1
  eval_interval: 20000
  eval_episodes: 20
  checkpoint_interval: 100000
