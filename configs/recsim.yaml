# RecSim (appendix C), the paper's Table 4 column: 1M env steps, 16 parallel envs, 20-step
# episodes, critic learning rate 1e-3, batch 256, replay 500K, γ 0.99, evaluation ε 0; the
# DQN of D.4 (an MLP 128-64-1 on [user, item]). Choose the agent with --algo / --set:
#   DQN:            --algo dqn
#   AS-DQN:         --algo as-dqn            (critic_input afterstate; C.2: π(s) = argmax f_rew + γ·V(f_trans(s, a)))
#   AS-DQN-Latent:  --algo as-dqn-latent     (V on the dynamics encoder's latent)
# The user's interest moves as C.1 writes it (interest_update: whole, the default); RecSim's
# per-category mask is --set interest_update=category (the form of the RecSim results before it).
# Not given by the paper, and chosen here: one update per vector step of the 16 envs (the
# paper's MuJoCo ratio), ε-greedy from 1.0 to 0.05 over the first 5,000 updates (80K env steps),
# a Polyak target (τ 0.005), the user and catalogue model's values (envs/recsim.py), and 10K
# warm-up steps. The paper's actor lr (1e-4) has no actor to apply to in DQN.
task:
  env: afterstate_rl/RecSim-v0
  num_envs: 16
algo:
  algo: dqn
  gamma: 0.99
  batch_size: 256
  critic_lr: 1.0e-3
  hidden_sizes: [128, 64]
runtime:
  total_steps: 1000000
  buffer_size: 500000
  warmup_steps: 10000
  updates_per_step: 0.0625
  eval_interval: 20000
  eval_episodes: 100
  log_interval: 5000
  checkpoint_interval: 100000
