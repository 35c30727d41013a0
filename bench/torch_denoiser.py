"""PyTorch reference of dmc.diffusion's denoiser, EDM loss, training step and guided Heun sampler.

Same network (SynthER residual MLP + noise and score embeddings + learned null embedding), same
optimiser (AdamW b2 0.99, cosine, grad clip 1, EMA per step), same sampler (Heun, guidance as one
2B batch). Eager mode: what a PyTorch user of SynthER's code runs. Only for bench/; not a package
dependency.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


class Fourier(nn.Module):
    def __init__(self, dim: int = 16):
        super().__init__()
        self.register_buffer("freqs", torch.randn(dim // 2))

    def forward(self, t):
        t = t[:, None]
        a = 2 * math.pi * t * self.freqs[None]
        return torch.cat([t, a.sin(), a.cos()], -1)


class Denoiser(nn.Module):
    def __init__(self, x_dim: int, width: int = 256, blocks: int = 6, dim_t: int = 128, fourier_dim: int = 16):
        super().__init__()
        self.noise_embed = nn.Sequential(Fourier(fourier_dim), nn.Linear(fourier_dim + 1, dim_t), nn.SiLU(),
                                         nn.Linear(dim_t, dim_t))
        self.score_embed = nn.Sequential(nn.Linear(1, dim_t), nn.SiLU(), nn.Linear(dim_t, dim_t))
        self.null = nn.Parameter(torch.randn(dim_t))
        self.proj = nn.Linear(x_dim, dim_t)
        self.inp = nn.Linear(dim_t, width)
        self.blocks = nn.ModuleList([nn.Linear(width, width) for _ in range(blocks)])
        self.out = nn.Linear(width, x_dim)

    def forward(self, x, c_noise, y, null):
        c = torch.where(null[:, None], self.null[None], self.score_embed(y[:, None]))
        h = self.inp(self.proj(x) + self.noise_embed(c_noise) + c)
        for lin in self.blocks:
            h = h + lin(F.relu(h))
        return self.out(F.relu(h))


def precond(net, x, sigma, y, null, sd=1.0):  # EDM Table 1 / Eq. 7
    s = sigma[:, None]
    return sd**2 / (s**2 + sd**2) * x + s * sd / (s**2 + sd**2).sqrt() * net(x / (s**2 + sd**2).sqrt(),
                                                                              0.25 * sigma.log(), y, null)


class Trainer:
    def __init__(self, x_dim, width, batch=256, lr=3e-4, steps=100_000, ema=0.999, seed=0):
        torch.manual_seed(seed)
        self.net = Denoiser(x_dim, width)
        self.ema = Denoiser(x_dim, width)
        self.ema.load_state_dict(self.net.state_dict())
        self.ema.requires_grad_(False)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=lr, betas=(0.9, 0.99), weight_decay=0.0)
        self.sched = torch.optim.lr_scheduler.CosineAnnealingLR(self.opt, steps)
        self.batch, self.decay, self.t = batch, ema, 0

    def step(self, x_all, y_all):
        idx = torch.randint(0, x_all.shape[0], (self.batch,))
        x0, y = x_all[idx], y_all[idx]
        null = torch.rand(self.batch) < 0.25
        sigma = (-1.2 + 1.2 * torch.randn(self.batch)).exp()
        noisy = x0 + sigma[:, None] * torch.randn_like(x0)
        err = ((precond(self.net, noisy, sigma, y, null) - x0) ** 2).mean(-1)
        loss = ((sigma**2 + 1) / sigma**2 * err).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.net.parameters(), 1.0)
        self.opt.step()
        self.sched.step()
        d = min(self.decay, (1 + self.t) / (10 + self.t))
        with torch.no_grad():
            for e, p in zip(self.ema.parameters(), self.net.parameters()):
                e.lerp_(p, 1 - d)
        self.t += 1
        return loss


@torch.no_grad()
def sample(net, y, x_dim, steps=32, w=1.2, sigma_min=0.002, sigma_max=80.0, rho=7.0):
    """Deterministic Heun (EDM Alg. 2, S_churn 0) with guidance D̂ = w D(y) + (1−w) D(∅) (DmC Eq. 5)."""
    b = y.shape[0]
    i = torch.arange(steps, dtype=torch.float32)
    sig = (sigma_max ** (1 / rho) + i / (steps - 1) * (sigma_min ** (1 / rho) - sigma_max ** (1 / rho))) ** rho
    sig = torch.cat([sig, torch.zeros(1)])
    yy = torch.cat([y, y])
    null = torch.cat([torch.zeros(b, dtype=torch.bool), torch.ones(b, dtype=torch.bool)])

    def den(x, s):
        out = precond(net, torch.cat([x, x]), torch.full((2 * b,), float(s)), yy, null)
        return w * out[:b] + (1 - w) * out[b:]

    x = sig[0] * torch.randn(b, x_dim)
    for k in range(steps):
        s, sn = sig[k], sig[k + 1]
        d = (x - den(x, s)) / s
        xn = x + (sn - s) * d
        if sn > 0:
            xn = x + (sn - s) * 0.5 * (d + (xn - den(xn, sn)) / sn)
        x = xn
    return x
