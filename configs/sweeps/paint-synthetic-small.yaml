# `afterstate sweep` grid: the PaintGym comparison cut until a CPU shows learning in minutes (the
# `--small` cut): 32×32 canvases, 10-step episodes, half an update per env step, 4,000 env steps
# (1,760 updates), an evaluation every 800, 3 seeds. benchmarks.paint.gradients --small trains
# with exactly these keys.
#   afterstate sweep configs/sweeps/paint-synthetic-small.yaml --out runs/paint-small --jobs 2
#   python -m benchmarks.learning.curves runs/paint-small --metric relative_l2
#   afterstate sweep configs/sweeps/paint-synthetic-small.yaml --algo as-ddpg-ar ddpg --set reward=wgan --out runs/paint-small-wgan
config: configs/paint-synthetic.yaml
algos: [as-ddpg-ar, ddpg, as-ddpg-ar-gt]
seeds: 3
steps: 4000
set: {canvas_size: 32, max_episode_steps: 10, updates_per_step: 0.5, warmup_steps: 480, buffer_size: 20000, dataset_limit: 500,
      eval_interval: 800, checkpoint_interval: 4000, keep_checkpoints: 1}
