# The benchmark campaign of docs/protocol.md: the 24 medium-source tasks, the protocol's algorithms,
# seeds 0-2 at the cpu profile, the published targets, records published to results/protocol/.
#   dmc sweep configs/campaign.yaml --plan                  # predicted core-hours, nothing run
#   dmc sweep configs/campaign.yaml                         # all of it (skips what is done, resumes the rest)
#   dmc sweep configs/campaign.yaml --tasks hopper-gravity-m-m --algos dmc,iql --seeds 0   # a slice
# Run from the repository root with ../shared beside it (or --target-dir DIR with the published files).
# Order: the 8 m-m tasks, then the 8 m-e, then the 8 m-me (seed-major: every task's seed 0 first).
# `also`: the protocol's baselines on the 8 m-m tasks, OTDF on seeds 0-2 and DARA, BOSA, SRPO, IGDF on seed 0;
# --tasks/--algos/--seeds keep of them only what is in the slice asked for.
tasks: [hopper-gravity-m-m, hopper-kinematic-m-m, walker2d-gravity-m-m, walker2d-kinematic-m-m,
        halfcheetah-gravity-m-m, halfcheetah-kinematic-m-m, ant-gravity-m-m, ant-kinematic-m-m,
        hopper-gravity-m-e, hopper-kinematic-m-e, walker2d-gravity-m-e, walker2d-kinematic-m-e,
        halfcheetah-gravity-m-e, halfcheetah-kinematic-m-e, ant-gravity-m-e, ant-kinematic-m-e,
        hopper-gravity-m-me, hopper-kinematic-m-me, walker2d-gravity-m-me, walker2d-kinematic-m-me,
        halfcheetah-gravity-m-me, halfcheetah-kinematic-m-me, ant-gravity-m-me, ant-kinematic-m-me]
algos: [dmc, dmc-robust, iql, iql-target]
seeds: [0, 1, 2]
profile: cpu
backend: local
threads: 1
out: sweeps/campaign
publish: results/protocol
target_dir: ../shared/data/otdf
also:
  - tasks: [hopper-gravity-m-m, hopper-kinematic-m-m, walker2d-gravity-m-m, walker2d-kinematic-m-m,
           halfcheetah-gravity-m-m, halfcheetah-kinematic-m-m, ant-gravity-m-m, ant-kinematic-m-m]
    algos: [otdf]
    seeds: [0, 1, 2]
  - tasks: [hopper-gravity-m-m, hopper-kinematic-m-m, walker2d-gravity-m-m, walker2d-kinematic-m-m,
           halfcheetah-gravity-m-m, halfcheetah-kinematic-m-m, ant-gravity-m-m, ant-kinematic-m-m]
    algos: [dara, bosa, srpo, igdf]
    seeds: [0]
