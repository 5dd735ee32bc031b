# `afterstate sweep` grid: SAC, AS-SAC, MBPO and MBPO + AS compared on the CPU cut of MBPO (configs/mbpo-hopper-cpu.yaml:
# Hopper-v5, 30K env steps, 2 policy updates per env step, one env): SAC, AS-SAC, MBPO and
# MBPO + AS at equal env steps, 3 seeds. Sample efficiency is the question: plot return against
# env steps. Every algorithm gets the preset's SAC settings; the MBPO keys only matter to mbpo*.
#   afterstate sweep configs/sweeps/mbpo-hopper-cpu.yaml --out runs/mbpo-hopper-cpu --jobs 1
#   afterstate report runs/mbpo-hopper-cpu --columns SAC,AS-SAC,MBPO,MBPO-AS
config: configs/mbpo-hopper-cpu.yaml
algos: [sac, as-sac, mbpo, mbpo-as]
envs: [Hopper-v5]
seeds: 3
