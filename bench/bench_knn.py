"""Speed and accuracy of the default k-NN gap score against exact search, at 1M source x 5k target.

Data: the hopper-gravity stand-in of bench/oracle_report.py (source: hopper-source rollouts of a
random policy and a noisy behaviour clone, plus target-like (s, a) replayed in the source simulator;
target: the published OTDF hopper_gravity_0.5_medium file, 5k transitions).

The exact 1M self search costs ~24 min on 2 cores, so the exact reference is computed for a random
subset of query rows (exactly: those rows against the full 1M source set and the full target set),
and the default's scores on the same rows are compared with it: Spearman of rho (= of w, which is
a decreasing function of rho), agreement of the top-50% selection (by the subset's median), and the
recall of the k-th source neighbour distance. ``--alternatives`` also scores those rows with a random
subsample of the source as the reference set (with its density correction), the approach the
default does not use.

    .venv/bin/python bench/bench_knn.py [--n 1000000] [--queries 20000] [--conditional] [--alternatives]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parent))
import oracle_report  # noqa: E402  (the stand-in data)

from dmc.gap import SearchConfig, knn_scores  # noqa: E402
from dmc.gap.knn import source_standardizer  # noqa: E402
from dmc.gap.search import _exact_dists, _finish  # noqa: E402
from dmc.paths import dmc_home  # noqa: E402


def machine() -> dict:
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
    model = next((ln.split(":", 1)[1].strip() for ln in lscpu if ln.startswith("Model name")), platform.processor())
    import faiss

    return {"nproc": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)), "cpu": model,
            "faiss": faiss.__version__, "gpus": faiss.get_num_gpus(), "loadavg_start": os.getloadavg()}


def exact_rows(xq_rows: np.ndarray, rows: np.ndarray | None, base: np.ndarray, k: int) -> np.ndarray:
    """Exact k-th L2 distances of the given query rows to ``base`` (rows: their ids in base, for self search)."""
    import faiss

    need = k + 1 if rows is not None else k
    out = np.empty(len(xq_rows))
    step = 32768  # FAISS's brute force is ~4x slower per pair in calls of 4096 queries than of 32768
    for s in range(0, len(xq_rows), step):
        e = min(s + step, len(xq_rows))
        _, ids = faiss.knn(xq_rows[s:e], base, need)
        d = _exact_dists(xq_rows[s:e], base, ids)
        out[s:e] = _finish(d, ids, None if rows is None else rows[s:e], k)[:, k - 1]
    return out


def features(source, target, sa_only: bool, standardize: bool = True):
    xs, xt = source.sas(), target.sas()
    mean, std = source_standardizer(xs)
    if sa_only:
        n = source.obs_dim + source.action_dim
        xs, xt, mean, std = xs[:, :n], xt[:, :n], mean[:n], std[:n]
    if standardize:
        xs, xt = (xs - mean) / std, (xt - mean) / std
    return np.ascontiguousarray(xs, dtype=np.float32), np.ascontiguousarray(xt, dtype=np.float32)


def compare(rho_exact: np.ndarray, rho: np.ndarray) -> dict:
    top_e, top_d = rho_exact <= np.median(rho_exact), rho <= np.median(rho)
    return {"spearman": float(spearmanr(rho_exact, rho).statistic),
            "top50_agreement": float((top_e & top_d).sum() / top_e.sum()),
            "mean_rho_shift": float(np.mean(rho - rho_exact))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1_000_000)
    p.add_argument("--queries", type=int, default=20_000, help="rows with an exact reference")
    p.add_argument("--k", type=int, default=5)
    p.add_argument("--conditional", action="store_true", help="also time and check knn-conditional")
    p.add_argument("--nprobe", type=int, help="IVF probes (default: the library's)")
    p.add_argument("--conditional-nprobe-factor", type=int, help="the conditional's nprobe factor "
                   "(default: the library's)")
    p.add_argument("--alternatives", action="store_true", help="also check a subsampled reference set")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)

    info = machine()
    source, target = oracle_report.cached_standin("hopper-gravity", args.n, 0)
    n, k = len(source), args.k
    rng = np.random.default_rng(123)
    rows = np.sort(rng.choice(n, min(args.queries, n), replace=False))
    results = {"machine": info, "n_source": n, "n_target": len(target), "k": k, "queries": len(rows),
               "command": " ".join(["bench/bench_knn.py"] + (argv if argv is not None else sys.argv[1:]))}

    estimators = ["knn"] + (["knn-conditional"] if args.conditional else [])
    parts: dict[str, tuple] = {}
    for est in estimators:
        t0 = time.time()
        factor = args.conditional_nprobe_factor if est == "knn-conditional" else None
        res = knn_scores(source, target, k=k, estimator=est,
                         search=SearchConfig(nprobe=args.nprobe, nprobe_factor=factor))
        t_default = time.time() - t0
        print(f"{est}: default {t_default:.1f} s", file=sys.stderr)
        t0 = time.time()
        for name, sa_only in [("sas", False)] + ([("sa", True)] if est == "knn-conditional" else []):
            if name not in parts:  # the exact reference rows, computed once per feature set and cached
                cache = dmc_home() / "bench" / f"exact_rows_{Path(str(source.origin)).stem}_{len(rows)}_{k}_{name}.npz"
                if cache.exists():
                    with np.load(cache, allow_pickle=False) as z:
                        parts[name] = (z["nu_t"], z["nu_s"], float(z["t_s"]), float(z["t_t"]))
                    print(f"exact reference rows from {cache} (timed when computed)", file=sys.stderr)
                    continue
                xs, xt = features(source, target, sa_only)
                t1 = time.time()
                nu_t = exact_rows(xs[rows], None, xt, k)
                t2 = time.time()
                nu_s = exact_rows(xs[rows], rows, xs, k)
                parts[name] = (nu_t, nu_s, time.time() - t2, t2 - t1)
                np.savez(cache, nu_t=nu_t, nu_s=nu_s, t_s=parts[name][2], t_t=parts[name][3])
        t_rows = sum(parts[f][2] + parts[f][3] for f in (["sas", "sa"] if est == "knn-conditional" else ["sas"]))
        rho_sas = np.log(parts["sas"][0]) - np.log(parts["sas"][1])
        rho_exact = rho_sas if est == "knn" else rho_sas - (np.log(parts["sa"][0]) - np.log(parts["sa"][1]))
        entry = {
            "default_seconds": round(t_default, 1),
            "search": res.config["search"],
            "exact_rows_seconds": round(t_rows, 1),
            # What --exact would take for all N rows: the self search scaled up, the target search likewise.
            "exact_full_seconds_extrapolated": round(t_rows * n / len(rows), 0),
            **compare(rho_exact, res.rho[rows]),
            "nu_source_recall": float(np.mean(np.isclose(res.nu_source[rows], parts["sas"][1], rtol=1e-6))),
        }
        results[est] = entry
        print(json.dumps({est: entry}), file=sys.stderr)

    if args.alternatives:
        xs, xt = features(source, target, False)
        nu_t, nu_s = parts["sas"][:2]
        rho_exact = np.log(nu_t) - np.log(nu_s)
        d = xs.shape[1]
        alt = {}
        for m in (20_000, 100_000):
            ref = np.sort(rng.choice(n, m, replace=False))
            t0 = time.time()
            # A query that is in the subsample must not find itself: map its id into the subsample.
            pos = np.searchsorted(ref, rows)
            inside = (pos < m) & (ref[np.minimum(pos, m - 1)] == rows)
            nu_m = np.empty(len(rows))
            nu_m[~inside] = exact_rows(xs[rows[~inside]], None, xs[ref], k)
            nu_m[inside] = exact_rows(xs[rows[inside]], pos[inside], xs[ref], k)
            dt = time.time() - t0
            correction = np.log((n - 1) / m) / d  # uniform-density correction: a constant, so w is unchanged
            rho_m = np.log(nu_t) - np.log(nu_m) + correction
            alt[f"subsample_{m}"] = {"full_seconds_extrapolated": round(dt * n / len(rows), 0),
                                     "correction": correction, **compare(rho_exact, rho_m)}
            print(json.dumps({f"subsample_{m}": alt[f"subsample_{m}"]}), file=sys.stderr)
        results["alternatives"] = alt

    info["loadavg_end"] = os.getloadavg()
    print(json.dumps(results, indent=2, default=float))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
