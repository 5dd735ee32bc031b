# `afterstate sweep` grid: PaintGym learning on the embedded synthetic targets at the CPU preset
# (configs/paint-synthetic.yaml: 64×64, 16 envs, 50 one-stroke steps, γ 0.99, τ 0.001, the cVAE
# with the hybrid objective), 16,000 env steps (3,750 updates), 3 seeds: AS-DDPG (the preset's AR
# form, the paper's PaintGym agent) against DDPG, and AS-DDPG with the exact renderer as the
# reference. Three evaluations paint the 20 held-out targets; the figure of merit is L_T / L_0.
#   afterstate sweep configs/sweeps/paint-synthetic.yaml --out runs/paint-synthetic --jobs 2
#   afterstate report runs/paint-synthetic --out runs/paint-synthetic/report   # return = 1 − L_T/L_0, and the Fig. 3 grids
#   python -m benchmarks.learning.curves runs/paint-synthetic --metric relative_l2   # final and best L_T/L_0 per seed
#   python -m benchmarks.paint.collapse runs/paint-synthetic/as-ddpg-ar-*            # the final actors, probed
# Ablations are this grid with keys changed, e.g. --algo as-td3-ar, --set model_objective=elbo,
# --set reward_model=learned, --set fp32_precision=autocast-bf16 (each into its own --out).
config: configs/paint-synthetic.yaml
algos: [as-ddpg-ar, ddpg, as-ddpg-ar-gt]
seeds: 3
steps: 16000
set: {eval_interval: 5333, checkpoint_interval: 16000, keep_checkpoints: 1}
