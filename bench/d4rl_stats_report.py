"""Our source datasets' state statistics next to D4RL's published ones.

No D4RL file is reachable here, but the per-dimension state mean and std of D4RL's medium-v2
datasets are published: the Decision Transformer model cards on the Hugging Face hub
(edbeeching/decision-transformer-gym-{hopper,walker2d,halfcheetah}-medium) give the normalisation
its models need, computed over every state of the D4RL file. For each dimension this reports
z = (mean_ours − mean_D4RL) / std_D4RL and std_ours / std_D4RL, and, for the target files given,
the same two numbers, so "how far is our source from D4RL's" reads next to "how far is the
target from it". Episode structure (count, length, return) comes with it.

    .venv/bin/python bench/d4rl_stats_report.py --env hopper SOURCE.hdf5 [--target T.hdf5 ...] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

# D4RL medium-v2 state mean / std, from the Decision Transformer model cards (see the docstring).
D4RL_MEDIUM = {
    "hopper": (
        [1.311279, -0.08469521, -0.5382719, -0.07201576, 0.04932366, 2.1066856, -0.15017354, 0.00878345,
         -0.2848186, -0.18540096, -0.28461286],
        [0.17790751, 0.05444621, 0.21297139, 0.14530419, 0.6124444, 0.85174465, 1.4515252, 0.6751696,
         1.536239, 1.6160746, 5.6072536]),
    "walker2d": (
        [1.218966, 0.14163373, -0.03704914, -0.1381431, 0.51382244, -0.0471911, -0.47288352, 0.04225416,
         2.3948874, -0.03143199, 0.04466356, -0.02390724, -0.10134014, 0.09090938, -0.00419264, -0.12120572,
         -0.5497064],
        [0.12311358, 0.324188, 0.11456084, 0.26230657, 0.5640279, 0.22718786, 0.38373196, 0.7373677, 1.2387927,
         0.7980206, 1.5664079, 1.8092705, 3.0256042, 4.062486, 1.4586568, 3.744569, 5.585129]),
    "halfcheetah": (
        [-0.06845774, 0.01641455, -0.18354906, -0.27624607, -0.34061527, -0.09339716, -0.21321271, -0.08774239,
         5.1730075, -0.04275195, -0.03610836, 0.14053793, 0.06049833, 0.09550975, 0.067391, 0.00562739,
         0.01338279],
        [0.07472999, 0.30234998, 0.3020731, 0.34417078, 0.17619242, 0.5072056, 0.25670078, 0.32948127,
         1.2574149, 0.7600542, 1.9800916, 6.5653625, 7.4663677, 4.472223, 10.566964, 5.6719327, 7.498259]),
}


def compare(observations: np.ndarray, env: str) -> dict:
    """Per-dimension z of the mean and ratio of the std against D4RL's medium-v2, and their summaries."""
    if env not in D4RL_MEDIUM:
        raise ValueError(f"--env: expected one of {', '.join(D4RL_MEDIUM)}, got {env!r}")
    ref_mean, ref_std = (np.asarray(v, np.float64) for v in D4RL_MEDIUM[env])
    obs = np.asarray(observations, np.float64)
    if obs.shape[1] != len(ref_mean):
        raise ValueError(f"observations are {obs.shape[1]} wide; D4RL's {env} states are {len(ref_mean)} wide")
    mean, std = obs.mean(0), obs.std(0)
    z = (mean - ref_mean) / ref_std
    ratio = std / ref_std
    return {"mean": mean.round(4).tolist(), "std": std.round(4).tolist(),
            "z_mean": z.round(3).tolist(), "std_ratio": ratio.round(3).tolist(),
            "max_abs_z": float(np.abs(z).max()), "mean_abs_z": float(np.abs(z).mean()),
            "std_ratio_range": [float(ratio.min()), float(ratio.max())]}


def episodes(data) -> dict:
    """The episode structure from ``dmc.data.info.summarize`` (complete episodes only, as everywhere)."""
    from dmc.data.info import summarize

    info = summarize(data)
    return {"rows": info["n"], "episodes": info["episodes"], "terminals": info["terminals"],
            "mean_length": info["episode_length"]["mean"], "return_mean": info["returns"]["mean"],
            "return_std": info["returns"]["std"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", help="a dataset file (D4RL keys), e.g. ~/.cache/dmc/datasets/hopper-source-medium-....hdf5")
    ap.add_argument("--env", required=True, choices=sorted(D4RL_MEDIUM))
    ap.add_argument("--target", action="append", default=[], help="target files to place on the same scale")
    ap.add_argument("--json", help="write the numbers here too")
    args = ap.parse_args(argv)

    from dmc.data import load
    from dmc.paths import file_sha256, write_text_atomic

    report = {"env": args.env, "reference": "D4RL medium-v2 state mean/std (Decision Transformer model cards)",
              "sets": []}
    for role, path in [("source", args.source)] + [("target", t) for t in args.target]:
        data = load(path)
        report["sets"].append({"role": role, "file": path, "sha256": file_sha256(path), **episodes(data),
                               **compare(data.observations, args.env)})
    # how far each target's state mean is from our source's and from D4RL's, in D4RL std units
    z_src = np.asarray(report["sets"][0]["z_mean"])
    for t in report["sets"][1:]:
        z_t = np.asarray(t["z_mean"])
        t["mean_distance_to_our_source"] = float(np.linalg.norm(z_t - z_src))
        t["mean_distance_to_d4rl"] = float(np.linalg.norm(z_t))
    for s in report["sets"]:
        print(f"{s['role']:<7} {s['file'].rsplit('/', 1)[-1]:<48} |z| mean {s['mean_abs_z']:.2f} max {s['max_abs_z']:.2f}"
              f"  std ratio {s['std_ratio_range'][0]:.2f}..{s['std_ratio_range'][1]:.2f}"
              f"  episodes {s['episodes']} mean length {s['mean_length']:.0f} return {s['return_mean']:.0f}")
        print("        z per dim:", " ".join(f"{v:+.2f}" for v in s["z_mean"]))
        print("        std ratio:", " ".join(f"{v:.2f}" for v in s["std_ratio"]))
        if "mean_distance_to_d4rl" in s:
            print(f"        its state mean is {s['mean_distance_to_our_source']:.2f} from our source's and "
                  f"{s['mean_distance_to_d4rl']:.2f} from D4RL medium's (D4RL std units, L2 over dims)")
    if args.json:
        write_text_atomic(args.json, json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
