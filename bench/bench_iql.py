"""DmC/IQL update throughput: dmc's scan-fused JAX update vs a CORL-style PyTorch eager reference.

Both do the same work per step: a 128 source + 128 target batch, twin Q / V / Gaussian actor
(256, 256), the omega-weighted source TD loss (Eq. 10), AWR, and (for DmC) the CVAE prior
(hidden 750) on the actor's action (Eq. 11), then Polyak averaging. Run on a quiet machine:

    .venv/bin/python bench/bench_iql.py [--steps 2000] [--threads 2]
    taskset -c 1 .venv/bin/python bench/bench_iql.py --threads 1   # per core: how sweeps run (BENCHMARKS.md)
    .venv/bin/python bench/bench_iql.py --seeds 3   # vmapped seeds vs one seed at a time (no PyTorch)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

# PyTorch eager spins its OpenMP threads by default, which collapses under any other load.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def random_batches(n: int, obs_dim: int, act_dim: int, n_target: int = 5000) -> tuple[dict, dict]:
    """Random source (with scores w) and target device arrays of the loop's layout: the update's cost
    does not depend on the values."""
    import jax.numpy as jnp

    rng = np.random.default_rng(0)

    def arrays(m, with_w):
        d = {"obs": rng.normal(size=(m, obs_dim)), "act": rng.uniform(-1, 1, (m, act_dim)), "rew": rng.normal(size=m),
             "nxt": rng.normal(size=(m, obs_dim)), "done": np.zeros(m)}
        if with_w:
            d["w"] = rng.uniform(size=m)
        return {k: jnp.asarray(v, dtype=jnp.float32) for k, v in d.items()}

    return arrays(n, True), arrays(n_target, False)


def steps_per_second(run, state, src, tar, steps: int, chunk: int) -> float:
    """Update steps per second of a jitted chunk ``run`` (compiled first, then timed over ``steps``)."""
    import jax

    state, _ = run(state, src, tar)  # compile
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    for _ in range(steps // chunk):
        state, _ = run(state, src, tar)
    jax.block_until_ready(state)
    return steps / (time.perf_counter() - t0)


def bench_jax(steps: int, prior: bool, obs_dim=11, act_dim=3, n=100_000, seeds: int = 1) -> float:
    """Update steps per second; with ``seeds`` > 1, seed-steps per second of ``seeds`` vmapped runs
    (each seed its own state and scores, the data shared, as ``dmc run --seeds`` trains them)."""
    import jax

    from dmc.agents import CVAE, IQLConfig, Treatment, init_iql, make_update
    from dmc.train.loop import TrainConfig, make_chunk, stack_states

    # the PyTorch reference's readings, so both do the same work: a Gaussian AWR actor (state-independent
    # log-std), a one-sample ELBO prior at tanh(mu), all 128 source rows kept with omega (not the
    # learner's defaults)
    cfg = IQLConfig(steps=steps, cvae_lambda=0.1 if prior else 0.0, actor_loss="gaussian", actor_log_std="param",
                    prior="elbo")
    treatment = Treatment("dmc", drop_filtered=False)
    model = CVAE(act_dim, 750) if prior else None
    params = model.init(jax.random.PRNGKey(0), np.zeros((1, obs_dim), np.float32), np.zeros((1, act_dim), np.float32),
                        jax.random.PRNGKey(0)) if prior else None
    states = [init_iql(jax.random.PRNGKey(1 + i), obs_dim, act_dim, cfg, prior=params) for i in range(seeds)]
    src, tar = random_batches(n, obs_dim, act_dim)
    chunk = 500
    if seeds == 1:
        state = states[0]
        run = make_chunk(make_update(cfg, model), treatment, TrainConfig(), chunk)
    else:
        state = stack_states(states)
        src["w"] = jax.numpy.stack([jax.numpy.roll(src["w"], i) for i in range(seeds)])  # per-seed scores
        axes = ({k: 0 if k == "w" else None for k in src}, {k: None for k in tar})
        run = make_chunk(make_update(cfg, model), treatment, TrainConfig(), chunk, seed_axes=axes)
    return seeds * steps_per_second(run, state, src, tar, (steps // chunk) * chunk, chunk)


def bench_torch(steps: int, prior: bool, obs_dim=11, act_dim=3, n=100_000) -> float:
    import copy

    import torch
    from torch import nn

    def mlp(i, o, h=256):
        return nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, o))

    q1, q2, v = mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1), mlp(obs_dim, 1)
    q1t, q2t = copy.deepcopy(q1), copy.deepcopy(q2)
    actor = mlp(obs_dim, act_dim)
    log_std = nn.Parameter(torch.zeros(act_dim))
    enc, dec = mlp(obs_dim + act_dim, 4 * act_dim, 750), mlp(obs_dim + 2 * act_dim, act_dim, 750)
    opt_q = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), 3e-4)
    opt_v = torch.optim.Adam(v.parameters(), 3e-4)
    opt_a = torch.optim.Adam(list(actor.parameters()) + [log_std], 3e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt_a, steps)
    g = torch.Generator().manual_seed(0)
    src = {"obs": torch.randn(n, obs_dim, generator=g), "act": torch.rand(n, act_dim, generator=g) * 2 - 1,
           "rew": torch.randn(n, generator=g), "nxt": torch.randn(n, obs_dim, generator=g), "done": torch.zeros(n),
           "w": torch.rand(n, generator=g)}
    tar = {k: v_[:5000].clone() for k, v_ in src.items() if k != "w"}

    def step():
        i, j = torch.randint(0, n, (128,)), torch.randint(0, 5000, (128,))
        s = {k: x[i] for k, x in src.items()}
        t = {k: x[j] for k, x in tar.items()}
        w = s["w"]
        omega = w * (w >= torch.quantile(w, 0.5)).float()
        obs, act = torch.cat([s["obs"], t["obs"]]), torch.cat([s["act"], t["act"]])
        rew, nxt, done = torch.cat([s["rew"], t["rew"]]), torch.cat([s["nxt"], t["nxt"]]), torch.cat([s["done"], t["done"]])
        sa = torch.cat([obs, act], -1)
        with torch.no_grad():
            qt = torch.min(q1t(sa), q2t(sa))[:, 0]
        vv = v(obs)[:, 0]
        diff = qt - vv
        v_loss = (torch.abs(0.7 - (diff < 0).float()) * diff**2).mean()
        opt_v.zero_grad(); v_loss.backward(); opt_v.step()
        with torch.no_grad():
            y = rew + 0.99 * (1 - done) * v(nxt)[:, 0]
        q_loss = 0.0
        for q in (q1, q2):
            td2 = (q(sa)[:, 0] - y) ** 2
            q_loss = q_loss + (omega * td2[:128]).mean() + td2[128:].mean()
        opt_q.zero_grad(); q_loss.backward(); opt_q.step()
        adv_w = torch.clamp(torch.exp(3.0 * (qt - vv.detach())), max=100.0)
        mean = torch.tanh(actor(obs))
        ls = log_std.clamp(-5, 2)
        logp = (-0.5 * ((act - mean) / ls.exp()) ** 2 - ls - 0.9189385).sum(-1)
        a_loss = -(adv_w * logp).mean()
        if prior:
            h = enc(torch.cat([obs, mean], -1))
            mu, lsz = h.chunk(2, -1)
            lsz = lsz.clamp(-4, 15)
            z = mu + lsz.exp() * torch.randn_like(mu)
            recon = torch.tanh(dec(torch.cat([obs, z], -1)))
            kl = 0.5 * (mu**2 + (2 * lsz).exp() - 1 - 2 * lsz).sum(-1)
            a_loss = a_loss - 0.1 * (-((recon - mean) ** 2).sum(-1) - 0.5 * kl).mean()
        opt_a.zero_grad(); a_loss.backward(); opt_a.step(); sched.step()
        with torch.no_grad():
            for net, tgt in ((q1, q1t), (q2, q2t)):
                for p, pt in zip(net.parameters(), tgt.parameters()):
                    pt.mul_(0.995).add_(0.005 * p)

    for _ in range(50):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--seeds", type=int, default=0,
                    help="instead of the PyTorch comparison: N vmapped seeds against one seed at a time (DmC update)")
    args = ap.parse_args()
    if args.threads == 1:  # one core each, as sweeps run: XLA single-threaded too (set before JAX starts)
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                                   + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    if args.seeds:
        # seed-steps/s of one seed at a time vs N vmapped seeds, interleaved against load drift
        one = [bench_jax(args.steps, True) for _ in range(2)]
        many = [bench_jax(args.steps, True, seeds=args.seeds) for _ in range(2)]
        one.append(bench_jax(args.steps, True))
        many.append(bench_jax(args.steps, True, seeds=args.seeds))
        o, m = float(np.median(one)), float(np.median(many))
        print(json.dumps({"machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                          "steps": args.steps, "update": "dmc (IQL + CVAE prior)", "seeds": args.seeds,
                          "one_seed_steps_per_s": round(o, 1), "vmapped_seed_steps_per_s": round(m, 1),
                          "ratio": round(m / o, 2)}, indent=2))
        return
    import torch

    torch.set_num_threads(args.threads)
    rows = []
    for prior in (False, True):
        name = "dmc (IQL + CVAE prior)" if prior else "iql (omega-weighted)"
        # Interleave the two so that drift in machine load hits both alike.
        j1 = bench_jax(args.steps, prior)
        t1 = bench_torch(args.steps // 2, prior)
        j2 = bench_jax(args.steps, prior)
        t2 = bench_torch(args.steps // 2, prior)
        j, t = (j1 + j2) / 2, (t1 + t2) / 2
        rows.append({"update": name, "jax_steps_per_s": round(j, 1), "torch_steps_per_s": round(t, 1),
                     "ratio": round(j / t, 2)})
    print(json.dumps({"machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                      "threads": args.threads, "steps": args.steps, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
