# `afterstate sweep` grid: how far a click moves the interest (appendix C.1's y, which the paper
# does not give; interest_step 0.1 here by default) at the CPU budget of recsim-cpu.yaml
# (configs/recsim.yaml, 200K env steps, 4 seeds): y = 1, the largest C.1 allows, so an item's
# long-term effect on the user weighs most against its immediate click, for DQN and AS-DQN
# (reported as DQN-y1, AS-DQN-y1).
#   afterstate sweep configs/sweeps/recsim-interest-step-cpu.yaml --out runs/recsim-interest-step-cpu --jobs 1
#   afterstate report runs/recsim-interest-step-cpu benchmarks/results/recsim_c1/evals.tar.gz
config: configs/recsim.yaml
algos: [dqn, as-dqn]
envs: [afterstate_rl/RecSim-v0]
seeds: 4
steps: 200000
set: {interest_step: 1.0, eval_interval: 10000, log_interval: 5000, checkpoint_interval: 200000, keep_checkpoints: 1}
