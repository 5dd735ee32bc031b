# `afterstate sweep` grid: what AS-DQN's model predicts on RecSim (appendix C, Fig. 7) at the CPU
# budget of recsim-cpu.yaml (configs/recsim.yaml, 200K env steps, 4 seeds): the next user u₁
# itself (dynamics_target: next_state, the form of the paper's D.2 autoencoder) against this
# project's normalised Δu (the grid recsim-cpu.yaml's AS-DQN column), both with V(f_trans(s, a)).
#   afterstate sweep configs/sweeps/recsim-dynamics-cpu.yaml --out runs/recsim-dynamics-cpu --jobs 1
#   afterstate report runs/recsim-dynamics-cpu benchmarks/results/recsim_c1/evals.tar.gz
config: configs/recsim.yaml
algos: [as-dqn-nextstate]
variants:
  as-dqn-nextstate: {algo: as-dqn, critic_input: afterstate, dynamics_target: next_state}
envs: [afterstate_rl/RecSim-v0]
seeds: 4
steps: 200000
set: {eval_interval: 10000, log_interval: 5000, checkpoint_interval: 200000, keep_checkpoints: 1}
