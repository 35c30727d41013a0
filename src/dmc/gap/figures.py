"""The paper's pictures of the gap: Fig. 2's nearest-neighbour distance histograms, and the score spread.

Fig. 2 shows how much of the source data overlaps the target data: the distance of each source
transition to its nearest target transition, against the distance of each target transition to its
nearest other target transition. Where the blue (source) mass sits right of the pink (target) one,
those source transitions are farther from the target data than the target data is from itself.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dmc.gap.knn import KnnResult
from dmc.paths import atomic_path

SOURCE_COLOR = "#4C72B0"
TARGET_COLOR = "#DD8452"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: "str | os.PathLike") -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    _plt().close(fig)
    return path


def nn_histogram(result: KnnResult, path: "str | os.PathLike", title: str | None = None) -> Path:
    """Fig. 2: log nearest-neighbour distances, source -> target (blue) vs target -> target (pink)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    src = np.log(result.nn_source_target)
    tar = np.log(result.nn_target_target)
    both = np.concatenate([src, tar]) if len(tar) else src
    lo, hi = float(both.min()), float(both.max())
    bins = np.linspace(lo, hi, 60) if hi > lo else np.linspace(lo - 0.5, lo + 0.5, 11)
    ax.hist(src, bins=bins, density=True, alpha=0.6, color=SOURCE_COLOR, label=f"source → target (N={len(src)})")
    if len(tar):
        ax.hist(tar, bins=bins, density=True, alpha=0.6, color=TARGET_COLOR,
                label=f"target → target (M={len(tar)})")
    feats = "standardised" if result.config.get("standardize") else "raw"
    ax.set_xlabel(f"log nearest-neighbour distance (s ⊕ a ⊕ s', {feats})")
    ax.set_ylabel("density")
    ax.set_title(title or "Nearest-neighbour distances (Fig. 2)")
    ax.legend(frameon=False, fontsize=8)
    return _save(fig, path)


def score_histogram(result: KnnResult, path: "str | os.PathLike", title: str | None = None) -> Path:
    """The distribution of rho (Eq. 7) and of w (Eq. 9) over the source data."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.4))
    a.hist(result.rho, bins=80, color=SOURCE_COLOR, alpha=0.8)
    a.set_xlabel("ρ (Eq. 7): high = far from target")
    a.set_ylabel("source transitions")
    b.hist(result.scores, bins=80, color=TARGET_COLOR, alpha=0.8)
    b.set_xlabel("w = 1 / (1 + ρ − min ρ) (Eq. 9): high = close to target")
    k, est = result.config.get("k"), result.config.get("estimator", "knn")
    fig.suptitle(title or f"k-NN gap scores ({est}, k={k}, N={len(result)})", fontsize=10)
    return _save(fig, path)


def save_figures(result: KnnResult, stem: "str | os.PathLike") -> dict[str, str]:
    """Both figures as ``<stem>_nn_hist.png`` and ``<stem>_scores.png``; returns their paths."""
    stem = str(stem)
    return {
        "nn_histogram": str(nn_histogram(result, f"{stem}_nn_hist.png")),
        "score_histogram": str(score_histogram(result, f"{stem}_scores.png")),
    }
