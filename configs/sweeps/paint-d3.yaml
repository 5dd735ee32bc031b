# `afterstate sweep` grid: PaintGym's world model as the paper's appendix D.3 gives it, at the goal
# preset (configs/paint-synthetic.yaml: 64×64, 16 envs, 50 one-stroke steps, γ 0.99, τ 0.001,
# 16,000 env steps, 3,750 updates, 3 seeds), beside configs/sweeps/paint-synthetic.yaml's rows
# (this project's model in the AR form, DDPG, the renderer):
# - as-ddpg-d3: the paper's form: D.3's cVAE (an MLP decoder to every pixel, model_maps: mlp),
#   trained on the ELBO, with the learned reward net (Learning to Paint's critic architecture),
#   and the actor ascending γV alone (no reward in the actor): nothing of the renderer or of the
#   reward is assumed;
# - as-ddpg-ar-d3: the same model with its learned f_rew in the actor's objective (AR).
#   afterstate sweep configs/sweeps/paint-d3.yaml --out runs/paint-d3 --jobs 2
#   python -m benchmarks.learning.curves runs/paint-d3 --metric relative_l2
config: configs/paint-synthetic.yaml
algos: [as-ddpg-d3, as-ddpg-ar-d3]
variants:
  as-ddpg-d3: {algo: as-ddpg, reward_in_actor: false, model_maps: mlp, model_objective: elbo, reward_model: learned}
  as-ddpg-ar-d3: {algo: as-ddpg, reward_in_actor: true, model_maps: mlp, model_objective: elbo, reward_model: learned}
seeds: 3
steps: 16000
set: {eval_interval: 5333, checkpoint_interval: 5333, keep_checkpoints: 1}
