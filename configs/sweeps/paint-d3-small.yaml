# `afterstate sweep` grid: PaintGym's world model as the paper's appendix D.3 gives it against this
# project's, on the `--small` cut of paint-synthetic-small.yaml (32×32, 10-step episodes, half an
# update per env step, 4,000 env steps, 3 seeds), AS-DDPG in the paper's base form (no reward in
# the actor) unless named -ar:
# - as-ddpg-d3: D.3's cVAE (an MLP decoder to every pixel, model_maps: mlp), trained on the ELBO,
#   with the learned reward net (Learning to Paint's critic architecture): nothing of the renderer
#   or of the reward is assumed;
# - as-ddpg-ar-d3: the same model with f_rew (its learned reward net) in the actor's objective
#   (AR), so the paper's model is seen in the form that paints with this project's (below);
# - as-ddpg: this project's model, the stroke decoder compositing with the renderer's rule, the
#   hybrid objective and the exact reward of the predicted canvas;
# - as-ddpg-ar: the same with f_rew in the actor's objective (AR), the form of every earlier
#   PaintGym result.
#   afterstate sweep configs/sweeps/paint-d3-small.yaml --out runs/paint-d3-small --jobs 1
#   python -m benchmarks.learning.curves runs/paint-d3-small --metric relative_l2
config: configs/paint-synthetic.yaml
algos: [as-ddpg-d3, as-ddpg, as-ddpg-ar, as-ddpg-ar-d3]
variants:
  as-ddpg-d3: {algo: as-ddpg, reward_in_actor: false, model_maps: mlp, model_objective: elbo, reward_model: learned}
  as-ddpg: {algo: as-ddpg, reward_in_actor: false}
  as-ddpg-ar-d3: {algo: as-ddpg, reward_in_actor: true, model_maps: mlp, model_objective: elbo, reward_model: learned}
seeds: 3
steps: 4000
set: {canvas_size: 32, max_episode_steps: 10, updates_per_step: 0.5, warmup_steps: 480, buffer_size: 20000, dataset_limit: 500,
      eval_interval: 800, checkpoint_interval: 4000, keep_checkpoints: 1}
