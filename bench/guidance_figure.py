"""The guidance figure and table: oracle gap and one-step error against the denoiser's training steps,
one line per guidance weight w, from the records of ``bench/guidance_grid.py``.

    .venv/bin/python bench/guidance_figure.py results/diffusion-gap/grid-*.json \\
        --png results/diffusion-gap/guidance-budget.png --markdown

One panel pair per (task, width): the oracle gap (the error of s' in the target simulator) and the
one-step error in the source simulator, both medians on the source's s' scale, against training steps
at κ = 90 and the profile's Heun steps; the real source's values are the dashed floor.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path


def load(paths) -> list[dict]:
    out = []
    for p in paths:
        rec = json.loads(Path(p).read_text())
        if "grid" not in rec or "train_key" not in rec:
            sys.exit(f"{p}: not a bench/guidance_grid.py record (no grid/train_key)")
        rec["file"] = str(p)
        out.append(rec)
    return out


def series(records, kappa: float = 90.0, heun: int = 32) -> dict:
    """{(task, width): {w: [(steps, gap, err)]}} at ``kappa`` and ``heun`` sampler steps."""
    out: dict = defaultdict(lambda: defaultdict(list))
    for rec in records:
        width, steps = rec["train_key"]["width"], rec["train_key"]["train_steps"]
        for g in rec["grid"]:
            if g["kappa"] == kappa and g["sample_steps"] == heun:
                out[(rec["task"], width)][g["guidance"]].append(
                    (steps, g["oracle_gap"]["median"], g["source_one_step_error"]["median"]))
    return out


def figure(records, png: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = series(records)
    keys = sorted(s)
    weights = sorted({w for k in keys for w in s[k]})
    colour = {w: plt.get_cmap("viridis")(i / max(len(weights) - 1, 1)) for i, w in enumerate(weights)}
    floors = {(r["task"], r["train_key"]["width"]): r["sets"]["source"]["oracle_gap"]["median"] for r in records}
    fig, axes = plt.subplots(len(keys), 2, figsize=(9, 3 * len(keys)), squeeze=False)
    for row, key in enumerate(keys):
        for col, (what, idx) in enumerate((("oracle gap (target simulator)", 1), ("one-step error (source simulator)", 2))):
            ax = axes[row][col]
            for w in sorted(s[key]):
                pts = sorted(s[key][w])
                ax.plot([p[0] for p in pts], [p[idx] for p in pts], "o-", color=colour[w], label=f"w = {w:g}")
            if idx == 1:
                ax.axhline(floors[key], ls="--", color="k", lw=1, label="real source rows")
            ax.set_title(f"{key[0]}, width {key[1]}: {what}", fontsize=9)
            ax.set_xlabel("denoiser training steps")
            ax.set_ylabel("median, source s' std units")
            ax.set_xscale("log")
            if col == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    from dmc.paths import atomic_path

    with atomic_path(png) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def markdown(records) -> str:
    lines = ["| task | width | steps | w | κ | Heun | oracle gap | source 1-step err | w ≥ src p90 | kept (by y) "
             "| kept (by re-scored w) | sample s / 10k |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for rec in sorted(records, key=lambda r: (r["task"], r["train_key"]["width"], r["train_key"]["train_steps"])):
        tk = rec["train_key"]
        src = rec["sets"]["source"]
        lines.append(f"| {rec['task']} | {tk['width']} | {tk['train_steps'] // 1000}k | source | – | – "
                     f"| {src['oracle_gap']['median']:.3f} | {src['source_one_step_error']['median']:.1e} "
                     f"| {src['share_w_above_source_p90']:.2f} | – | – | – |")
        for g in rec["grid"]:
            lines.append(f"| {rec['task']} | {tk['width']} | {tk['train_steps'] // 1000}k | {g['guidance']:g} "
                         f"| {g['kappa']:g} | {g['sample_steps']} | {g['oracle_gap']['median']:.3f} "
                         f"| {g['source_one_step_error']['median']:.3f} | {g['share_w_above_source_p90']:.2f} "
                         f"| {g['kept_by_condition']['synthetic_kept']:.2f} "
                         f"| {g['kept_by_rescored_w']['synthetic_kept']:.2f} "
                         f"| {g['sample_seconds'] * 10_000 / rec['samples']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("records", nargs="+")
    ap.add_argument("--png", help="write the figure here")
    ap.add_argument("--markdown", action="store_true", help="print the table in Markdown")
    args = ap.parse_args(argv)
    records = load(args.records)
    if args.png:
        figure(records, args.png)
    if args.markdown:
        print(markdown(records))
    return 0


if __name__ == "__main__":
    sys.exit(main())
