# `afterstate sweep` grid: what the dynamics model predicts, Pendulum-v1 at the CPU budget
# (configs/pendulum.yaml), 5 seeds: AS-SAC ("Ours") with the normalised Δs on an identity skip
# (dynamics_target: delta, this project's default) against D.2's model of s₁ itself
# (dynamics_target: next_state, the paper's form), both run from the same commit.
#   afterstate sweep configs/sweeps/dynamics-target-cpu.yaml --out runs/dynamics-target-cpu --jobs 1
#   afterstate report runs/dynamics-target-cpu
#   python -m benchmarks.learning.curves runs/dynamics-target-cpu --threshold -200 --early 1000-5100 --within 4100
config: configs/pendulum.yaml
algos: [as-sac-delta, as-sac-nextstate]
variants:
  as-sac-delta: {algo: as-sac, reward_in_actor: false, dynamics_target: delta}
  as-sac-nextstate: {algo: as-sac, reward_in_actor: false, dynamics_target: next_state}
envs: [Pendulum-v1]
seeds: 5
