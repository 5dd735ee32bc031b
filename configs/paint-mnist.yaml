# PaintGym, the paper's scale (GPU): MNIST from its idx files (train-images-idx3-ubyte[.gz], t10k-images-idx3-ubyte[.gz]) in data/mnist.
# 128×128 canvas, ResNet-18 CoordConv actor and critic (as Learning to Paint), the cVAE world
# model, 5 strokes per step as Huang et al. Point data_path at your copy (--set data_path=...).
task:
  env: afterstate_rl/PaintGym-v0
  num_envs: 64
  max_episode_steps: 40
  canvas_size: 128
  strokes_per_step: 5
  dataset: mnist
  data_path: data/mnist
algo:
  algo: as-ddpg
  encoder: resnet18
  gamma: 0.99  # the paper's (Table 4)
  action_penalty: 0.01  # not the paper's: keeps the DDPG actor off tanh's bounds (see paint-synthetic.yaml)
  batch_size: 96
  hidden_sizes: [256]
  actor_lr: 3.0e-4
  critic_lr: 1.0e-3
  model_lr: 1.0e-3
  exploration_noise: 0.2
runtime:
  total_steps: 2000000
  buffer_size: 300000
  warmup_steps: 2560
  updates_per_step: 0.1
  eval_interval: 20000
  eval_episodes: 20
  checkpoint_interval: 100000
