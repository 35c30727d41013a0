"""Does guidance move samples toward the target domain? The real-task check of dmc.diffusion.

Given a source dataset, a target dataset and the target domain: score the source with the k-NN
estimator, train the guided diffusion, sample with guidance (w) and without (w = 0), then for the
source and both sample sets report

* w and rho re-scored on the source's scale (k-th NN distances to the real source and the target,
  the source's own standardisation and rho_min), and the share above the source's 90th-pct w;
* the oracle gap in the target simulator (``dmc.gap.oracle.oracle_gap``): lower = closer to target;
* the one-step error of s' in the source simulator and the reward error (|r − r_sim|): whether the
  samples are physically plausible transitions of the data they were trained on;
* what each set does next to the target's states (``action_gap``): for each target row its 5
  nearest rows of the set by state, their distance and ‖a − a_tar‖², by the target row's step in
  its episode, with the target's own other rows as the floor: whether a set carries the target's
  behaviour at the target's states or the source's (the mechanism in docs/results-intro.md, "a
  target behaviour that passes 0.03 rad from termination").

    .venv/bin/python bench/diffusion_gap_report.py --source S.hdf5 --target T.hdf5 \\
        --domain hopper-gravity --profile cpu --json report.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))  # fall_report's episode bins


def rescore(source, synth, target, k, stats, rho_min):
    """rho and w of ``synth`` rows against the real source and the target (no self-exclusion needed)."""
    from dmc.gap.search import SearchConfig, knn_distances

    mean, std = stats
    z = lambda t: np.ascontiguousarray((t.sas() - mean) / std, np.float32)
    q, xs, xt = z(synth), z(source), z(target)
    cfg = SearchConfig(quiet=True)
    floor = 1e-6 * float(np.sqrt(np.var(xs, axis=0).sum()) or 1.0)
    nu_t = np.maximum(knn_distances(q, xt, k, cfg)[0][:, k - 1], floor)
    nu_s = np.maximum(knn_distances(q, xs, k, cfg)[0][:, k - 1], floor)
    rho = np.log(nu_t) - np.log(nu_s)  # DmC Eq. 7
    return rho, 1.0 / (1.0 + np.maximum(rho - rho_min, 0.0))  # DmC's w on the source's scale


def action_gap(data, target, s_mean, s_std, k: int = 5, exclude_self: bool = False) -> dict:
    """What ``data`` does next to the target's states: for each target row, its ``k`` nearest rows
    of ``data`` by state (standardised by the source's state statistics), their mean distance and
    mean ‖a − a_tar‖², averaged over the target rows of each time-in-episode bin (fall_report's
    BINS: the first 30 steps are where the unguided policies fall). With ``exclude_self`` (``data``
    is the target) each row's own match is skipped, so those numbers are the same-behaviour floor."""
    import faiss

    from fall_report import BINS, episode_steps

    z = lambda o: np.ascontiguousarray((o - s_mean) / s_std, np.float32)
    index = faiss.IndexFlatL2(data.observations.shape[1])
    index.add(z(data.observations))
    d2, ids = index.search(z(target.observations), k + int(exclude_self))
    d2, ids = d2[:, int(exclude_self):], ids[:, int(exclude_self):]
    gap = ((data.actions[ids] - target.actions[:, None, :]) ** 2).sum(-1).mean(1)
    dist = np.sqrt(np.maximum(d2, 0.0)).mean(1)
    t = episode_steps(target)
    out = {"k": k, "state_distance": float(dist.mean()), "action_gap": float(gap.mean())}
    for lo, hi in BINS:
        m = (t >= lo) & (t < hi)
        if m.any():
            out[f"action_gap_steps_{lo}_{hi}"] = float(gap[m].mean())
            out[f"state_distance_steps_{lo}_{hi}"] = float(dist[m].mean())
    return out


def plausibility(data, domain, std, rows):
    """Median normalised one-step error of s' and median |reward error| in ``domain``'s simulator."""
    from dmc.domains import Simulator

    sim = Simulator(domain)
    try:
        nxt, rew, _ = sim.one_step(data.observations[rows], data.actions[rows])
    finally:
        sim.close()
    err = np.linalg.norm((nxt - data.next_observations[rows]) / std, axis=1)
    return float(np.median(err)), float(np.median(np.abs(rew - data.rewards[rows])))


def input_args(ap, profile: str) -> None:
    """The arguments this report and ``guidance_grid.py`` share: the data, the domain, the diffusion profile."""
    ap.add_argument("--source", required=True)
    ap.add_argument("--target", required=True)
    ap.add_argument("--domain", required=True, help="the target domain, e.g. hopper-gravity")
    ap.add_argument("--profile", default=profile, help=f"diffusion profile (default {profile})")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="diffusion profile override (repeatable)")


def scored_inputs(args):
    """The domain, source, target, k-NN result and the scores a model is trained on (``--scores``'s, else
    the k-NN result's): the inputs of this report and of ``guidance_grid.py``."""
    from dmc.data import load
    from dmc.domains import get_domain
    from dmc.gap import knn_scores  # imported late: dmc.gap is a separate stage

    d = get_domain(args.domain)
    source, target = load(args.source, domain=d), load(args.target, domain=d)
    res = knn_scores(source, target, k=args.k, quiet=args.quiet)
    scores = res.scores
    if args.scores:
        scores = np.load(args.scores, allow_pickle=False)
        if scores.shape != (len(source),):
            sys.exit(f"--scores {args.scores}: shape {scores.shape}, expected ({len(source)},) for {args.source}")
    return d, source, target, res, scores


def print_report(report: dict) -> None:
    """The report's tables in Markdown."""
    from fall_report import BINS

    print("| set | w mean | rho mean | share w ≥ src p90 | oracle gap (median) | oracle gap (mean) "
          "| source 1-step err | reward err | terminals |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, r in report["sets"].items():
        print(f"| {name} | {r['w_mean']:.3f} | {r['rho_mean']:.3f} | {r['share_w_above_source_p90']:.3f} "
              f"| {r['oracle_gap_median']:.3f} | {r['oracle_gap_mean']:.3f} | {r['source_one_step_error_median']:.3f} "
              f"| {r['reward_error_median']:.3f} | {r['terminal_rate']:.3f} |")
    bins = [f"{lo}_{hi}" for lo, hi in BINS]
    print(f"\nNext to the target's states ({report['target_reference']['k']} nearest rows of each set per target row): state "
          "distance / ‖a − a_tar‖², by the target row's step in its episode")
    print("| set | all steps | " + " | ".join(f"steps {b.replace('_', '–')}" for b in bins) + " |")
    print("|---|---|" + "---|" * len(bins))
    for name, r in [("target (own other rows: the floor)", report["target_reference"])] + [(n, r["near_target"]) for n, r in report["sets"].items()]:
        cells = [f"{r[f'state_distance_steps_{b}']:.2f} / {r[f'action_gap_steps_{b}']:.3f}"
                 if f"action_gap_steps_{b}" in r else "–" for b in bins]
        print(f"| {name} | {r['state_distance']:.2f} / {r['action_gap']:.3f} | " + " | ".join(cells) + " |")
    print(f"target action variance E‖a − ā‖² = {report['target_reference']['action_variance']:.3f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    input_args(ap, profile="demo")
    ap.add_argument("--samples", type=int, default=20_000, help="samples per guidance setting")
    ap.add_argument("--guidance", type=float, default=None, help="default: the profile's (1.2)")
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--eval", type=int, default=2000, help="rows per set simulated for the physics checks")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scores", help="the source's k-NN scores (.npy, e.g. a run's cached scores stage) instead "
                    "of computing them; the model must have been trained on these")
    ap.add_argument("--checkpoint", help="diffusion checkpoint to reuse (e.g. a run's cached diffusion stage "
                    "model.msgpack); trained and written there if absent")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--json", help="write the report here too")
    args = ap.parse_args(argv)

    from dmc.diffusion import fit, generate, get_profile
    from dmc.diffusion.profiles import parse_overrides
    from dmc.gap.knn import source_standardizer
    from dmc.gap.oracle import oracle_gap
    from dmc.paths import file_sha256, write_text_atomic

    t0 = time.time()
    d, source, target, res, scores = scored_inputs(args)
    rho_min = float(res.rho.min())
    stats = source_standardizer(source.sas())
    profile = get_profile(args.profile, **parse_overrides(args.set))
    model = fit(source, scores, profile, seed=args.seed, checkpoint=args.checkpoint, quiet=args.quiet)
    t_fit = time.time() - t0
    w = profile.guidance if args.guidance is None else args.guidance
    w90 = float(np.percentile(scores, 90))
    top = np.flatnonzero(scores >= w90)  # the band guidance asks for (y is the 90th–100th percentile)
    sets = {"source": (source, scores, res.rho), "source top 10%": (source.select(top), scores[top], res.rho[top])}
    for name, g in (("guided", w), ("unguided", 0.0)):
        synth, _ = generate(model, scores, n=args.samples, guidance=g, seed=args.seed, quiet=args.quiet)
        rho, ws = rescore(source, synth, target, args.k, stats, rho_min)
        sets[name] = (synth, ws, rho)

    std = source.next_observations.std(0)
    std = np.where(std > 1e-8, std, 1.0)
    rng = np.random.default_rng(args.seed)
    s_mean, s_std = source_standardizer(source.observations)
    target_ref = action_gap(target, target, s_mean, s_std, exclude_self=True)
    target_ref["action_variance"] = float(((target.actions - target.actions.mean(0)) ** 2).sum(1).mean())
    report = {"source": args.source, "target": args.target, "source_sha256": file_sha256(args.source),
              "target_sha256": file_sha256(args.target), "domain": d.name, "profile": profile.name,
              "guidance": w, "samples": args.samples, "fit_seconds": round(t_fit, 1),
              "target_reference": target_ref, "sets": {}}
    for name, (data, ws, rho) in sets.items():
        rows = np.sort(rng.choice(len(data), min(args.eval, len(data)), replace=False))
        gap = oracle_gap(data.select(rows), d)
        src_err, rew_err = plausibility(data, d.source, std, rows)
        report["sets"][name] = {
            "n": len(data), "w_mean": float(np.mean(ws)), "rho_mean": float(np.mean(rho)),
            "share_w_above_source_p90": float(np.mean(ws >= w90)),
            "oracle_gap_median": float(np.nanmedian(gap)), "oracle_gap_mean": float(np.nanmean(gap)),
            "oracle_gap_p90": float(np.nanpercentile(gap, 90)),
            "source_one_step_error_median": src_err, "reward_error_median": rew_err,
            "terminal_rate": float(data.terminals.mean()),
            "near_target": action_gap(data, target, s_mean, s_std),
        }
    if args.json:
        write_text_atomic(args.json, json.dumps(report, indent=2))
    print(f"{d.name}: {args.source} (n={len(source)}) vs {args.target} (n={len(target)}); profile {profile.name}, "
          f"w={w:g}, fit {t_fit:.0f}s")
    print_report(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
