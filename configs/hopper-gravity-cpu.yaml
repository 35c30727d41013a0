# The cpu-profile benchmark on hopper-gravity-m-m as committed in results/cpu/ and RESULTS.md:
#   dmc sweep configs/hopper-gravity-cpu.yaml
# Source: 1M transitions of the bundled hopper-source medium policy (made on first use, seed 0).
# Target: the published OTDF/ODRL file (5k transitions), as in the paper; paths are relative to
# this file, so ../shared must sit beside the repository.
tasks: [hopper-gravity-m-m]
algos: [dmc, iql, otdf, dara, igdf, srpo, bosa]
seeds: [0, 1, 2]
profile: cpu
backend: local
threads: 1
out: sweeps/hopper-gravity-cpu
publish: results
data:
  hopper-gravity-m-m:
    target: ../../shared/data/otdf/hopper_gravity_0.5_medium.hdf5
