# The cpu-profile runs on walker2d-kinematic-m-e committed in results/cpu/ (seed 0):
#   dmc sweep configs/walker2d-kinematic-cpu.yaml
# Source: 1M transitions of the bundled walker2d-source medium policy; target: 5 episodes of the
# bundled walker2d-kinematic expert (there is no published file for this pair in ../shared); both
# made on first use, seed 0.
tasks: [walker2d-kinematic-m-e]
algos: [dmc, iql, iql-target, igdf, dara]
seeds: [0]
profile: cpu
backend: local
threads: 1
out: sweeps/walker2d-kinematic-cpu
publish: results
