"""k-nearest-neighbour distances with FAISS: exact, IVF-flat (the fast CPU default), or on a GPU.

Every method returns *exact* L2 distances (recomputed in float64 from the ids FAISS finds), sorted
per query. An approximate method can only miss neighbours, so its k-th distance is never smaller
than the exact one, and equals it whenever the true k neighbours are among the probed lists.

Self search (queries = the base set) excludes each point from its own neighbours by index, not by
distance: another point at distance 0 (an exact duplicate) is a genuine neighbour.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from dmc.errors import DmcError

# Queries x base points up to which exact search is the default on a CPU (a few seconds on 2 cores).
# Beyond it the IVF index: 1M x 5k exact takes 10-30 s on 2 cores, a 1M self search 24-64 min.
EXACT_PAIRS = 1e9
# Queries per FAISS call: brute force was ~4x slower per pair in calls of 4096 queries than of 32768.
CHUNK = 32768


@dataclass(frozen=True)
class SearchConfig:
    """How neighbours are found. ``method``: "auto" (exact where cheap, else IVF), "exact" or "ivf"."""

    method: str = "auto"
    nlist: int | None = None  # IVF lists; default 2*sqrt(n) rounded to a power of two
    nprobe: int | None = None  # lists searched per query; default 8, or 4 from 1024 lists up
    nprobe_factor: int | None = None  # multiplies the default nprobe (None: 1; knn-conditional uses 2)
    gpu: bool | None = None  # None: use a GPU when faiss has one
    threads: int | None = None  # None: the cores this process may use
    seed: int = 0
    quiet: bool = False


def _faiss():
    try:
        import faiss
    except ImportError as e:  # pragma: no cover - faiss-cpu is a dependency
        raise DmcError("the k-NN gap score needs faiss (pip install faiss-cpu, or faiss-gpu)") from e
    return faiss


def use_gpu(cfg: SearchConfig) -> bool:
    faiss = _faiss()
    has = hasattr(faiss, "get_num_gpus") and faiss.get_num_gpus() > 0
    if cfg.gpu and not has:
        raise DmcError("a GPU search was asked for, but faiss sees no GPU (install faiss-gpu)")
    return has if cfg.gpu is None else bool(cfg.gpu)


def set_threads(cfg: SearchConfig) -> int:
    """FAISS uses every core it sees by default; use the ones this process may run on."""
    n = cfg.threads
    if not n:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    _faiss().omp_set_num_threads(int(n))
    return int(n)


def default_nlist(n: int) -> int:
    """2*sqrt(n) rounded to a power of two (2048 for 1M), within [16, 65536], with >= 39 points a list."""
    nlist = 2 ** round(math.log2(max(2.0 * math.sqrt(n), 1.0)))
    return int(max(1, min(max(16, nlist), 65536, n // 39)))


def default_nprobe(nlist: int) -> int:
    """8 lists; 4 for a big index (>= 1024 lists), whose search dominates the cost.

    Measured on 1M hopper transitions: 2048 lists / 4 probes gave a k-th distance recall of 0.99 and
    scores with Spearman 0.998 against exact; 128 lists / 8 probes for a 5k target set 0.9999.
    """
    return 4 if nlist >= 1024 else 8


def resolve_method(cfg: SearchConfig, n_query: int, n_base: int, gpu: bool) -> str:
    if cfg.method not in ("auto", "exact", "ivf"):
        raise DmcError(f"unknown search method {cfg.method!r}; expected auto, exact or ivf")
    if cfg.method != "auto":
        return cfg.method
    if gpu:  # brute force on a GPU is seconds for 1M x 1M
        return "exact"
    return "exact" if float(n_query) * n_base <= EXACT_PAIRS or n_base < 39 * 16 else "ivf"


def _progress(total: int, desc: str, quiet: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="q", unit_scale=True, disable=quiet or total < 4 * CHUNK,
                leave=False, mininterval=1.0)


def _exact_dists(xq: np.ndarray, xb: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """float64 L2 distances of each query to its candidate ids (-1: no candidate -> inf)."""
    safe = np.maximum(ids, 0)
    diff = xb[safe] - xq[:, None, :]
    d = np.sqrt(np.einsum("qkd,qkd->qk", diff, diff, dtype=np.float64))
    d[ids < 0] = np.inf
    return d


def _finish(d: np.ndarray, ids: np.ndarray, qids: np.ndarray | None, k: int) -> np.ndarray:
    """Drop each query's own id (or, if it is absent, the farthest candidate); keep k, sorted."""
    if qids is not None:
        own = ids == qids[:, None]
        # A query's own point is at distance 0, so if the k+1 candidates do not hold it, there are
        # k+1 points at distance 0 and dropping the last one gives the same distances.
        d = np.where(own, -np.inf, d)
        d = np.sort(d, axis=1)
        d = np.where(own.any(axis=1)[:, None], d[:, 1:], d[:, :-1])
        return d[:, :k]
    return np.sort(d, axis=1)[:, :k]


class _Index:
    """One base set behind a FAISS index with a ``search(xq, k) -> ids`` method."""

    def __init__(self, xb: np.ndarray, method: str, cfg: SearchConfig, gpu: bool):
        faiss = _faiss()
        self.xb, self.method, self.info = xb, method, {"method": method}
        n, dim = xb.shape
        if method == "exact":
            index = faiss.IndexFlatL2(dim)
            if gpu:
                self.res = faiss.StandardGpuResources()
                index = faiss.index_cpu_to_gpu(self.res, 0, index)
            index.add(xb)
        else:
            nlist = cfg.nlist or default_nlist(n)
            if nlist > n:
                raise DmcError(f"nlist {nlist} exceeds the {n} points of the base set")
            quantizer = faiss.IndexFlatL2(dim)
            index = faiss.IndexIVFFlat(quantizer, dim, nlist)
            rng = np.random.default_rng(cfg.seed)
            train = xb if n <= 64 * nlist else xb[np.sort(rng.choice(n, 64 * nlist, replace=False))]
            index.cp.seed = cfg.seed
            index.cp.niter = 10  # 25 (FAISS's default) took 2.3x longer for the same scores on 1M hopper
            index.cp.max_points_per_centroid = 64
            index.train(train)
            index.nprobe = min(cfg.nprobe or (cfg.nprobe_factor or 1) * default_nprobe(nlist), nlist)
            self.quantizer = quantizer
            self.info.update(nlist=nlist, nprobe=index.nprobe)
        self.index = index
        self.assigned = False

    def add_preassigned(self, lists: np.ndarray) -> None:
        """IVF: add the base with its nearest lists already known (the self search computes them once)."""
        from faiss.contrib.ivf_tools import add_preassigned

        add_preassigned(self.index, self.xb, np.ascontiguousarray(lists, dtype=np.int64))
        self.assigned = True

    def search(self, xq: np.ndarray, k: int, lists=None, list_dist=None) -> np.ndarray:
        if self.method == "exact":
            return self.index.search(xq, k)[1]
        if not self.assigned:
            self.index.add(self.xb)
            self.assigned = True
        if lists is None:
            return self.index.search(xq, k)[1]
        return self.index.search_preassigned(xq, k, lists, list_dist)[1]


def knn_distances(
    queries: np.ndarray,
    base: np.ndarray | None,
    k: int,
    cfg: SearchConfig = SearchConfig(),
    desc: str = "k-NN search",
) -> tuple[np.ndarray, dict]:
    """Sorted L2 distances (n_query, k) of each query to its k nearest points of ``base``.

    ``base=None`` is the self search: the base is ``queries`` and each point is excluded from its
    own neighbours. Returns the distances and a dict saying how they were found.
    """
    t0 = time.perf_counter()
    self_search = base is None
    xq = np.ascontiguousarray(queries, dtype=np.float32)
    xb = xq if self_search else np.ascontiguousarray(base, dtype=np.float32)
    n_q, n_b = len(xq), len(xb)
    need = k + 1 if self_search else k
    if n_b < need:
        what = "the set (k+1 with itself excluded)" if self_search else "the reference set"
        raise DmcError(f"k={k} needs at least {need} points in {what}, got {n_b}")
    gpu = use_gpu(cfg)
    threads = set_threads(cfg)
    method = resolve_method(cfg, n_q, n_b, gpu)
    index = _Index(xb, method, cfg, gpu)
    out = np.empty((n_q, k), dtype=np.float64)
    bar = _progress(n_q, desc, cfg.quiet)
    try:
        order = None
        if method == "ivf" and self_search:
            # The queries are the base: one coarse search gives both where each point is stored
            # (its nearest list) and which lists it probes. Queries then run grouped by list, so
            # the lists they scan stay in cache (2x faster than random order on 1M points).
            lists, list_dist = _coarse(index, xq, bar)
            index.add_preassigned(lists[:, 0])
            order = np.argsort(lists[:, 0], kind="stable")
        for start in range(0, n_q, CHUNK):
            rows = np.arange(start, min(start + CHUNK, n_q)) if order is None else order[start:start + CHUNK]
            chunk = xq[rows]
            if order is not None:
                ids = index.search(chunk, need, lists[rows], list_dist[rows])
            else:
                ids = index.search(chunk, need)
            d = _exact_dists(chunk, xb, ids)
            out[rows] = _finish(d, ids, rows if self_search else None, k)
            bar.update(len(rows))
    finally:
        bar.close()
    missing = np.flatnonzero(~np.isfinite(out[:, -1]))
    if len(missing):  # an IVF probe found fewer than k candidates: search those rows exactly
        exact = _Index(xb, "exact", cfg, gpu)
        ids = exact.search(xq[missing], need)
        d = _exact_dists(xq[missing], xb, ids)
        out[missing] = _finish(d, ids, missing if self_search else None, k)
    info = {**index.info, "device": "gpu" if gpu and method == "exact" else "cpu", "threads": threads, "exact_fallback_rows": int(len(missing)),
            "seconds": round(time.perf_counter() - t0, 2)}
    return out, info


def _coarse(index: _Index, xq: np.ndarray, bar) -> tuple[np.ndarray, np.ndarray]:
    nprobe = index.index.nprobe
    lists = np.empty((len(xq), nprobe), dtype=np.int64)
    dist = np.empty((len(xq), nprobe), dtype=np.float32)
    bar.set_postfix_str("assigning lists")
    for s in range(0, len(xq), 4 * CHUNK):
        e = min(s + 4 * CHUNK, len(xq))
        dist[s:e], lists[s:e] = index.quantizer.search(xq[s:e], nprobe)
    bar.set_postfix_str("")
    return lists, dist
