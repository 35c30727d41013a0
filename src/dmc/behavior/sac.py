"""Soft actor-critic in JAX for training the behaviour policies that make the benchmark datasets.

Twin Q with layer-normalised critics (stabler and more sample-efficient on these small budgets),
tanh-Gaussian actor, automatic entropy tuning. Environment steps and updates alternate in chunks:
``chunk`` env steps, then ``chunk * utd`` updates fused in one ``lax.scan`` call, so there is no
per-update Python work. Every ``eval_every`` steps the deterministic policy is evaluated for
``eval_episodes`` episodes and the actor is kept as a snapshot: the expert, the medium and the
medium-replay sequence are chosen from these snapshots afterwards.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization
from flax.training.train_state import TrainState

from dmc import checkpoint
from dmc.actors import LOG_STD_MAX, LOG_STD_MIN, actor_from_tensors, actor_tensors
from dmc.domains import get_domain, make_env
from dmc.evaluate import evaluate_policy
from dmc.paths import atomic_path, write_text_atomic



@dataclass(frozen=True)
class SACConfig:
    hidden: int = 256
    layers: int = 2
    batch: int = 256
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    warmup: int = 5000  # uniform-random steps before learning
    chunk: int = 1000  # env steps between fused update calls
    utd: int = 1  # updates per env step
    total_steps: int = 1_000_000
    eval_every: int = 10_000
    eval_episodes: int = 10
    buffer: int = 1_000_000
    seed: int = 0


class Actor(nn.Module):
    action_dim: int
    hidden: int = 256
    layers: int = 2

    @nn.compact
    def __call__(self, obs):
        x = obs
        for _ in range(self.layers):
            x = nn.relu(nn.Dense(self.hidden)(x))
        # Small last layer: the initial policy is near-uniform-mean with moderate std.
        out = nn.Dense(2 * self.action_dim, kernel_init=nn.initializers.uniform(1e-3))(x)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class _QHead(nn.Module):
    hidden: int
    layers: int

    @nn.compact
    def __call__(self, x):
        for _ in range(self.layers):
            x = nn.relu(nn.LayerNorm()(nn.Dense(self.hidden)(x)))
        return nn.Dense(1)(x)[..., 0]


class TwinCritic(nn.Module):
    """Two independent Q heads; returns (2, batch)."""

    hidden: int = 256
    layers: int = 2

    @nn.compact
    def __call__(self, obs, act):
        x = jnp.concatenate([obs, act], -1)
        return jnp.stack([_QHead(self.hidden, self.layers, name=f"q{i}")(x) for i in range(2)])


def sample_action(mean, log_std, key):
    """tanh-Gaussian sample and its log-probability (with the tanh change of variables)."""
    std = jnp.exp(log_std)
    u = mean + std * jax.random.normal(key, mean.shape)
    a = jnp.tanh(u)
    logp = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)
    logp -= (2 * (jnp.log(2.0) - u - jax.nn.softplus(-2 * u))).sum(-1)
    return a, logp


def init_state(cfg: SACConfig, obs_dim: int, action_dim: int):
    key = jax.random.PRNGKey(cfg.seed)
    k_a, k_c, key = jax.random.split(key, 3)
    actor = Actor(action_dim, cfg.hidden, cfg.layers)
    critic = TwinCritic(cfg.hidden, cfg.layers)
    o, a = jnp.zeros((1, obs_dim)), jnp.zeros((1, action_dim))
    actor_state = TrainState.create(apply_fn=actor.apply, params=actor.init(k_a, o), tx=optax.adam(cfg.lr))
    critic_params = critic.init(k_c, o, a)
    critic_state = TrainState.create(apply_fn=critic.apply, params=critic_params, tx=optax.adam(cfg.lr))
    alpha_state = TrainState.create(apply_fn=None, params={"log_alpha": jnp.zeros(())}, tx=optax.adam(cfg.lr))
    return {
        "actor": actor_state, "critic": critic_state, "target": critic_params,
        "alpha": alpha_state, "key": key,
    }


def make_update(cfg: SACConfig, action_dim: int):
    target_entropy = -float(action_dim)

    def update(state, batch):
        obs, act, rew, nxt, done = batch
        key, k1, k2 = jax.random.split(state["key"], 3)
        actor, critic, alpha_s = state["actor"], state["critic"], state["alpha"]
        alpha = jnp.exp(alpha_s.params["log_alpha"])

        mean, log_std = actor.apply_fn(actor.params, nxt)
        a2, logp2 = sample_action(mean, log_std, k1)
        q_next = critic.apply_fn(state["target"], nxt, a2).min(0) - alpha * logp2
        y = jax.lax.stop_gradient(rew + cfg.gamma * (1.0 - done) * q_next)

        def critic_loss(p):
            q = critic.apply_fn(p, obs, act)
            return ((q - y[None]) ** 2).mean(1).sum(), q.mean()

        (c_loss, q_mean), g = jax.value_and_grad(critic_loss, has_aux=True)(critic.params)
        critic = critic.apply_gradients(grads=g)

        def actor_loss(p):
            mean, log_std = actor.apply_fn(p, obs)
            a, logp = sample_action(mean, log_std, k2)
            q = critic.apply_fn(critic.params, obs, a).min(0)
            return (alpha * logp - q).mean(), logp.mean()

        (a_loss, logp), g = jax.value_and_grad(actor_loss, has_aux=True)(actor.params)
        actor = actor.apply_gradients(grads=g)

        def alpha_loss(p):
            return -(p["log_alpha"] * jax.lax.stop_gradient(logp + target_entropy))

        g = jax.grad(alpha_loss)(alpha_s.params)
        alpha_s = alpha_s.apply_gradients(grads=g)
        target = optax.incremental_update(critic.params, state["target"], cfg.tau)
        new = {"actor": actor, "critic": critic, "target": target, "alpha": alpha_s, "key": key}
        return new, {"critic_loss": c_loss, "actor_loss": a_loss, "q": q_mean, "alpha": alpha, "entropy": -logp}

    @jax.jit
    def update_many(state, batches):
        state, metrics = jax.lax.scan(update, state, batches)
        return state, jax.tree.map(jnp.mean, metrics)

    return update_many


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, action_dim: int):
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.act = np.zeros((capacity, action_dim), np.float32)
        self.rew = np.zeros(capacity, np.float32)
        self.nxt = np.zeros((capacity, obs_dim), np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.size = 0
        self.ptr = 0

    def add(self, o, a, r, o2, d):
        i = self.ptr
        self.obs[i], self.act[i], self.rew[i], self.nxt[i], self.done[i] = o, a, r, o2, d
        self.ptr = (i + 1) % len(self.obs)
        self.size = min(self.size + 1, len(self.obs))

    def sample(self, rng: np.random.Generator, n: int, batch: int):
        idx = rng.integers(0, self.size, size=(n, batch))
        return self.obs[idx], self.act[idx], self.rew[idx], self.nxt[idx], self.done[idx]

    def save(self, path: Path):
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                n = self.size
                np.savez(f, obs=self.obs[:n], act=self.act[:n], rew=self.rew[:n], nxt=self.nxt[:n],
                         done=self.done[:n], ptr=np.array(self.ptr))

    def load(self, path: Path):
        with np.load(path, allow_pickle=False) as z:
            n = len(z["rew"])
            self.obs[:n], self.act[:n], self.rew[:n], self.nxt[:n], self.done[:n] = (
                z["obs"], z["act"], z["rew"], z["nxt"], z["done"])
            self.size, self.ptr = n, int(z["ptr"])


def actor_params(state) -> dict:
    return jax.device_get(state["actor"].params)


STATE_FORMAT, RESUME_FORMAT, ACTOR_FORMAT = "dmc-sac-state/1", "dmc-sac-resume/1", "dmc-sac-actor/1"


def _is_state(raw: dict) -> bool:  # a state.msgpack of an older dmc (a bare tree)
    return "state" in raw and "step" in raw


def _is_resume(raw: dict) -> bool:
    return "actor" in raw and "step" in raw


def read_snapshot(path: Path) -> dict:
    """An actor snapshot's Flax params as a state dict (``{"params": ...}``)."""
    return checkpoint.read(path, ACTOR_FORMAT, "SAC actor snapshot", legacy=lambda r: "params" in r)


def numpy_actor(state):
    """The current actor as a NumPy MLP: acting one env step at a time without a jit dispatch
    (0.6 ms a step with one, a tenth of that without)."""
    return actor_from_tensors(actor_tensors(actor_params(state)))


def _load_resume(path: Path, state, rng: np.random.Generator):
    blob = checkpoint.read(path, RESUME_FORMAT, "SAC resume file", legacy=_is_resume)
    state = dict(state)
    state["actor"] = state["actor"].replace(params=serialization.from_state_dict(state["actor"].params, blob["actor"]))
    state["critic"] = state["critic"].replace(
        params=serialization.from_state_dict(state["critic"].params, blob["critic"]))
    state["target"] = serialization.from_state_dict(state["target"], blob["target"])
    state["alpha"] = state["alpha"].replace(params={"log_alpha": jnp.asarray(blob["log_alpha"])})
    rng.bit_generator.state = json.loads(blob["rng"])
    return state, int(blob["step"]), int(blob["episode"])


def train_sac(domain: str, out: "str | Path", cfg: SACConfig = SACConfig(), init_actor: dict | None = None,
              quiet: bool = False, resume_from: "str | Path | None" = None, refill: int = 10_000) -> Path:
    """Train SAC online in ``domain``; resumable. Writes under ``out``:

    ``state.msgpack`` + ``buffer.npz`` (resume), ``curve.jsonl`` (learning curve),
    ``snapshots/step_<n>.msgpack`` (actor weights at each evaluation), ``config.json``.

    Where ``out`` has no state yet, ``resume_from`` (a `write_resume` file) restarts a run from its
    committed weights on a machine that lost the run folder: the optimiser starts fresh and the
    first ``refill`` steps only collect data with the resumed policy, refilling the buffer before
    updates go on. ``out/resumed.jsonl`` records each such restart.
    """
    from tqdm import tqdm

    d = get_domain(domain)
    out = Path(out)
    (out / "snapshots").mkdir(parents=True, exist_ok=True)
    config = {"domain": d.name, "physics": d.physics, **dataclasses.asdict(cfg)}
    write_text_atomic(out / "config.json", json.dumps(config, indent=2))
    state = init_state(cfg, d.obs_dim, d.action_dim)
    if init_actor is not None:  # fine-tuning a source expert in a target domain
        state["actor"] = state["actor"].replace(params=init_actor)
    update_many = make_update(cfg, d.action_dim)
    buf = ReplayBuffer(cfg.buffer, d.obs_dim, d.action_dim)
    rng = np.random.default_rng(cfg.seed)
    step, episode = 0, 0
    learn_from = cfg.warmup
    if (out / "state.msgpack").exists():
        blob = checkpoint.read(out / "state.msgpack", STATE_FORMAT, "SAC state", legacy=_is_state)
        state = serialization.from_state_dict(state, blob["state"])
        step, episode = int(blob["step"]), int(blob["episode"])
        learn_from = int(blob.get("learn_from", cfg.warmup))
        rng.bit_generator.state = json.loads(blob["rng"])
        buf.load(out / "buffer.npz")
    elif resume_from is not None and Path(resume_from).exists():
        state, step, episode = _load_resume(Path(resume_from), state, rng)
        learn_from = step + refill
        with open(out / "resumed.jsonl", "a") as f:
            f.write(json.dumps({"step": step, "from": str(resume_from), "refill": refill}) + "\n")
    env = make_env(d)
    obs, _ = env.reset(seed=cfg.seed * 100_000 + episode)
    ep_ret = 0.0
    bar = tqdm(total=cfg.total_steps, initial=step, disable=quiet, desc=f"sac {d.name}")
    metrics = {}
    t0 = time.time()
    while step < cfg.total_steps:
        policy = numpy_actor(state)
        for _ in range(cfg.chunk):
            if step < cfg.warmup and init_actor is None:
                a = rng.uniform(-1, 1, d.action_dim)
            else:
                a = policy(obs[None].astype(np.float32), rng)[0]
            nxt, r, term, trunc, _ = env.step(a)
            buf.add(obs, a, r, nxt, float(term))
            ep_ret += r
            obs = nxt
            step += 1
            if term or trunc:
                episode += 1
                obs, _ = env.reset(seed=cfg.seed * 100_000 + episode)
                ep_ret = 0.0
        if step >= learn_from:
            batches = buf.sample(rng, cfg.chunk * cfg.utd, cfg.batch)
            state, m = update_many(state, batches)
            metrics = {k: float(v) for k, v in m.items()}
        bar.update(cfg.chunk)
        if step % cfg.eval_every == 0:
            policy = numpy_actor(state)
            ev = evaluate_policy(d.name, lambda o: policy(o, rng, deterministic=True), cfg.eval_episodes,
                                 seed=10_000)
            params = actor_params(state)
            snap = out / "snapshots" / f"step_{step:08d}.msgpack"
            checkpoint.write(snap, serialization.to_state_dict(params), ACTOR_FORMAT)
            row = {"step": step, "return_mean": ev["return_mean"], "return_std": ev["return_std"],
                   "episodes": episode, "seconds": time.time() - t0, **metrics}
            with open(out / "curve.jsonl", "a") as f:
                f.write(json.dumps(row) + "\n")
            bar.set_postfix(ret=f"{ev['return_mean']:.0f}")
            blob = {"state": serialization.to_state_dict(state), "step": step, "episode": episode,
                    "learn_from": learn_from, "rng": json.dumps(rng.bit_generator.state)}
            buf.save(out / "buffer.npz")
            checkpoint.write(out / "state.msgpack", blob, STATE_FORMAT)
            # A resumed run restarts its current episode: the env state is not checkpointed.
            obs, _ = env.reset(seed=cfg.seed * 100_000 + episode)
    bar.close()
    env.close()
    return out
