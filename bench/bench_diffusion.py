"""Denoiser speed: dmc.diffusion (JAX, scan-fused) against the PyTorch eager reference, same run.

Measures training steps/s (batch B, AdamW + EMA, the package's own fused chunk) and guided Heun
sampling samples/s (w = 1.2, so every step is one batch of 2B through the network) per width,
plus the bf16 matmul option and unguided (w = 1, one pass) sampling for JAX.

    .venv/bin/python bench/bench_diffusion.py --widths 256 512 1024 --seconds 3
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

X_DIM = 27  # hopper: 2·11 obs + 3 actions + reward + terminal

# PyTorch's OpenMP threads spin-wait by default; on a shared 2-core machine (load > cores) that
# makes eager PyTorch several times slower than it is. Passive waiting is its fair setting here.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def machine() -> dict:
    model = ""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = next((l.split(":", 1)[1].strip() for l in out.splitlines() if l.startswith("Model name")), "")
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu": model, "python": platform.python_version(),
            "load_avg": [round(x, 2) for x in os.getloadavg()]}


def timed(fn, seconds: float) -> float:
    """Calls per second of ``fn`` (already warm) over at least ``seconds`` and at least one call."""
    t0, n = time.perf_counter(), 0
    while True:
        fn()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def jax_train(width, dtype, batch, seconds, chunk=25):
    import jax
    import jax.numpy as jnp

    from dmc.diffusion import get_profile
    from dmc.diffusion.train import compiled, make_module, make_optimizer, make_train_chunk

    p = get_profile("demo", width=width, batch_size=batch, matmul_dtype=dtype, train_steps=100_000)
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(100_000, X_DIM)).astype(np.float32))
    y = jnp.asarray(rng.uniform(size=100_000).astype(np.float32))
    module, tx = make_module(p, X_DIM), make_optimizer(p)
    state = [compiled(module, tx, X_DIM)[0](jax.random.PRNGKey(0))]
    step = make_train_chunk(module, tx, p)
    key = jax.random.PRNGKey(0)

    def run():
        state[0], losses = step(state[0], x, y, key, chunk)
        losses.block_until_ready()

    run()  # compile
    return timed(run, seconds) * chunk


def jax_sample(width, dtype, batch, steps, w, seconds):
    import jax
    import jax.numpy as jnp

    from dmc.diffusion import get_profile
    from dmc.diffusion.generate import make_sampler
    from dmc.diffusion.train import compiled, make_module, make_optimizer

    p = get_profile("demo", width=width, matmul_dtype=dtype, sample_steps=steps)
    module = make_module(p, X_DIM)
    params = compiled(module, make_optimizer(p), X_DIM)[0](jax.random.PRNGKey(0)).ema
    y = jnp.asarray(np.random.default_rng(0).uniform(size=batch).astype(np.float32))
    fn = make_sampler(module, p, w).lower(params, jax.random.PRNGKey(0), y).compile()  # compile, don't run
    return timed(lambda: fn(params, jax.random.PRNGKey(1), y).block_until_ready(), seconds) * batch


def torch_train(width, batch, seconds):
    import torch

    from torch_denoiser import Trainer

    x, y = torch.randn(100_000, X_DIM), torch.rand(100_000)
    tr = Trainer(X_DIM, width, batch=batch)
    for _ in range(3):
        tr.step(x, y)
    return timed(lambda: tr.step(x, y), seconds)


def torch_sample(width, batch, steps, w, seconds):
    import torch

    from torch_denoiser import Denoiser, sample

    torch.manual_seed(0)
    net = Denoiser(X_DIM, width).eval()
    y = torch.rand(batch)
    sample(net, y[:8], X_DIM, steps, w)  # warm the allocator
    return timed(lambda: sample(net, y, X_DIM, steps, w), seconds) * batch


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--widths", type=int, nargs="+", default=[256, 512, 1024])
    ap.add_argument("--seconds", type=float, default=3.0, help="minimum timed seconds per measurement")
    ap.add_argument("--batch", type=int, default=256, help="training batch")
    ap.add_argument("--sample-batch", type=int, default=1024)
    ap.add_argument("--sample-steps", type=int, default=32)
    ap.add_argument("--guidance", type=float, default=1.2)
    ap.add_argument("--no-bf16", action="store_true", help="skip the bf16 matmul measurements")
    ap.add_argument("--no-torch", action="store_true")
    ap.add_argument("--json", help="also write the results here")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import jax
    info = machine()
    info["jax"] = jax.__version__
    if not args.no_torch:
        import torch
        info["torch"], info["torch_threads"] = torch.__version__, torch.get_num_threads()
        info["OMP_WAIT_POLICY"] = os.environ.get("OMP_WAIT_POLICY")
    rows = []
    for w in args.widths:
        r = {"width": w}
        r["jax_train"] = jax_train(w, "float32", args.batch, args.seconds)
        if not args.no_torch:
            r["torch_train"] = torch_train(w, args.batch, args.seconds)
        if not args.no_bf16:
            r["jax_bf16_train"] = jax_train(w, "bfloat16", args.batch, args.seconds)
        r["jax_sample"] = jax_sample(w, "float32", args.sample_batch, args.sample_steps, args.guidance, args.seconds)
        if not args.no_torch:
            r["torch_sample"] = torch_sample(w, args.sample_batch, args.sample_steps, args.guidance, args.seconds)
        if not args.no_bf16:
            r["jax_bf16_sample"] = jax_sample(w, "bfloat16", args.sample_batch, args.sample_steps, args.guidance,
                                              args.seconds)
        r["jax_sample_unguided"] = jax_sample(w, "float32", args.sample_batch, args.sample_steps, 1.0, args.seconds)
        rows.append(r)
        print(json.dumps(r), file=sys.stderr, flush=True)
    info["load_avg_end"] = [round(x, 2) for x in os.getloadavg()]

    def f(r, k, fmt="{:.1f}"):
        return fmt.format(r[k]) if k in r else "–"

    def ratio(r, a, b):
        return f"{r[a] / r[b]:.2f}×" if a in r and b in r else "–"

    print(f"machine: {info['nproc']} cores, {info['cpu']}; jax {info['jax']}"
          + (f", torch {info['torch']} ({info['torch_threads']} threads, OMP_WAIT_POLICY={info['OMP_WAIT_POLICY']})"
             if "torch" in info else "")
          + f"; load average {info['load_avg']} -> {info['load_avg_end']}")
    print(f"train batch {args.batch}; sampling Heun-{args.sample_steps}, guidance w={args.guidance:g}, "
          f"batch {args.sample_batch}\n")
    print("| width | train steps/s JAX | PyTorch | JAX/PyTorch | JAX bf16 | samples/s JAX | PyTorch | JAX/PyTorch "
          "| JAX bf16 | JAX unguided (w=1) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['width']} | {f(r, 'jax_train')} | {f(r, 'torch_train')} | {ratio(r, 'jax_train', 'torch_train')} "
              f"| {f(r, 'jax_bf16_train')} | {f(r, 'jax_sample', '{:.0f}')} | {f(r, 'torch_sample', '{:.0f}')} "
              f"| {ratio(r, 'jax_sample', 'torch_sample')} | {f(r, 'jax_bf16_sample', '{:.0f}')} "
              f"| {f(r, 'jax_sample_unguided', '{:.0f}')} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": info, "args": vars(args), "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
