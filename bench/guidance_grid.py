"""Does the guidance work, and at what budget? Sample quality of one trained denoiser over a grid of
guidance weight w (Eq. 4), condition band κ (Sec. 5.2) and Heun steps, against the source itself.

For every grid point: draw ``--samples`` rows, then on ``--eval`` of them

* the oracle gap: the one-step error of s' in the *target* simulator (lower = closer to the target's
  dynamics; the paper's Fig. 5 claim is that guided samples are lower than the source);
* the one-step error in the *source* simulator (0 for real rows: are the samples consistent
  dynamics of the data the model was trained on?), and the reward error;

both as ‖(f(s, a) − s') / std‖ with the *source's* s' std for every set, so the sets share one scale
(``bench/diffusion_gap_report.py`` divides by each set's own std). Also w and ρ re-scored against the
real source and target (Eq. 7, 9), and what the learner keeps (Eq. 10, ξ = 0.5, rows ranked in each
batch of the stage's real:synthetic mix): the synthetic rows' share kept when ranked by their
condition y (what the learner does: a synthetic row's score is its y) and when ranked by their
re-scored w (what they would keep if scored as real rows are).

    .venv/bin/python bench/guidance_grid.py --source S.hdf5 --target T.hdf5 --domain hopper-gravity \\
        --profile cpu --set train_steps=10000 --checkpoint M/model.msgpack --scores SC/scores.npy \\
        --json results/diffusion-gap/grid-hopper-gravity-m-m-w512-s10k.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from diffusion_gap_report import input_args, rescore, scored_inputs  # noqa: E402

# (w, κ, Heun steps): the w sweep at the profile's κ and steps, κ = 80, and the sampler's steps
DEFAULT_GRID = ([(w, 90.0, None) for w in (0.0, 0.5, 1.2, 2.0, 4.0)] + [(1.2, 80.0, None), (4.0, 80.0, None)]
                + [(w, 90.0, s) for s in (18, 128) for w in (0.0, 1.2)])


def one_step_errors(data, domain, std, rows) -> tuple[np.ndarray, np.ndarray]:
    """‖(f_domain(s, a) − s') / std‖ and |r − r_sim| per row of ``rows``."""
    from dmc.data.check import simulate

    nxt, rew = simulate(data, domain, rows)
    return np.linalg.norm((nxt - data.next_observations[rows]) / std, axis=1), np.abs(rew - data.rewards[rows])


def kept_share(real_scores, synth_scores, synth_share: float, xi: float = 0.5, batch: int = 256,
               batches: int = 400, seed: int = 0) -> dict:
    """Monte-Carlo of the learner's filter: batches of ``batch`` rows, ``synth_share`` of them synthetic,
    the top int(B (1 − ξ)) by score kept (Eq. 10 with the official top-k). Returns the share of
    synthetic rows kept and the share of kept rows that are synthetic."""
    rng = np.random.default_rng(seed)
    keep = max(1, int(batch * (1.0 - xi)))
    n_syn = int(round(batch * synth_share))
    kept = 0
    for _ in range(batches):
        r = rng.choice(real_scores, batch - n_syn)
        s = rng.choice(synth_scores, n_syn)
        order = np.argsort(-np.concatenate([r, s]), kind="stable")[:keep]
        kept += int((order >= batch - n_syn).sum())
    return {"synthetic_kept": kept / max(n_syn * batches, 1), "kept_synthetic_share": kept / (keep * batches)}


def summarise(errs: np.ndarray) -> dict:
    return {"median": float(np.nanmedian(errs)), "mean": float(np.nanmean(errs)),
            "p90": float(np.nanpercentile(errs, 90))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    input_args(ap, profile="cpu")
    ap.add_argument("--task", help="the task name written into the record, e.g. hopper-gravity-m-m")
    ap.add_argument("--samples", type=int, default=10_000, help="samples per grid point")
    ap.add_argument("--eval", type=int, default=1000, help="rows per set simulated")
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--synthetic-share", type=float, default=0.5,
                    help="synthetic share of a learner batch for the kept-share estimate (the official "
                         "rule's max(N, 1M)/(N + max(N, 1M)) = 0.5 at N = 1M)")
    ap.add_argument("--grid", help="w:kappa:steps,... (steps 0 = the profile's); default: the w sweep "
                    "0, 0.5, 1.2, 2, 4 at κ 90, w 1.2 and 4 at κ 80, w 0 and 1.2 at Heun 18 and 128")
    ap.add_argument("--scores", help="the source's k-NN scores the model was trained on (.npy)")
    ap.add_argument("--checkpoint", required=True, help="diffusion checkpoint; trained and written there if absent")
    ap.add_argument("--json", help="write the record here")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    from dmc.diffusion import fit, generate, get_profile
    from dmc.diffusion.profiles import parse_overrides
    from dmc.gap.knn import source_standardizer
    from dmc.paths import file_sha256, write_text_atomic

    grid = DEFAULT_GRID
    if args.grid:
        try:
            grid = [(float(w), float(k), int(s) or None) for w, k, s in (g.split(":") for g in args.grid.split(","))]
        except ValueError:
            sys.exit(f"--grid {args.grid!r}: expected w:kappa:steps,... e.g. 0:90:0,1.2:90:32")
    d, source, target, res, scores = scored_inputs(args)
    rho_min = float(res.rho.min())
    stats = source_standardizer(source.sas())
    profile = get_profile(args.profile, **parse_overrides(args.set))
    existed = Path(args.checkpoint).exists()
    t0 = time.time()
    model = fit(source, scores, profile, seed=args.seed, checkpoint=args.checkpoint, quiet=args.quiet)
    fit_s = time.time() - t0
    std = source.next_observations.std(0)
    std = np.where(std > 1e-8, std, 1.0)
    w90, w50 = float(np.percentile(scores, 90)), float(np.percentile(scores, 50))
    rng = np.random.default_rng(args.seed)

    def measure(data, ws, rho, y=None) -> dict:
        rows = np.sort(rng.choice(len(data), min(args.eval, len(data)), replace=False))
        gap, _ = one_step_errors(data, d, std, rows)
        err, rew = one_step_errors(data, d.source, std, rows)
        out = {"n": len(data), "oracle_gap": summarise(gap), "source_one_step_error": summarise(err),
               "reward_error_median": float(np.median(rew)), "w_mean": float(np.mean(ws)),
               "rho_mean": float(np.mean(rho)), "share_w_above_source_p90": float(np.mean(ws >= w90)),
               "share_w_above_source_median": float(np.mean(ws >= w50))}
        if y is not None:
            out["kept_by_condition"] = kept_share(scores, y, args.synthetic_share, seed=args.seed)
            out["kept_by_rescored_w"] = kept_share(scores, ws, args.synthetic_share, seed=args.seed)
        return out

    top = np.flatnonzero(scores >= w90)
    record = {"command": "bench/guidance_grid.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "task": args.task, "source": args.source, "target": args.target,
              "source_sha256": file_sha256(args.source), "target_sha256": file_sha256(args.target),
              "domain": d.name, "profile": profile.name, "train_key": profile.train_key(),
              "checkpoint_reused": existed, "fit_seconds": round(fit_s, 1), "samples": args.samples,
              "eval_rows": args.eval, "seed": args.seed, "synthetic_share": args.synthetic_share,
              "error_scale": "source s' std", "sets": {
                  "source": measure(source, scores, res.rho),
                  "source top 10%": measure(source.select(top), scores[top], res.rho[top])},
              "grid": []}
    for w, kappa, steps in grid:
        t1 = time.time()
        synth, y = generate(model, scores, n=args.samples, guidance=w, kappa=kappa, steps=steps, seed=args.seed,
                            quiet=True)
        sample_s = time.time() - t1
        rho, ws = rescore(source, synth, target, args.k, stats, rho_min)
        row = {"guidance": w, "kappa": kappa, "sample_steps": int(steps or profile.sample_steps),
               "sample_seconds": round(sample_s, 1), **measure(synth, ws, rho, y)}
        record["grid"].append(row)
        if not args.quiet:
            print(f"w={w:g} κ={kappa:g} heun={row['sample_steps']}: oracle gap {row['oracle_gap']['median']:.3f}, "
                  f"source err {row['source_one_step_error']['median']:.3f}, w≥p90 "
                  f"{row['share_w_above_source_p90']:.2f} ({sample_s:.0f}s)", flush=True)
        if args.json:  # rewritten after every point: a cut-off run keeps what it measured
            write_text_atomic(args.json, json.dumps(record, indent=2))
    for name, r in record["sets"].items():
        print(f"{name}: oracle gap {r['oracle_gap']['median']:.3f}, source err {r['source_one_step_error']['median']:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
