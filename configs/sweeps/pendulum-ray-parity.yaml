# `afterstate sweep` grid: learning parity of the Ray runtime on Pendulum-v1 (configs/pendulum.yaml,
# 10K env steps, 5 seeds): AS-SAC-AR through Ray actors (2 env workers, the rate limiter at the
# local runtime's 1 update per env step), against the local rows of pendulum-cpu.yaml. A report
# labels both AS-SAC-AR (the runtime is no part of a label), so each goes to its own folder.
#   afterstate sweep configs/sweeps/pendulum-ray-parity.yaml --out runs/pendulum-ray --jobs 2
#   python -m benchmarks.learning.curves runs/pendulum-ray runs/pendulum-cpu/as-sac-ar-* --threshold -200 --early 1000-5100
config: configs/pendulum.yaml
algos: [as-sac-ar-ray]
variants:
  as-sac-ar-ray: {algo: as-sac, reward_in_actor: true, runtime: ray, num_workers: 2}
envs: [Pendulum-v1]
seeds: 5
