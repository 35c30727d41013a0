"""Figures that explain a run: learning curves of several algorithms on one task."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from dmc.paths import atomic_path  # noqa: E402


def learning_curves(records: list[dict], path: "str | Path", title: str | None = None) -> Path:
    """Normalized score vs training step, one line per (algo, seed) record."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for rec in records:
        steps = [r["step"] for r in rec["curve"]]
        scores = [r["normalized"] for r in rec["curve"]]
        ax.plot(steps, scores, marker="o", label=f"{rec['algo']} (seed {rec['seed']})")
    ax.set_xlabel("training step")
    ax.set_ylabel("normalized score (target domain)")
    ax.set_title(title or records[0]["task"])
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    return path
