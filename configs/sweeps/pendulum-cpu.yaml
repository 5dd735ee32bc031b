# `afterstate sweep` grid: the Pendulum-v1 comparison at the CPU budget (configs/pendulum.yaml:
# Table 4's settings, 10K env steps, one update per env step, an evaluation every 1K), 5 seeds:
# every algorithm and its afterstate form. The AR forms are the ones of the 2026-12-12 table;
# as-sac and as-sac-gt are the paper's "Ours" and its exact-model form.
#   afterstate sweep configs/sweeps/pendulum-cpu.yaml --out runs/pendulum-cpu --jobs 2
#   afterstate report runs/pendulum-cpu --out runs/pendulum-cpu/report
#   python -m benchmarks.learning.curves runs/pendulum-cpu --threshold -200 --early 1000-5100   # steps to -200, early area
config: configs/pendulum.yaml
algos: [sac, as-sac, as-sac-ar, as-sac-gt, as-sac-ar-gt, td3, as-td3-ar, ddpg, as-ddpg-ar]
envs: [Pendulum-v1]
seeds: 5
