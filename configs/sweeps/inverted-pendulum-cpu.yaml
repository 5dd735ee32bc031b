# `afterstate sweep` grid: SAC and AS-SAC on InvertedPendulum-v5, a Gymnasium env with no task
# entry here (the general path: no ground-truth model, no known termination function, so
# AS-SAC masks V′ with the world model's learned termination classifier), 3 seeds.
# Base: configs/pendulum.yaml's settings (16 envs, one update per env step, 1,000 warm-up steps);
# training episodes of Gymnasium's own 1,000 steps; 30K env steps; an evaluation every 2,000 on
# 5 episodes.
#   afterstate sweep configs/sweeps/inverted-pendulum-cpu.yaml --out runs/inverted-pendulum-cpu --jobs 1
#   afterstate report runs/inverted-pendulum-cpu
#   python -m benchmarks.learning.curves runs/inverted-pendulum-cpu --threshold 1000
config: configs/pendulum.yaml
algos: [sac, as-sac]
envs: [InvertedPendulum-v5]
seeds: 3
set:
  max_episode_steps: 1000
  total_steps: 30000
  eval_interval: 2000
  eval_episodes: 5
  checkpoint_interval: 3000
