# `afterstate sweep` grid: the paper's Fig. 5, MBPO against MBPO + AS on Ant, HalfCheetah, Hopper and
# Walker2d at the original MBPO settings (configs/mbpo-hopper.yaml: 7 x 4 x 200 ensemble, a fit every
# 250 env steps, 100K rollouts, 20 SAC updates per env step, 5% real data), FOR A GPU MACHINE OR
# CLUSTER: hours of GPU time per run. Per task, the original's budget (epochs of 1000 env steps) and
# rollout-length schedule (mbpo/examples/config/mujoco/*.py; learners.mbpo.ROLLOUT_SCHEDULES):
# Hopper 125 epochs, k 1 -> 15 over epochs 20 -> 100; Walker2d 300, k 1; HalfCheetah 400, k 1;
# Ant 300, k 1 -> 25 over 20 -> 100, its observation cut to 27 dimensions as the original's (no
# contact forces). Not as the original: the envs are v5.
#   afterstate sweep configs/sweeps/mbpo-paper.yaml --address auto --out /app/runs/mbpo-paper
#   afterstate report /app/runs/mbpo-paper --columns MBPO,MBPO-AS
config: configs/mbpo-hopper.yaml
algos: [mbpo, mbpo-as]
envs:
  Hopper-v5: {total_steps: 125000, rollout_schedule: [20, 100, 1, 15]}
  Walker2d-v5: {total_steps: 300000, rollout_schedule: [20, 150, 1, 1]}
  HalfCheetah-v5: {total_steps: 400000, rollout_schedule: [20, 150, 1, 1]}
  Ant-v5: {total_steps: 300000, rollout_schedule: [20, 100, 1, 25], env_kwargs: {include_cfrc_ext_in_observation: false}}
seeds: 3
