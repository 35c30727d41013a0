"""Every gap estimator by name: what stage 1 of the pipeline computes for an algorithm.

  name              algorithm        per-source-sample value (what its treatment consumes)
  knn               DmC, DmC-K       w_k in (0, 1], high = close to the target (Eq. 9)
  knn-conditional   (ablation)       the same with the conditional k-NN estimate
  knn-raw           dmc-official     w_k from raw (unstandardised) features and squared L2 distances, as
                                     the official compute_corresponding_score.py (faiss IndexFlatL2)
  classifier        DARA             Delta_r, DARA's reward penalty (high = source-like)
  classifier-score  dmc-classifier   Delta_r mapped to (0, 1] with Eq. 9's w = 1 / (1 + rho - min rho)
  contrastive       IGDF             h = sigmoid(phi(s, a) . psi(s')) in (0, 1), high = target-like
  transport         OTDF             d = -sum_j C_ij mu*_ij <= 0, high = close to the target
  dynamics          BOSA             log p_hat_tar(s'|s,a) relative to the target data's median

``estimate(name, source, target, profile, seed)`` returns an ``Estimate`` with those ``values`` and
a ``gap_like`` view of them (high = far from the target) for comparisons against the simulator's
oracle gap (``bench/estimator_oracle_report.py``). ``estimator_config(name, profile)`` is the part
of a profile an estimator depends on: the pipeline's cache key for the scores stage.

Each estimator is a row of ``ESTIMATORS``: its function and the profile fields it reads, so a new
one is a module under ``dmc.gap`` plus one row here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from dmc.data import Transitions
from dmc.errors import DmcError


def _knn(estimator: str):
    def values(source, target, profile, seed, work_dir):
        from dmc.gap.knn import knn_scores

        res = knn_scores(source, target, k=profile.knn_k, estimator=estimator, exact=profile.knn_exact)
        return np.asarray(res.scores, np.float32), {}

    return values


def _knn_raw(source, target, profile, seed, work_dir):
    from dmc.gap.knn import knn_scores, weights

    # the official indexing: D[:, k - 1] of a self search that includes the point itself is the
    # (k-1)-th other source point, against the k-th target point (compute_corresponding_score.py)
    res = knn_scores(source, target, k=profile.knn_k, standardize=False, exact=profile.knn_exact,
                     source_k=max(profile.knn_k - 1, 1))
    # log of squared distances is twice the log distance: rho doubles before Eq. 9's w = 1/(1 + rho^)
    return np.asarray(weights(2.0 * res.rho), np.float32), {}


def _classifier(as_score: bool):
    def values(source, target, profile, seed, work_dir):
        from dmc.gap.classifier import ClassifierConfig, classifier_score, train_domain_classifiers

        cfg = ClassifierConfig(hidden=tuple(profile.estimator_hidden), steps=profile.classifier_steps,
                               noise=profile.classifier_noise)
        clf = train_domain_classifiers(source, target, cfg, seed=seed)
        penalty = clf.penalty(source)
        return (classifier_score(penalty) if as_score else penalty), _losses(clf)

    return values


def _contrastive(source, target, profile, seed, work_dir):
    from dmc.gap.contrastive import ContrastiveConfig, train_contrastive

    cfg = ContrastiveConfig(hidden=tuple(profile.estimator_hidden), dim=profile.contrastive_dim,
                            steps=profile.contrastive_steps)
    enc = train_contrastive(source, target, cfg, seed=seed)
    return enc.score(source), _losses(enc)


def _transport(source, target, profile, seed, work_dir):
    from dmc.gap.transport import TransportConfig, ot_deviation

    return ot_deviation(source, target, TransportConfig(chunk=profile.ot_chunk), resume_dir=work_dir), {}


def _dynamics(source, target, profile, seed, work_dir):
    from dmc.gap.dynamics import DynamicsConfig, train_dynamics

    cfg = DynamicsConfig(ensemble=profile.dynamics_ensemble, steps=profile.dynamics_steps,
                         hidden=profile.dynamics_hidden)
    model = train_dynamics(target, cfg, seed=seed)
    return model.score(source), {**_losses(model), "reference": model.reference}


def _losses(trained) -> dict:
    return {"loss_first": trained.losses[0], "loss_last": trained.losses[-1]}


@dataclass(frozen=True)
class Estimator:
    """A gap estimator: ``values(source, target, profile, seed, work_dir) -> (values, info)``, the
    profile fields its scores depend on, whether a seed changes them, and whether higher values mean
    closer to the target. ``key_names`` and ``fixed`` keep the cache keys of stages made before."""

    values: Callable
    reads: tuple[str, ...]
    seeded: bool
    closer_is_higher: bool = True
    key_names: dict = field(default_factory=dict)  # profile field -> its name in the cache key
    fixed: dict = field(default_factory=dict)  # constant entries of the cache key


_KNN = ("knn_k", "knn_exact")
_KNN_KEY = {"knn_k": "k", "knn_exact": "exact"}  # the k-NN stage's historical key
_CLASSIFIER = ("estimator_hidden", "classifier_steps", "classifier_noise")

ESTIMATORS: dict[str, Estimator] = {
    "knn": Estimator(_knn("knn"), _KNN, seeded=False, key_names=_KNN_KEY),
    "knn-conditional": Estimator(_knn("knn-conditional"), _KNN, seeded=False, key_names=_KNN_KEY),
    # the official neighbour indexing (since 2026-12-22): another key than before
    "knn-raw": Estimator(_knn_raw, _KNN, seeded=False, fixed={"source_k": "k-1"}),
    "classifier": Estimator(_classifier(as_score=False), _CLASSIFIER, seeded=True, closer_is_higher=False),
    "classifier-score": Estimator(_classifier(as_score=True), _CLASSIFIER, seeded=True),
    "contrastive": Estimator(_contrastive, ("estimator_hidden", "contrastive_steps", "contrastive_dim"), seeded=True),
    "transport": Estimator(_transport, ("ot_chunk",), seeded=False),
    "dynamics": Estimator(_dynamics, ("dynamics_ensemble", "dynamics_steps", "dynamics_hidden"), seeded=True),
}


@dataclass(frozen=True, eq=False)
class Estimate:
    name: str
    values: np.ndarray  # (N,) float32, what the algorithm's treatment consumes
    gap_like: np.ndarray  # (N,) high = far from the target domain
    seconds: float = 0.0
    info: dict = field(default_factory=dict)


def get_estimator(name: str) -> Estimator:
    try:
        return ESTIMATORS[name]
    except KeyError:
        raise DmcError(f"unknown gap estimator {name!r}; expected one of {', '.join(ESTIMATORS)}") from None


def estimator_config(name: str, profile, seed: int = 0) -> dict:
    """The estimator's name and the budgets (and seed, for trained ones) its scores depend on."""
    est = get_estimator(name)
    cfg = {"estimator": name, **{est.key_names.get(f, f): getattr(profile, f) for f in est.reads}, **est.fixed}
    if est.seeded:
        cfg["seed"] = seed
    return cfg


def estimate(name: str, source: Transitions, target: Transitions, profile, seed: int = 0,
             work_dir=None) -> Estimate:
    """Run gap estimator ``name`` on (source, target) with ``profile``'s budgets.

    ``work_dir``: where a long estimator keeps its partial results so that a stopped run resumes
    (the transport estimator's solved chunks); a folder for these inputs and budgets only.

    ``profile`` is a ``dmc.experiments.RunProfile`` (or any object with the fields
    ``ESTIMATORS[name].reads`` names, e.g. ``dmc.experiments.get_run_profile("demo")``).
    """
    est = get_estimator(name)
    t0 = time.time()
    values, info = est.values(source, target, profile, seed, work_dir)
    values = np.asarray(values, np.float32)
    if values.shape != (len(source),) or not np.all(np.isfinite(values)):
        raise DmcError(f"gap estimator {name!r} gave {values.shape} values for {len(source)} source rows "
                       "(or non-finite ones)")
    gap_like = -values if est.closer_is_higher else values
    return Estimate(name, values, gap_like.astype(np.float32), time.time() - t0, info)
