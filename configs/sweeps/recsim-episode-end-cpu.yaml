# `afterstate sweep` grid: how RecSim's 20-step episodes end (appendix C, Fig. 7), at the CPU
# budget of recsim-cpu.yaml (configs/recsim.yaml, 200K env steps, 4 seeds): the 20th step as a
# terminal step (episode_end: terminate, nothing after it valued) for DQN and AS-DQN, against
# recsim-cpu.yaml's runs, where it is a time limit bootstrapped through (the default).
#   afterstate sweep configs/sweeps/recsim-episode-end-cpu.yaml --out runs/recsim-episode-end-cpu --jobs 1
#   afterstate report runs/recsim-episode-end-cpu benchmarks/results/recsim_c1/evals.tar.gz
config: configs/recsim.yaml
algos: [dqn, as-dqn]
envs: [afterstate_rl/RecSim-v0]
seeds: 4
steps: 200000
set: {episode_end: terminate, eval_interval: 10000, log_interval: 5000, checkpoint_interval: 200000, keep_checkpoints: 1}
