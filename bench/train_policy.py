"""Train a SAC behaviour policy for one domain and export its checkpoints as the bundled policies.

    python bench/train_policy.py --domain walker2d-source --steps 1000000 --out runs/sac/walker2d-source \
        [--init-from walker2d-source] [--export-every 50000] [--seed 0] [--keep bench/sac/walker2d-source]

Runs ``dmc.behavior.sac.train_sac`` in segments of ``--export-every`` steps and after each segment
writes the current expert/medium/replay picks to ``src/dmc/behavior/weights/<domain>/`` (or
``--dest``), so a long job that is stopped still leaves usable, committable policies: the run folder
itself (replay buffer, optimiser state) is too big to commit and is lost with the machine.
``--init-from D`` starts the actor from D's bundled expert (fine-tuning a source expert in a shifted
domain, as the hopper-gravity policies were made).

``--keep DIR`` (default ``bench/sac/<domain>``) is the part of the run meant to be committed as it
goes, so that a multi-hour job survives the machine: the curve, the config, ``resume.msgpack``
(weights without the optimiser moments or buffer) and the actor snapshots a later pick may need
(every evaluation up to ``--dense-until`` steps, then every ``--export-every``, and the current
picks). When ``--out``
has no state but ``DIR`` has, the run is restored from it: the snapshots and the curve go back
into ``--out`` and SAC resumes from ``resume.msgpack`` with a fresh optimiser and a refilled buffer.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
from flax import serialization
from flax.traverse_util import unflatten_dict

from dmc import checkpoint
from dmc.actors import actor_tensors
from dmc.behavior.policies import WEIGHTS, export_policies, read_card
from dmc.behavior.sac import (ACTOR_FORMAT, RESUME_FORMAT, STATE_FORMAT, SACConfig, _is_resume, _is_state,
                              init_state, read_snapshot, train_sac)
from dmc.domains import get_domain
from dmc.paths import atomic_path, write_text_atomic


# What of a run is committed to git as it trains, and how a new machine gets it back.

def write_resume(run_dir: "str | Path", path: "str | Path") -> int:
    """Copy the small part of a run worth committing out of ``run_dir/state.msgpack``: actor,
    critics, target critics and the entropy temperature (1.5 MB for HalfCheetah). The optimiser
    moments and the replay buffer are left out (twice and a hundred times that size);
    `train_sac(resume_from=...)` rebuilds both. Returns the step it holds."""
    blob = checkpoint.read(Path(run_dir) / "state.msgpack", STATE_FORMAT, "SAC state", legacy=_is_state)
    st = blob["state"]
    small = {"actor": st["actor"]["params"], "critic": st["critic"]["params"], "target": st["target"],
             "log_alpha": st["alpha"]["params"]["log_alpha"], "step": blob["step"], "episode": blob["episode"],
             "rng": blob["rng"]}
    checkpoint.write(path, small, RESUME_FORMAT)
    return int(blob["step"])


def keep_run(run: Path, keep: Path, every: int, dense_until: int, picks=()) -> int:
    """Copy the committable part of ``run`` into ``keep``: the curve, the config, `write_resume`'s
    file and the actor snapshots a later pick may need (every evaluation up to ``dense_until``
    steps, then every ``every``), and those of the current ``picks`` (steps), which can sit in
    between. Returns the step kept."""
    from safetensors.numpy import save_file

    (keep / "snapshots").mkdir(parents=True, exist_ok=True)
    for name in ("curve.jsonl", "config.json", "resumed.jsonl"):
        if (run / name).exists():
            write_text_atomic(keep / name, (run / name).read_text())
    for snap in sorted((run / "snapshots").glob("step_*.msgpack")):
        step = int(snap.stem.split("_")[1])
        dest = keep / "snapshots" / f"{snap.stem}.safetensors"
        if (step <= dense_until or step % every == 0 or step in picks) and not dest.exists():
            with atomic_path(dest) as tmp:
                save_file(actor_tensors(read_snapshot(snap)), str(tmp))
    return write_resume(run, keep / "resume.msgpack")


def restore_run(keep: Path, run: Path) -> str | None:
    """Put a kept run back into a run folder that has no state (a new machine); returns the resume
    file for `train_sac(resume_from=...)`, or None where there is nothing to restore."""
    from safetensors.numpy import load_file

    resume = keep / "resume.msgpack"
    if (run / "state.msgpack").exists() or not resume.exists():
        return None
    step = int(checkpoint.read(resume, RESUME_FORMAT, "SAC resume file", legacy=_is_resume)["step"])
    (run / "snapshots").mkdir(parents=True, exist_ok=True)
    rows = [r for r in (keep / "curve.jsonl").read_text().splitlines() if r.strip() and json.loads(r)["step"] <= step]
    write_text_atomic(run / "curve.jsonl", "".join(r + "\n" for r in rows))
    if (keep / "resumed.jsonl").exists():
        write_text_atomic(run / "resumed.jsonl", (keep / "resumed.jsonl").read_text())
    for snap in (keep / "snapshots").glob("step_*.safetensors"):
        tree = {"params": unflatten_dict({tuple(k.split(".")): v for k, v in load_file(str(snap)).items()})}
        checkpoint.write(run / "snapshots" / f"{snap.stem}.msgpack", tree, ACTOR_FORMAT)
    return str(resume)


def bundled_actor_params(domain: str, cfg: SACConfig):
    """The bundled expert of ``domain`` as Flax actor params (the inverse of ``actor_tensors``)."""
    from safetensors.numpy import load_file

    d = get_domain(domain)
    flat = load_file(str(WEIGHTS / d.name / "expert.safetensors"))
    template = init_state(cfg, d.obs_dim, d.action_dim)["actor"].params
    tree = {"params": unflatten_dict({tuple(k.split(".")): np.asarray(v) for k, v in flat.items()})}
    return serialization.from_state_dict(template, tree)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", required=True)
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--init-from", default=None, help="domain whose bundled expert starts the actor")
    ap.add_argument("--export-every", type=int, default=50_000)
    ap.add_argument("--dest", default=None, help="export folder (default: the bundled weights folder)")
    ap.add_argument("--keep", default=None, help="committed copy of the run (default: bench/sac/<domain>)")
    ap.add_argument("--dense-until", type=int, default=200_000,
                    help="keep every evaluation's snapshot up to this step (the medium and replay picks)")
    args = ap.parse_args()
    keep = Path(args.keep or Path(__file__).parent / "sac" / get_domain(args.domain).name)
    resume = restore_run(keep, Path(args.out))
    if resume:
        print(json.dumps({"restored_from": resume}), flush=True)
    if args.export_every % SACConfig.eval_every:
        ap.error(f"--export-every must be a multiple of the evaluation interval {SACConfig.eval_every}")
    base = SACConfig(seed=args.seed, total_steps=args.steps)
    init, origin = None, None
    if args.init_from:
        init = bundled_actor_params(args.init_from, base)
        ck = read_card(args.init_from)["checkpoints"]["expert"]
        origin = f"{get_domain(args.init_from).name} expert (SAC step {ck['step']}, return {ck['return_mean']:.0f})"
    curve = Path(args.out) / "curve.jsonl"
    done = json.loads(curve.read_text().splitlines()[-1])["step"] if curve.exists() and curve.read_text().strip() else 0
    stop = (done // args.export_every + 1) * args.export_every
    while True:
        cfg = dataclasses.replace(base, total_steps=min(stop, args.steps))
        train_sac(args.domain, args.out, cfg, init_actor=init, quiet=True, resume_from=resume)
        dest = export_policies(args.out, args.domain, args.dest, source_run=origin)
        card = json.loads((Path(dest) / "card.json").read_text())
        keep_run(Path(args.out), keep, args.export_every, args.dense_until,
                 picks={ck["step"] for ck in card["checkpoints"].values()})  # the picks survive the machine
        picks = {k: round(v["return_mean"]) for k, v in card["checkpoints"].items() if not k.startswith("replay")}
        print(json.dumps({"step": cfg.total_steps, **picks}), flush=True)
        if cfg.total_steps >= args.steps:
            break
        stop += args.export_every


if __name__ == "__main__":
    main()
