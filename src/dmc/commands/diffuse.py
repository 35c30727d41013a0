"""``dmc diffuse``: train the score-guided diffusion on a source dataset and write synthetic transitions.

The output file holds the D4RL keys plus ``scores``: the condition y each sample was drawn with.
Training checkpoints to the cache under a key of (source, scores, profile, overrides, seed), so a
killed run started again with the same arguments resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

from dmc.commands import SYNTHETIC_FILE, add_force, non_negative_int, positive_int, print_json


def register(sub) -> None:
    p = sub.add_parser("diffuse", help="train the k-NN-score-guided diffusion and generate synthetic transitions")
    p.add_argument("--source", required=True, help="source dataset (.hdf5, .h5, .npz or a Minari folder)")
    p.add_argument("--scores", required=True, help="scores w per source transition: .npz with 'scores' or .npy")
    p.add_argument("--profile", default="demo", help="demo, cpu or paper (default demo)")
    p.add_argument("--out", help="output .hdf5 or .npz (default: into the cache)")
    p.add_argument("--guidance", type=float, help="guidance weight w of Eq. 4 (profile default 1.2; 0: unconditional)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--domain", help="check the source's widths and take the action bounds from this domain")
    p.add_argument("--samples", type=positive_int, help="number of samples (default: the profile's)")
    p.add_argument("--train-steps", type=positive_int, help="training steps (default: the profile's)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a profile field, e.g. --set width=128 --set matmul_dtype=bfloat16 (repeatable)")
    p.add_argument("--model-out", help="also save the trained model (EMA weights, msgpack) here")
    add_force(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _is_model(path) -> bool:
    """Whether ``path`` is a diffusion model file (``--model-out``'s kind)."""
    from dmc.diffusion.generate import MODEL_FORMAT
    from dmc.paths import read_bounded

    try:
        from flax import serialization

        raw = serialization.msgpack_restore(read_bounded(path, 2**30))
    except Exception:  # not msgpack, over 1 GiB, unreadable: not a model this command wrote
        return False
    return isinstance(raw, dict) and (raw.get("format") == MODEL_FORMAT or {"meta", "params"} <= raw.keys())


MODEL_FILE = ("a diffusion model (dmc diffuse --model-out's)", _is_model)


def _key(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(str(part).encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


def run(args) -> int:
    import numpy as np

    from dmc.data import load
    from dmc.data.load import dataset_location, dataset_sha256
    from dmc.diffusion import fit, generate, get_profile, read_scores, write_synthetic
    from dmc.diffusion.profiles import parse_overrides
    from dmc.paths import check_output, dmc_home, file_sha256

    inputs = {"--source": args.source, "--scores": args.scores}
    if args.out:
        check_output(args.out, {**inputs, "--model-out": args.model_out}, force=args.force, kind=SYNTHETIC_FILE)
    if args.model_out:
        check_output(args.model_out, inputs, "--model-out", force=args.force, kind=MODEL_FILE)
    overrides = parse_overrides(args.set)
    if args.train_steps is not None:
        overrides["train_steps"] = args.train_steps
    if args.samples is not None:
        overrides["num_samples"] = args.samples
    profile = get_profile(args.profile, **overrides)
    source = load(args.source, domain=args.domain)
    scores = read_scores(args.scores, n=len(source))
    bounds = (-1.0, 1.0)
    if args.domain:
        from dmc.domains import make_env

        env = make_env(args.domain)
        bounds = (np.asarray(env.action_space.low), np.asarray(env.action_space.high))
        env.close()

    src_id = dataset_sha256(dataset_location(args.source))
    key = _key(src_id, file_sha256(args.scores), json.dumps(profile.train_key(), sort_keys=True), args.seed)
    work = dmc_home() / "diffusion" / key
    t0 = time.time()
    model = fit(source, scores, profile, seed=args.seed, checkpoint=work / "checkpoint.msgpack", quiet=args.quiet)
    t_train = time.time() - t0
    if args.model_out:
        model.save(args.model_out)
    w = profile.guidance if args.guidance is None else args.guidance
    synth, y = generate(model, scores, guidance=w, seed=args.seed, action_bounds=bounds, quiet=args.quiet)
    t_sample = time.time() - t0 - t_train
    out = Path(args.out) if args.out else work / f"synthetic-w{w:g}.hdf5"
    write_synthetic(synth.replace(metadata={**synth.metadata, "source": str(args.source)}), y, out)
    summary = {
        "out": str(out), "n": len(synth), "profile": profile.name, "guidance": w, "seed": args.seed,
        "train_steps": profile.train_steps, "sample_steps": profile.sample_steps, "width": profile.width,
        "train_seconds": round(t_train, 2), "sample_seconds": round(t_sample, 2),
        "scores": {"min": float(y.min()), "mean": float(y.mean()), "max": float(y.max())},
        "terminals": int(synth.terminals.sum()),
    }
    if args.json:
        print_json(summary)
    else:
        print(f"wrote {out}: {len(synth)} synthetic transitions (profile {profile.name}, guidance w={w:g}), "
              f"condition y in [{y.min():.3f}, {y.max():.3f}]; train {t_train:.0f}s, sample {t_sample:.0f}s")
    return 0
