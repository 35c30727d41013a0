"""How well does the k-NN gap score track the true dynamics gap? (the oracle table of docs/gap.md)

Medium source data (SAC behaviour policies) does not exist yet, so each domain gets a stand-in:

* target (5k): the published OTDF file where there is one (hopper-gravity, halfcheetah-kinematic),
  else a 5k rollout in the target domain with noisy linear policies (walker2d-kinematic);
* source A (N): half rollouts in the *source* domain (a random policy and a noisy 1-NN behaviour
  clone of the target data, noise 0.1 and 0.3), half target-like (s, a) (rollouts of the noisy clone
  in the *target* domain) whose s' is replayed in the *source* simulator. Every source transition
  has a dynamics gap > 0; it varies with the state and the action.
* source B (N): a third each of A's two parts, and a third target-like rollouts in the target
  domain itself, whose gap is 0: the same (s, a) distribution as the replayed third, other s'.

For each estimator (knn, knn-conditional) x features (standardised, raw) the table gives the Spearman
correlation and the AUROC (top decile of true gap vs the rest) of rho (high = far from the target;
it ranks like -w) with the oracle gap; for stand-in B also the "dynamics AUROC" of rho for telling the
replayed third (source dynamics) from the target-domain third (gap 0), which share one (s, a)
distribution. "knn-conditional, d-weighted" (d_sas rho_sas - d_sa rho_sa,
the chain rule of the per-point log density ratio) is shown for comparison; it is not an option.

    .venv/bin/python bench/oracle_report.py [--n 100000] [--domains hopper-gravity,...] [--variants A,B] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from dmc.behavior import random_policy, rollout
from dmc.data import Transitions, concatenate, load, read_npz, write_npz
from dmc.domains import Simulator, get_domain
from dmc.paths import dmc_home

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
OTDF = SHARED / "data" / "otdf"
OTDF_TARGETS = {
    "hopper-gravity": "hopper_gravity_0.5_medium.hdf5",
    "halfcheetah-kinematic": "halfcheetah_kinematic_medium.hdf5",
}


# -- stand-in policies -------------------------------------------------------------------------
def linear_policy(obs_dim: int, action_dim: int, seed: int, noise: float):
    """a = tanh(W s + b) + noise with random W: a cheap family of distinct behaviours."""
    r = np.random.default_rng(seed)
    w = r.normal(0, 0.5, (obs_dim, action_dim))
    b = r.normal(0, 0.3, action_dim)

    def act(obs, rng):
        return np.clip(np.tanh(obs @ w + b) + noise * rng.normal(size=(len(obs), action_dim)), -1, 1)

    return act


def clone_policy(data: Transitions, noise: float):
    """A noisy 1-NN behaviour clone of ``data``: it visits states like the data's."""
    import faiss

    mu, sd = data.observations.mean(0), data.observations.std(0) + 1e-6
    index = faiss.IndexFlatL2(data.obs_dim)
    index.add(((data.observations - mu) / sd).astype(np.float32))

    def act(obs, rng):
        _, i = index.search(((obs - mu) / sd).astype(np.float32), 1)
        a = data.actions[i[:, 0]] + noise * rng.normal(size=(len(obs), data.action_dim))
        return np.clip(a, -1, 1)

    return act


def mixed_rollouts(domain, policies, size: int, seed: int) -> Transitions:
    """``size`` transitions split evenly over ``policies``, each rolled out in ``domain``."""
    parts = []
    for j, pol in enumerate(policies):
        n = size // len(policies) + (1 if j < size % len(policies) else 0)
        parts.append(rollout(domain, pol, size=n, seed=seed * 100 + j))
    return concatenate(parts)


def replay(data: Transitions, domain) -> Transitions:
    """The same (s, a) with s' (and r, terminal) from ``domain``'s simulator."""
    sim = Simulator(domain)
    try:
        nxt, rew, term = sim.one_step(data.observations, data.actions, data.qpos, data.qvel)
    finally:
        sim.close()
    return data.replace(next_observations=nxt.astype(np.float32), rewards=rew.astype(np.float32),
                        terminals=term.astype(np.float32), timeouts=np.zeros(len(data), np.float32))


def standin_target(domain: str, seed: int = 0) -> Transitions:
    d = get_domain(domain)
    if domain in OTDF_TARGETS:
        path = OTDF / OTDF_TARGETS[domain]
        if not path.exists():
            sys.exit(f"needs {path} (the shared OTDF data)")
        return load(path, domain=d)
    pols = [linear_policy(d.obs_dim, d.action_dim, 1000 + i, 0.2) for i in range(4)]
    return mixed_rollouts(d, pols, 5000, seed=seed + 7)


def standin_source(domain: str, target: Transitions, n: int, seed: int = 0, variant: str = "A") -> Transitions:
    """A: half source-domain rollouts, half target-like (s, a) replayed in the source simulator.
    B: a third of each, and a third target-like rollouts in the target domain itself (gap 0)."""
    d = get_domain(domain)
    src_pols = [random_policy(d.action_dim), clone_policy(target, 0.1), clone_policy(target, 0.3)]
    clones = [clone_policy(target, 0.1), clone_policy(target, 0.3)]
    if variant == "A":
        in_source = mixed_rollouts(d.source, src_pols, n - n // 2, seed=seed + 1)
        like_target = mixed_rollouts(d, clones, n // 2, seed=seed + 2)
        parts = [in_source, replay(like_target, d.source)]
    elif variant == "B":
        third = n // 3
        in_source = mixed_rollouts(d.source, src_pols, n - 2 * third, seed=seed + 1)
        like_target = mixed_rollouts(d, clones, 2 * third, seed=seed + 2)
        parts = [in_source, replay(like_target.select(slice(0, third)), d.source),
                 like_target.select(slice(third, 2 * third))]
    else:
        raise ValueError(f"unknown stand-in variant {variant!r}")
    return concatenate(parts, origin=f"standin-{variant}:{domain}:{n}:{seed}")


def cached_standin(domain: str, n: int, seed: int = 0, variant: str = "A") -> tuple[Transitions, Transitions]:
    """(source, target) for ``domain``, the source cached under $DMC_HOME/bench (~30 s per 100k)."""
    target = standin_target(domain, seed)
    tag = "" if variant == "A" else f"-{variant}"
    path = dmc_home() / "bench" / f"standin{tag}_{domain}_{n}_{seed}.npz"
    if path.exists():
        return read_npz(path), target
    t0 = time.time()
    source = standin_source(domain, target, n, seed, variant)
    write_npz(source, path)
    print(f"built the {domain} stand-in {variant} source ({n} transitions) in {time.time() - t0:.0f} s -> {path}",
          file=sys.stderr)
    return read_npz(path), target


# -- the table ----------------------------------------------------------------------------------
def dynamics_auroc(score: np.ndarray, variant: str) -> float | None:
    """Stand-in B only: AUROC of the score for the replayed third (source dynamics) against the
    target-domain third (gap 0). Both have the same (s, a) distribution; only s' differs."""
    if variant != "B":
        return None
    from dmc.gap import auroc

    n = len(score)
    third = n // 3
    both = score[n - 2 * third:]
    return auroc(both, np.arange(len(both)) < third)


def report(domains: list[str], n: int, k: int, seed: int, variant: str = "A") -> list[dict]:
    from dmc.gap import knn_scores, oracle_gap, oracle_metrics

    rows = []
    for domain in domains:
        source, target = cached_standin(domain, n, seed, variant)
        t0 = time.time()
        gap_file = dmc_home() / "bench" / f"oracle_{Path(str(source.origin)).stem}.npy"
        if gap_file.exists():
            gap = np.load(gap_file, allow_pickle=False)
        else:
            gap = oracle_gap(source, domain)
            np.save(gap_file, gap)
        t_oracle = time.time() - t0
        base = {"domain": domain, "standin": variant, "n_source": len(source), "n_target": len(target),
                "mean_gap": float(gap.mean()), "oracle_s": round(t_oracle, 1)}
        for estimator in ("knn", "knn-conditional"):
            for standardize in (True, False):
                t0 = time.time()
                res = knn_scores(source, target, k=k, estimator=estimator, standardize=standardize, quiet=True)
                m = oracle_metrics(res.rho, gap)
                feats = "standardised" if standardize else "raw"
                rows.append({**base, "estimator": estimator, "features": feats,
                             "spearman": m["spearman"], "auroc": m["auroc"], "score_s": round(time.time() - t0, 1),
                             "dynamics_auroc": dynamics_auroc(res.rho, variant)})
                print(json.dumps(rows[-1]), file=sys.stderr)
                if estimator == "knn-conditional":
                    # Not an option of knn_scores: the chain-rule form d_sas rho_sas - d_sa rho_sa, for comparison.
                    d_sa = source.obs_dim + source.action_dim
                    rho_sas = res.rho + res.rho_sa
                    m = oracle_metrics((d_sa + source.obs_dim) * rho_sas - d_sa * res.rho_sa, gap)
                    rows.append({**base, "estimator": "knn-conditional, d-weighted", "features": feats,
                                 "spearman": m["spearman"], "auroc": m["auroc"], "score_s": None,
                                 "dynamics_auroc": dynamics_auroc(
                                     (d_sa + source.obs_dim) * rho_sas - d_sa * res.rho_sa, variant)})
    return rows


def markdown(rows: list[dict]) -> str:
    out = ["| domain | stand-in | N source | estimator | features | Spearman(ρ, gap) | AUROC top-10% gap | mean gap |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['domain']} | {r['standin']} | {r['n_source']} | {r['estimator']} | {r['features']} | "
                   f"{r['spearman']:.3f} | {r['auroc']:.3f} | {r['mean_gap']:.3f} |")
    return "\n".join(out)


def pivot(rows: list[dict]) -> str:
    """One line per domain and stand-in; each cell 'Spearman / AUROC' of rho against the oracle gap
    (and, for stand-in B, '/ dynamics AUROC': replayed third vs target-domain third)."""
    cols = [("knn", "standardised"), ("knn", "raw"), ("knn-conditional", "standardised"),
            ("knn-conditional", "raw"), ("knn-conditional, d-weighted", "standardised")]
    head = ["knn std", "knn raw", "cond. std", "cond. raw", "cond. d-weighted std"]
    out = ["| domain | stand-in | mean gap | " + " | ".join(head) + " |", "|---|---|---|" + "---|" * len(cols)]
    keys = list(dict.fromkeys((r["domain"], r["standin"]) for r in rows))
    for dom, var in keys:
        sel = {(r["estimator"], r["features"]): r for r in rows if r["domain"] == dom and r["standin"] == var}
        cells = [f"{sel[c]['spearman']:.2f} / {sel[c]['auroc']:.2f}"
                 + (f" / {sel[c]['dynamics_auroc']:.2f}" if sel[c].get("dynamics_auroc") is not None else "")
                 if c in sel else "" for c in cols]
        gap = next(iter(sel.values()))["mean_gap"]
        out.append(f"| {dom} | {var} | {gap:.3f} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domains", default="hopper-gravity,walker2d-kinematic,halfcheetah-kinematic")
    p.add_argument("--n", type=int, default=100_000, help="source transitions per domain")
    p.add_argument("--k", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variants", default="A,B", help="stand-in sources (see the module docstring)")
    p.add_argument("--json", help="also write the rows as JSON here")
    args = p.parse_args(argv)
    rows = [r for v in args.variants.split(",") for r in report(args.domains.split(","), args.n, args.k, args.seed, v)]
    print(markdown(rows))
    print()
    print(pivot(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
