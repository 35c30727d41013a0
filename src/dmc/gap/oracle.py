"""The true dynamics gap of source transitions, measurable only in simulation.

Set the target simulator to a source transition's state, apply its action, and compare the result
with the recorded s'. The per-dimension difference is divided by the source s' per-dimension std
(so that no dimension dominates by its units), and the gap is its L2 norm. A transition collected
in the target domain itself has a gap of ~0.

A gap estimator is judged by how well it ranks this gap. A score that is high for a large gap
(rho, or -w: high w means close to the target, i.e. a LOW gap) should have a high Spearman
correlation and a high AUROC for telling the top decile of gaps from the rest.
"""

from __future__ import annotations

import numpy as np

from dmc.data.load import check_domain
from dmc.data.transitions import Transitions
from dmc.domains import Domain, Simulator, get_domain
from dmc.errors import DmcError

CHUNK = 2000


def oracle_gap(
    source: Transitions,
    domain: "str | Domain",
    sample: int | None = None,
    seed: int = 0,
    quiet: bool = True,
) -> np.ndarray:
    """Per-transition gap ||(f_target(s, a) - s') / std(s')||_2, shape (N,).

    With ``sample`` only that many random rows are simulated and the others are NaN (the array stays
    aligned with the source). Uses qpos/qvel where the source has them, else states rebuilt from
    the observations (exact up to Hopper's and Walker2d's velocity clipping).
    """
    d = get_domain(domain)
    source = check_domain(source, d)
    n = len(source)
    if sample is not None and sample < 1:
        raise DmcError(f"sample must be a positive number of transitions, got {sample}")
    rng = np.random.default_rng(seed)
    index = np.arange(n) if sample is None or sample >= n else np.sort(rng.choice(n, sample, replace=False))
    std = source.next_observations.std(axis=0, dtype=np.float64)
    std = np.where(std > 1e-8, std, 1.0)
    gap = np.full(n, np.nan)
    sim = Simulator(d)
    from tqdm.auto import tqdm

    try:
        with tqdm(total=len(index), desc=f"oracle in {d.name}", unit="tr", unit_scale=True,
                  disable=quiet or len(index) < 10 * CHUNK, leave=False) as bar:
            for s in range(0, len(index), CHUNK):
                rows = index[s:s + CHUNK]
                qpos = None if source.qpos is None else source.qpos[rows]
                qvel = None if source.qvel is None else source.qvel[rows]
                pred, _, _ = sim.one_step(source.observations[rows], source.actions[rows], qpos, qvel)
                gap[rows] = np.linalg.norm((pred - source.next_observations[rows]) / std, axis=1)
                bar.update(len(rows))
    finally:
        sim.close()
    return gap


def auroc(score: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``score`` for the boolean labels (Mann-Whitney, ties averaged)."""
    from scipy.stats import rankdata

    n_pos = int(positive.sum())
    n_neg = len(positive) - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def oracle_metrics(score_like_gap: np.ndarray, gap: np.ndarray, top: float = 0.1) -> dict:
    """Spearman and AUROC (top ``top`` fraction of gaps vs the rest) of a score meant to rise with the gap.

    Pass rho or -w, not w. Rows where ``gap`` is NaN (not simulated) are left out.
    """
    from scipy.stats import spearmanr

    score = np.asarray(score_like_gap, dtype=np.float64)
    gap = np.asarray(gap, dtype=np.float64)
    if score.shape != gap.shape:
        raise DmcError(f"score and gap lengths differ: {score.shape} vs {gap.shape}")
    ok = np.isfinite(gap)
    score, gap = score[ok], gap[ok]
    if len(gap) < 10:
        raise DmcError(f"need at least 10 transitions with an oracle gap, got {len(gap)}")
    positive = gap >= np.quantile(gap, 1.0 - top)
    return {
        "n": int(len(gap)),
        "mean_gap": float(gap.mean()),
        "median_gap": float(np.median(gap)),
        "spearman": float(spearmanr(score, gap).statistic),
        "auroc": auroc(score, positive),
        "top_fraction": top,
    }
