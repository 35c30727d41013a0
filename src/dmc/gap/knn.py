"""The paper's k-NN domain-gap score (Sec. 5.1): rho (Eq. 7), the weight w (Eq. 9), the KL estimate (Eq. 6).

For a source transition x = s ++ a ++ s', rho is log of its k-th nearest-neighbour distance in the
target set minus log of that in the source set (itself excluded). It is small where the target data
is dense relative to the source data. Distances are plain L2, as in the paper; the official code
uses squared distances, which doubles rho (and leaves the ranking unchanged).

Features are standardised per dimension with the *source* mean and std by default, so that no
dimension dominates the distance by its units; ``standardize=False`` keeps raw features (the
official code's choice).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from dmc.errors import DmcError
from dmc.gap.search import SearchConfig, knn_distances

ESTIMATORS = ("knn", "knn-conditional")


@dataclass(frozen=True, eq=False)
class KnnResult:
    """Scores for N source transitions against a target set.

    ``scores`` is w (Eq. 9), in (0, 1], high = close to the target. ``rho`` is Eq. 7 (for the
    conditional estimator, rho_sas - rho_sa), high = far from the target. ``nu_target`` and
    ``nu_source`` are the k-th neighbour distances on s ++ a ++ s'; ``nn_source_target`` and
    ``nn_target_target`` the nearest-neighbour distances of Fig. 2.
    """

    scores: np.ndarray
    rho: np.ndarray
    config: dict
    nu_target: np.ndarray
    nu_source: np.ndarray
    nn_source_target: np.ndarray
    nn_target_target: np.ndarray
    rho_sa: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.scores)

    def summary(self) -> dict:
        """JSON-ready statistics of rho and w, and the KL estimate of Eq. 6."""
        return {
            "n_source": int(self.config["n_source"]),
            "n_target": int(self.config["n_target"]),
            "rho": _stats(self.rho),
            "w": _stats(self.scores),
            "kl_estimate": self.extra.get("kl"),
            "log_nn_distance": {
                "source_to_target_median": float(np.median(np.log(self.nn_source_target))),
                "target_to_target_median": (float(np.median(np.log(self.nn_target_target)))
                                            if len(self.nn_target_target) else None),
            },
        }


def _stats(a: np.ndarray) -> dict:
    q = np.quantile(a, [0.1, 0.5, 0.9])
    return {"min": float(a.min()), "max": float(a.max()), "mean": float(a.mean()), "std": float(a.std()),
            "p10": float(q[0]), "median": float(q[1]), "p90": float(q[2])}


def weights(rho: np.ndarray) -> np.ndarray:
    """w = 1 / (1 + rho - min rho): in (0, 1], 1 for the source point closest to the target."""
    return 1.0 / (1.0 + rho - rho.min())  # Eq. 9


def kl_estimate(nu_target: np.ndarray, nu_source: np.ndarray, dim: int, n_target: int) -> float:
    """Wang et al.'s k-NN estimate of KL(P_src || P_tar): d/N sum log(nu_tar/nu_src) + log(M/(N-1))."""
    n = len(nu_source)
    return float(dim * np.mean(np.log(nu_target) - np.log(nu_source)) + math.log(n_target / (n - 1)))  # Eq. 6


def check_features(x: np.ndarray, name: str) -> np.ndarray:
    """A finite 2-D float array, or a DmcError that names the set, the row and the column."""
    x = np.asarray(x)
    if x.ndim != 2:
        raise DmcError(f"{name} features: expected a 2-D array (rows x features), got shape {x.shape}")
    if len(x) == 0:
        raise DmcError(f"{name} features: the set is empty")
    if not np.issubdtype(x.dtype, np.number):
        raise DmcError(f"{name} features: expected numbers, got dtype {x.dtype}")
    bad = ~np.isfinite(x)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        raise DmcError(f"{name} features: non-finite value (NaN or inf) at row {row}, column {col}")
    return x


def source_standardizer(x_source: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and std of the source; a constant dimension keeps std 1 (no division by 0)."""
    x = np.asarray(x_source, dtype=np.float64)
    mean, std = x.mean(axis=0), x.std(axis=0)
    tiny = std <= 1e-8 * np.maximum(1.0, np.abs(mean))
    return mean, np.where(tiny, 1.0, std)


def knn_gap_arrays(
    x_source: np.ndarray,
    x_target: np.ndarray,
    k: int = 5,
    standardize: bool = True,
    exact: bool = False,
    search: SearchConfig | None = None,
    quiet: bool = False,
    stats: tuple[np.ndarray, np.ndarray] | None = None,
    source_k: int | None = None,
) -> KnnResult:
    """The k-NN score on raw feature matrices (rows = points). ``stats``: (mean, std) to standardise
    with instead of the source's own. ``source_k``: the neighbour rank on the source side (default
    ``k``; the official code's zero-based ``D[:, 4]`` with the self-match at index 0 is the 4th other
    source point against the 5th target point, ``source_k = k - 1``). See ``knn_scores`` for the rest."""
    xs = check_features(x_source, "source")
    xt = check_features(x_target, "target")
    if xs.shape[1] != xt.shape[1]:
        raise DmcError(f"source and target widths differ: {xs.shape[1]} vs {xt.shape[1]} features "
                       "(are they the same robot?)")
    if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or k < 1:
        raise DmcError(f"k must be a positive integer, got {k!r}")
    k = int(k)
    ks = k if source_k is None else int(source_k)
    if not 1 <= ks <= k:
        raise DmcError(f"source_k must be in 1..k={k}, got {source_k!r}")
    if len(xt) < k:
        raise DmcError(f"the target set has {len(xt)} points, fewer than k={k}")
    if len(xs) < k + 1:
        raise DmcError(f"the source set has {len(xs)} points; k={k} needs at least {k + 1} "
                       "(each point is excluded from its own neighbours)")
    cfg = search or SearchConfig()
    cfg = dataclasses.replace(cfg, method="exact" if exact else cfg.method, quiet=quiet or cfg.quiet)
    if standardize:
        mean, std = stats if stats is not None else source_standardizer(xs)
        xs = (np.asarray(xs, dtype=np.float64) - mean) / std
        xt = (np.asarray(xt, dtype=np.float64) - mean) / std
    xs = np.ascontiguousarray(xs, dtype=np.float32)
    xt = np.ascontiguousarray(xt, dtype=np.float32)
    # Exact duplicates sit at distance 0; floor distances far below the data's scale so log is finite.
    floor = 1e-6 * float(np.sqrt(np.var(xs, axis=0, dtype=np.float64).sum()) or 1.0)

    d_tar, info_t = knn_distances(xs, xt, k, cfg, desc="source -> target")
    d_src, info_s = knn_distances(xs, None, k, cfg, desc="source -> source")
    nn_tt = knn_distances(xt, None, 1, cfg, desc="target -> target")[0][:, 0] if len(xt) >= 2 else np.zeros(0)
    zeros = {"target": int((d_tar[:, k - 1] < floor).sum()), "source": int((d_src[:, ks - 1] < floor).sum())}
    nu_t = np.maximum(d_tar[:, k - 1], floor)
    nu_s = np.maximum(d_src[:, ks - 1], floor)
    rho = np.log(nu_t) - np.log(nu_s)  # Eq. 7
    config = {
        "k": k, **({"source_k": ks} if ks != k else {}), "standardize": bool(standardize), "metric": "l2 (not squared)", "dim": int(xs.shape[1]),
        "n_source": int(len(xs)), "n_target": int(len(xt)), "exact": bool(exact),
        "search": {"source_to_target": info_t, "source_to_source": info_s},
        "distance_floor": floor, "floored_distances": zeros,
    }
    return KnnResult(
        scores=weights(rho), rho=rho, config=config, nu_target=nu_t, nu_source=nu_s,
        nn_source_target=np.maximum(d_tar[:, 0], floor), nn_target_target=np.maximum(nn_tt, floor),
        extra={"kl": kl_estimate(nu_t, nu_s, xs.shape[1], len(xt))},
    )


def knn_scores(
    source,
    target,
    k: int = 5,
    estimator: str = "knn",
    standardize: bool = True,
    exact: bool = False,
    search: SearchConfig | None = None,
    quiet: bool = False,
    source_k: int | None = None,
) -> KnnResult:
    """Score every source transition by how close it is to the target data (Sec. 5.1).

    ``estimator="knn"`` is the paper's score on x = s ++ a ++ s'. ``"knn-conditional"`` targets
    the dynamics alone: rho_sas - rho_sa, the same estimator run again on (s, a), so that a source
    transition is not penalised for visiting states and actions the target data lacks.

    ``exact=False`` (the default) searches with an IVF-flat index wherever brute force would be
    slow (queries x points > 1e9: a self search from ~32k points, 1M x 5k against the target), with
    exact distances for the candidates it finds: 1M source x 5k target in under a minute on 2 cores,
    Spearman 0.998 against exact (BENCHMARKS.md). ``exact=True`` is brute force (~24 min for a 1M
    self search on 2 cores). With faiss-gpu and a GPU, search is exact on the GPU.
    """
    if estimator not in ESTIMATORS:
        raise DmcError(f"unknown estimator {estimator!r}; expected one of: {', '.join(ESTIMATORS)}")
    if source.obs_dim != target.obs_dim or source.action_dim != target.action_dim:
        raise DmcError(f"source and target dims differ: observations {source.obs_dim} vs {target.obs_dim}, "
                       f"actions {source.action_dim} vs {target.action_dim}")
    if estimator == "knn-conditional":
        # A difference of two estimates counts the index's misses twice: probe twice as many lists
        # (1M hopper: Spearman against exact 0.964 at the knn default, 0.993 with this).
        search = search or SearchConfig()
        if search.nprobe_factor is None:
            search = dataclasses.replace(search, nprobe_factor=2)
    xs, xt = source.sas(), target.sas()
    stats = source_standardizer(xs) if standardize else None
    res = knn_gap_arrays(xs, xt, k, standardize, exact, search, quiet, stats, source_k)
    cfg = {"estimator": estimator, "features": "s+a+s'", **res.config}
    if estimator == "knn":
        return KnnResult(res.scores, res.rho, cfg, res.nu_target, res.nu_source, res.nn_source_target,
                         res.nn_target_target, extra=res.extra)
    n_sa = source.obs_dim + source.action_dim
    sa_stats = None if stats is None else (stats[0][:n_sa], stats[1][:n_sa])
    sa = knn_gap_arrays(xs[:, :n_sa], xt[:, :n_sa], k, standardize, exact, search, quiet, sa_stats)
    rho = res.rho - sa.rho  # the dynamics part: rho_sas - rho_sa (Eq. 7 on both feature sets)
    cfg["features"] = "s+a+s' minus s+a"
    cfg["search"]["sa_source_to_target"] = sa.config["search"]["source_to_target"]
    cfg["search"]["sa_source_to_source"] = sa.config["search"]["source_to_source"]
    extra = {"kl": res.extra["kl"] - sa.extra["kl"], "kl_sas": res.extra["kl"], "kl_sa": sa.extra["kl"]}
    return KnnResult(weights(rho), rho, cfg, res.nu_target, res.nu_source, res.nn_source_target,
                     res.nn_target_target, rho_sa=sa.rho, extra=extra)
