# `afterstate sweep` grid: RecSim (the paper's appendix C, Fig. 7) at the CPU budget:
# configs/recsim.yaml (Table 4's RecSim column, C.1's update of the whole interest vector),
# 200K env steps instead of 1M, an evaluation every 10K, 4 seeds: DQN, AS-DQN (V(f_trans(s, a)),
# C.2) and AS-DQN-Latent (V(z)).
#   afterstate sweep configs/sweeps/recsim-cpu.yaml --out runs/recsim-cpu --jobs 2
#   afterstate report runs/recsim-cpu --out runs/recsim-cpu/report          # the table and fig7.png
#   python -m benchmarks.learning.recsim_diagnose runs/recsim-cpu           # the final agents against the oracle
config: configs/recsim.yaml
algos: [dqn, as-dqn, as-dqn-latent]
envs: [afterstate_rl/RecSim-v0]
seeds: 4
steps: 200000
set: {eval_interval: 10000, log_interval: 5000, checkpoint_interval: 200000, keep_checkpoints: 1}
