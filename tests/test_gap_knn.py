"""The k-NN gap score: consistency (Eq. 6), self-exclusion, standardisation, errors, fast vs exact."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from dmc.errors import DmcError
from dmc.gap import SearchConfig, kl_estimate, knn_distances, knn_gap_arrays, knn_scores, weights
from helpers import tiny


def gaussian_kl(mu_p, var_p, mu_q, var_q) -> float:
    """KL(N(mu_p, diag var_p) || N(mu_q, diag var_q))."""
    mu_p, var_p, mu_q, var_q = map(np.asarray, (mu_p, var_p, mu_q, var_q))
    return float(0.5 * np.sum(var_p / var_q + (mu_q - mu_p) ** 2 / var_q - 1 + np.log(var_q / var_p)))


def test_kl_estimate_is_consistent_on_gaussians():
    d = 2
    mu_q, var_q = np.array([1.0, 0.0]), np.array([1.0, 1.0])
    truth = gaussian_kl(np.zeros(d), np.ones(d), mu_q, var_q)  # 0.5
    errors = {}
    for n in (300, 3000, 24000):
        errs = []
        for seed in range(3):
            rng = np.random.default_rng(seed)
            p = rng.normal(size=(n, d))
            q = mu_q + np.sqrt(var_q) * rng.normal(size=(n // 2, d))
            res = knn_gap_arrays(p, q, k=5, standardize=False, exact=True, quiet=True)
            est = kl_estimate(res.nu_target, res.nu_source, d, len(q))  # Eq. 6 with the d factor
            assert est == pytest.approx(res.extra["kl"])
            assert est == pytest.approx(d * res.rho.mean() + np.log(len(q) / (n - 1)))
            errs.append(est - truth)
        errors[n] = float(np.mean(np.abs(errs)))
    # measured: ~0.09, ~0.045, ~0.015
    assert errors[24000] < 0.04, errors
    assert errors[24000] < errors[3000] < errors[300], errors


def test_identical_distributions_give_kl_near_zero():
    rng = np.random.default_rng(1)
    p, q = rng.normal(size=(8000, 3)), rng.normal(size=(4000, 3))
    res = knn_gap_arrays(p, q, k=5, standardize=False, exact=True, quiet=True)
    assert abs(res.extra["kl"]) < 0.05


def brute_kth(x, base, k, self_search):
    d = np.linalg.norm(x[:, None, :] - base[None, :, :], axis=2)
    if self_search:
        np.fill_diagonal(d, np.inf)
    return np.sort(d, axis=1)[:, k - 1]


def test_self_exclusion_without_duplicates():
    rng = np.random.default_rng(2)
    xs, xt = rng.normal(size=(300, 4)), rng.normal(size=(100, 4)) + 0.5
    for k in (1, 5):
        res = knn_gap_arrays(xs, xt, k=k, standardize=False, exact=True, quiet=True)
        assert np.allclose(res.nu_source, brute_kth(xs, xs, k, True), rtol=1e-5)
        assert np.allclose(res.nu_target, brute_kth(xs, xt, k, False), rtol=1e-5)
        assert (res.nu_source > 1e-3).all()  # the point's own distance 0 is never its neighbour
        assert np.allclose(res.rho, np.log(res.nu_target) - np.log(res.nu_source))  # Eq. 7, not squared


def test_duplicates_are_neighbours_but_not_the_point_itself():
    rng = np.random.default_rng(3)
    xs = rng.normal(size=(200, 3))
    xs[1] = xs[0]  # one exact duplicate pair
    xt = rng.normal(size=(50, 3))
    res1 = knn_gap_arrays(xs, xt, k=1, standardize=False, exact=True, quiet=True)
    floor = res1.config["distance_floor"]
    assert res1.nu_source[0] == res1.nu_source[1] == floor  # the twin is at distance 0: floored
    assert res1.config["floored_distances"]["source"] == 2
    assert np.isfinite(res1.rho).all() and np.isfinite(res1.scores).all()
    res2 = knn_gap_arrays(xs, xt, k=2, standardize=False, exact=True, quiet=True)
    assert np.allclose(res2.nu_source, brute_kth(xs, xs, 2, True), rtol=1e-5)
    assert res2.nu_source[0] > 1e-3  # second neighbour: the twin counts once, the point itself not at all
    # Many copies (more than k+1 at distance 0) are handled the same way.
    xs[2:10] = xs[0]
    d, _ = knn_distances(xs.astype(np.float32), None, 3, SearchConfig(method="exact", quiet=True))
    assert (d[:10] == 0).all() and (d[10:] > 0).all()


def test_ivf_self_search_excludes_self_and_never_undershoots():
    rng = np.random.default_rng(4)
    x = (rng.normal(size=(6000, 6)) + 3 * rng.integers(0, 4, size=(6000, 1))).astype(np.float32)
    exact, _ = knn_distances(x, None, 5, SearchConfig(method="exact", quiet=True))
    fast, info = knn_distances(x, None, 5, SearchConfig(method="ivf", nlist=64, nprobe=8, quiet=True))
    assert info["method"] == "ivf" and info["nlist"] == 64
    assert (fast >= exact - 1e-6).all()  # an index can only miss neighbours
    assert np.mean(np.isclose(fast[:, -1], exact[:, -1])) > 0.9
    assert (fast[:, 0] > 0).all()


def test_fast_default_matches_exact_scores():
    rng = np.random.default_rng(5)
    centers = rng.normal(scale=3, size=(20, 8))
    xs = centers[rng.integers(0, 20, 20000)] + rng.normal(size=(20000, 8))
    xt = centers[rng.integers(0, 5, 2000)] + 0.7 * rng.normal(size=(2000, 8))
    search = SearchConfig(method="ivf", quiet=True)  # what the default uses from ~30k points up
    fast = knn_gap_arrays(xs, xt, k=5, search=search)
    exact = knn_gap_arrays(xs, xt, k=5, exact=True, quiet=True)
    assert fast.config["search"]["source_to_source"]["method"] == "ivf"
    assert exact.config["search"]["source_to_source"]["method"] == "exact"
    assert spearmanr(fast.rho, exact.rho).statistic > 0.98
    top_f, top_e = fast.scores >= np.median(fast.scores), exact.scores >= np.median(exact.scores)
    assert (top_f & top_e).sum() / top_e.sum() > 0.97


def test_weights_eq9_and_constant_shift():
    rho = np.array([0.3, -0.2, 1.5, 0.0])
    w = weights(rho)
    assert w.max() == 1.0 and np.argmax(w) == 1
    assert np.allclose(w, 1 / (1 + rho + 0.2))
    # A constant shift of rho (e.g. a density correction like log((N-1)/m)/d) leaves w unchanged.
    assert np.allclose(weights(rho + 0.37), w)


def test_standardisation_is_scale_invariant_and_raw_is_not():
    rng = np.random.default_rng(6)
    xs, xt = rng.normal(size=(400, 5)), rng.normal(size=(150, 5)) + [0.5, 0, 0, 0, 0]
    scaled_s, scaled_t = xs.copy(), xt.copy()
    scaled_s[:, 2] *= 1000.0
    scaled_t[:, 2] *= 1000.0
    std_a = knn_gap_arrays(xs, xt, standardize=True, exact=True, quiet=True)
    std_b = knn_gap_arrays(scaled_s, scaled_t, standardize=True, exact=True, quiet=True)
    assert np.allclose(std_a.rho, std_b.rho, atol=1e-4)
    raw_a = knn_gap_arrays(xs, xt, standardize=False, exact=True, quiet=True)
    raw_b = knn_gap_arrays(scaled_s, scaled_t, standardize=False, exact=True, quiet=True)
    assert not np.allclose(raw_a.rho, raw_b.rho, atol=1e-2)
    assert spearmanr(raw_b.rho, std_b.rho).statistic < 0.9  # raw: one dimension dominates


@pytest.mark.parametrize(
    "xs, xt, k, match",
    [
        (np.zeros((10, 3)), np.zeros((10, 4)), 5, "widths differ"),
        (np.random.default_rng(0).normal(size=(10, 3)), np.ones((3, 3)), 5, "fewer than k=5"),
        (np.random.default_rng(0).normal(size=(5, 3)), np.ones((10, 3)), 5, "at least 6"),
        (np.array([[0.0, np.nan]] * 8), np.ones((8, 2)), 2, r"non-finite value .* row 0, column 1"),
        (np.ones((8, 2)), np.array([[1.0, 2.0]] * 3 + [[np.inf, 0.0]]), 2, "target features: non-finite"),
        (np.ones((8, 2)), np.ones((8, 2)), 0, "positive integer"),
        (np.ones(8), np.ones((8, 1)), 2, "2-D"),
    ],
)
def test_bad_inputs_raise_clear_errors(xs, xt, k, match):
    with pytest.raises(DmcError, match=match):
        knn_gap_arrays(xs, xt, k=k, quiet=True)


def test_knn_scores_on_transitions_and_conditional_variant():
    src = tiny(300, seed=0)
    tar = tiny(120, seed=1)
    res = knn_scores(src, tar, k=5, quiet=True)
    assert res.config["estimator"] == "knn" and len(res.scores) == 300
    assert res.config["dim"] == 25 and res.config["standardize"] is True
    assert ((res.scores > 0) & (res.scores <= 1)).all()
    cond = knn_scores(src, tar, k=5, estimator="knn-conditional", quiet=True)
    sa = knn_gap_arrays(src.sas()[:, :14], tar.sas()[:, :14], k=5, quiet=True,
                        stats=(src.sas()[:, :14].mean(0), src.sas()[:, :14].std(0)))
    assert np.allclose(cond.rho, res.rho - sa.rho, atol=1e-5)  # rho_sas - rho_sa
    assert np.allclose(cond.rho_sa, sa.rho, atol=1e-5)
    assert cond.extra["kl"] == pytest.approx(cond.extra["kl_sas"] - cond.extra["kl_sa"])
    with pytest.raises(DmcError, match="unknown estimator"):
        knn_scores(src, tar, estimator="classifier")
    with pytest.raises(DmcError, match="dims differ"):
        knn_scores(src, tiny(50, obs_dim=17, action_dim=6), quiet=True)
