"""IQL (Kostrikov et al.) with per-sample source weights: the learner DmC and the baselines share.

One update step takes a source batch (with per-sample TD weights omega, from a source-sample
treatment) and a target batch:
  V:  expectile regression of min Q_target(s, a) on source ∪ target (IQL's value loss, appendix Eq. for IQL);
  Q:  E_tar[(Q - r - gamma V(s'))^2] + E_src[omega (Q - r - gamma V(s'))^2]          (Eq. 10);
  pi: AWR, exp(beta (Q - V)) clipped at 100 times the behaviour-cloning loss, on source ∪ target,
      minus lambda E_s[log pi_b^tar(pi(s)|s)] with the target-behaviour CVAE          (Eq. 11).
With omega = 1 and lambda = 0 this is plain IQL on source ∪ target (the paper's IQL row).

Where the paper is silent the defaults follow the authors' code (linhlpv/DmC,
offdynamics/algo/offline_offline/iql_score_weight_cvae_filter_wi.py); each such choice is a field
of ``IQLConfig`` so the other reading stays reachable (docs/fidelity.md):
  actor_loss  "gaussian": -exp(beta A) log N(a; tanh mu(s), sigma(s)) (the paper's IQL appendix: a log-likelihood)
              | "mse": exp(beta A) ||tanh(mu(s)) - a||^2 (the official code)
  actor_log_std "state": sigma(s) from a head clamped to [-20, 2] (Table tab:hyper, the official actor) | "param"
  prior       "official": log sum_m N(a~; D(s, z_m), 0.1) over m = 1..10 latents z_m ~ q(z|s, a~) at a
              reparameterised policy sample a~ (official ``dataset_prob``) | "elbo": one-sample ELBO at tanh(mu)
  td_norm     "split": Eq. 10's two expectations, each a batch mean | "joint": one mean over kept source ∪ target (official)
  prior_states "all": the prior on source ∪ target states (Eq. 11, official) | "target": on target states only
  actor_source_weight  1: source rows count as target rows in the AWR loss (Eq. 11) | 0: the actor learns from
              target rows only (a diagnosis switch, ``--set learner.actor_source_weight=0``)
Which rows reach V, Q and pi (the filtered source rows dropped, or only zero-weighted in Q) is the
source-sample treatment's ``drop_filtered`` (``dmc.agents.treatments``).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from dmc.agents.cvae import CVAE, dataset_log_prob, elbo
from dmc.agents.networks import LOG_STD_FORMS, GaussianActor, TwinQ, ValueNet, gaussian_log_prob
from dmc.agents.state import IQLState


@dataclass(frozen=True)
class IQLConfig:
    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    gamma: float = 0.99
    polyak: float = 0.005
    expectile: float = 0.7
    beta: float = 3.0  # inverse temperature of the advantage weights
    adv_clip: float = 100.0  # exp(beta * A) is clipped here
    steps: int = 1_000_000  # the actor's cosine schedule spans these
    cvae_lambda: float = 0.1  # lambda of Eq. 11 (0 turns the regulariser off)
    # "gaussian": -exp(beta A) log pi(a|s), the paper's IQL appendix (L_pi = E[exp(beta A) log pi(a|s)]) |
    # "mse": exp(beta A) ||tanh(mu) - a||^2 (the official code's Policy.bc_loss)
    actor_loss: str = "gaussian"
    actor_log_std: str = "state"  # "state": a clamped [-20, 2] head (Table tab:hyper) | "param": one free vector
    prior: str = "official"  # "official" (dataset_prob) | "elbo" (one-sample ELBO at tanh(mu))
    prior_samples: int = 10  # latents in the official prior's logsumexp
    prior_beta: float = 0.4  # the official prior's decoder variance is prior_beta / 4 = 0.1
    td_norm: str = "split"  # "split" (Eq. 10 as written) | "joint" (official: one mean over the whole batch)
    # the states the prior is averaged over: "all" = source ∪ target (Eq. 11 and the official code) |
    # "target": the target rows only, where the CVAE was trained (not in the paper; a diagnosis switch)
    prior_states: str = "all"
    # the source rows' weight in the actor's AWR loss, relative to the target rows' 1 (not in the paper;
    # a diagnosis switch): 1 = Eq. 11 as written, 0 = the actor learns from the target rows only while
    # the source still shapes Q and V. It says whether the source hurts through the critic or the actor.
    actor_source_weight: float = 1.0

    def __post_init__(self):
        for name, allowed in (("actor_loss", ACTOR_LOSSES), ("prior", PRIORS), ("td_norm", TD_NORMS),
                              ("prior_states", PRIOR_STATES), ("actor_log_std", LOG_STD_FORMS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"IQLConfig.{name}: expected one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if self.prior_samples < 1:
            raise ValueError(f"IQLConfig.prior_samples: expected >= 1, got {self.prior_samples}")
        if not self.actor_source_weight >= 0:
            raise ValueError(f"IQLConfig.actor_source_weight: expected a value >= 0, got {self.actor_source_weight}")


ACTOR_LOSSES = ("mse", "gaussian")
PRIORS = ("official", "elbo")
TD_NORMS = ("split", "joint")
PRIOR_STATES = ("all", "target")


def iql_reward_scale(*datasets) -> float:
    """1000 / (max - min) of the complete episodes' returns over ``datasets``: IQL's locomotion
    reward normalisation, which beta = 3 and tau = 0.7 were tuned under."""
    returns = np.concatenate([d.episode_returns()[d.episode_complete()] for d in datasets])
    if returns.size < 2 or returns.max() <= returns.min():
        raise ValueError("reward_scale 'iql' needs at least two complete episodes with different returns")
    return float(1000.0 / (returns.max() - returns.min()))


def expectile_loss(diff, tau):
    """|tau - 1(diff < 0)| diff^2 (IQL's asymmetric L2)."""
    return jnp.abs(tau - (diff < 0).astype(diff.dtype)) * diff**2


def init_iql(key, obs_dim: int, action_dim: int, cfg: IQLConfig, prior=None) -> IQLState:
    """The learner state; ``prior`` (the target-behaviour CVAE's parameters) rides in it as a constant,
    so that states of several seeds, each with its own prior, stack and vmap as one."""
    k_q, k_v, k_a, key = jax.random.split(key, 4)
    o, a = jnp.zeros((1, obs_dim)), jnp.zeros((1, action_dim))
    q_net, v_net, actor = TwinQ(cfg.hidden), ValueNet(cfg.hidden), GaussianActor(action_dim, cfg.hidden, cfg.actor_log_std)
    q_params = q_net.init(k_q, o, a)
    schedule = optax.cosine_decay_schedule(cfg.lr, cfg.steps)
    return IQLState(
        key=key, step=jnp.zeros((), jnp.int32),
        actor=TrainState.create(apply_fn=actor.apply, params=actor.init(k_a, o), tx=optax.adam(schedule)),
        q=TrainState.create(apply_fn=q_net.apply, params=q_params, tx=optax.adam(cfg.lr)), q_target=q_params,
        v=TrainState.create(apply_fn=v_net.apply, params=v_net.init(k_v, o), tx=optax.adam(cfg.lr)),
        prior=prior)


def td_loss(q_pred, target, omega_src, n_src: int, norm: str = "split"):
    """Eq. 10: unweighted target TD^2 plus omega-weighted source TD^2, per Q head.

    ``q_pred`` is (2, n_src + n_tar) with the source rows first; ``omega_src`` is (n_src,).
    ``norm="split"`` takes each term as its own batch mean (Eq. 10's two expectations);
    ``"joint"`` one mean over all rows with target weight 1 (the official code's weighted loss).
    """
    td2 = (q_pred - target[None]) ** 2
    if norm == "joint":
        w = jnp.concatenate([omega_src, jnp.ones(td2.shape[1] - n_src, td2.dtype)])
        return (w[None] * td2).mean(1).sum()
    src = (omega_src[None] * td2[:, :n_src]).mean(1)
    tar = td2[:, n_src:].mean(1)
    return (src + tar).sum()


def bc_loss(mean, log_std, act, form: str):
    """The per-row behaviour-cloning loss that AWR weights: ||tanh(mu) - a||^2 ("mse", the official
    actor) or -log N(a; tanh(mu), exp(log_std)) ("gaussian")."""
    if form == "mse":
        return ((mean - act) ** 2).sum(-1)
    return -gaussian_log_prob(mean, log_std, act)


def awr_mean(per_row, n_src: int, source_weight: float = 1.0):
    """The AWR loss over source ∪ target rows (source first), the source rows weighted by
    ``source_weight``: the plain batch mean at 1, the target rows' mean alone at 0."""
    if source_weight == 1.0:
        return per_row.mean()
    m = jnp.concatenate([jnp.full(n_src, source_weight, per_row.dtype), jnp.ones(per_row.shape[0] - n_src, per_row.dtype)])
    return (m * per_row).sum() / m.sum()


def policy_sample(mean, log_std, key):
    """a~ = tanh(atanh(mean) + sigma eps), the reparameterised tanh-Gaussian sample the official prior
    is evaluated at (its ``policy(state)`` rsample)."""
    u = jnp.arctanh(jnp.clip(mean, -1.0 + 1e-6, 1.0 - 1e-6))
    return jnp.tanh(u + jnp.exp(log_std) * jax.random.normal(key, mean.shape))


def prior_log_lik(cfg: IQLConfig, model: CVAE, params, obs, mean, log_std, key, cvae_beta: float = 0.5):
    """log pi_b^tar(pi(s)|s) of Eq. 11, per row, in the form ``cfg.prior`` names."""
    if cfg.prior == "elbo":
        return elbo(model, params, obs, mean, key, cvae_beta)
    k_pi, k_z = jax.random.split(key)
    return dataset_log_prob(model, params, obs, policy_sample(mean, log_std, k_pi), k_z,
                            cfg.prior_samples, cfg.prior_beta)


def make_update(cfg: IQLConfig, cvae_model: CVAE | None = None, cvae_beta: float = 0.5):
    """The pure update ``(state, src, tar) -> (state, metrics)``.

    ``src``/``tar`` are dicts of obs, act, rew, nxt, done; ``src["omega"]`` holds the TD weights.
    With ``cvae_model`` and lambda > 0 the prior's parameters are read from ``state.prior``. Any state
    with IQL's fields works (``SRPOState``'s discriminator passes through untouched).
    """
    use_prior = cvae_model is not None and cfg.cvae_lambda > 0

    def update(state, src, tar):
        cvae_params = prior_params(state, use_prior)
        n_src = src["obs"].shape[0]
        cat = {k: jnp.concatenate([src[k], tar[k]]) for k in ("obs", "act", "rew", "nxt", "done")}
        key, k_prior = jax.random.split(state.key)
        q_state, v_state, actor = state.q, state.v, state.actor

        # V: expectile regression on the target network's min Q.
        q_t = q_state.apply_fn(state.q_target, cat["obs"], cat["act"]).min(0)

        def v_loss_fn(p):
            v = v_state.apply_fn(p, cat["obs"])
            return expectile_loss(q_t - v, cfg.expectile).mean(), v

        (v_loss, v), g = jax.value_and_grad(v_loss_fn, has_aux=True)(v_state.params)
        v_state = v_state.apply_gradients(grads=g)

        # Q: Eq. 10 with the updated V for the bootstrap.
        target = cat["rew"] + cfg.gamma * (1.0 - cat["done"]) * v_state.apply_fn(v_state.params, cat["nxt"])
        target = jax.lax.stop_gradient(target)

        def q_loss_fn(p):
            return td_loss(q_state.apply_fn(p, cat["obs"], cat["act"]), target, src["omega"], n_src, cfg.td_norm)

        q_loss, g = jax.value_and_grad(q_loss_fn)(q_state.params)
        q_state = q_state.apply_gradients(grads=g)

        # pi: AWR plus the target-behaviour prior (Eq. 11).
        weights = jnp.minimum(jnp.exp(cfg.beta * (q_t - jax.lax.stop_gradient(v))), cfg.adv_clip)

        def actor_loss_fn(p):
            mean, log_std = actor.apply_fn(p, cat["obs"])
            awr = awr_mean(weights * bc_loss(mean, log_std, cat["act"], cfg.actor_loss), n_src, cfg.actor_source_weight)
            if not use_prior:
                return awr, (awr, jnp.zeros(()), log_std)
            log_b = prior_log_lik(cfg, cvae_model, cvae_params, cat["obs"], mean, log_std, k_prior, cvae_beta)
            log_b = log_b[n_src:].mean() if cfg.prior_states == "target" else log_b.mean()
            return awr - cfg.cvae_lambda * log_b, (awr, log_b, log_std)

        (a_loss, (awr, log_b, log_std)), g = jax.value_and_grad(actor_loss_fn, has_aux=True)(actor.params)
        actor = actor.apply_gradients(grads=g)

        q_target = optax.incremental_update(q_state.params, state.q_target, cfg.polyak)
        new = state.replace(q=q_state, q_target=q_target, v=v_state, actor=actor, key=key, step=state.step + 1)
        metrics = {"v_loss": v_loss, "q_loss": q_loss, "actor_loss": a_loss, "awr_loss": awr,
                   "prior_log_lik": log_b, "v_mean": v.mean(), "actor_std": jnp.exp(log_std).mean(),
                   **batch_diagnostics(q_t, v, weights, src, n_src)}
        return new, metrics

    return update


def batch_diagnostics(q, v, weights, src: dict, n_src: int) -> dict:
    """What each evaluation logs about the batch the update saw: Q and V on its source and target
    rows, the source TD weights (mean, share kept), the synthetic share of the kept source rows and
    the AWR weights' quantiles. ``src["syn"]`` (1 for a synthetic row) and ``src["kept_frac"]`` (set
    by a treatment that drops the filtered rows) are optional."""
    omega = src["omega"]
    kept = (omega > 0).astype(jnp.float32)
    syn = src.get("syn", jnp.zeros_like(omega))
    qs = jnp.quantile(weights, jnp.array([0.1, 0.5, 0.9]))
    return {"q_src": q[:n_src].mean(), "q_tar": q[n_src:].mean(), "v_src": v[:n_src].mean(),
            "v_tar": v[n_src:].mean(), "omega_mean": omega.mean(),
            "omega_kept": src.get("kept_frac", kept.mean()),  # share of the sampled source rows kept
            "synthetic_share_kept": (syn * kept).sum() / jnp.maximum(kept.sum(), 1.0),
            "awr_weight_p10": qs[0], "awr_weight_p50": qs[1], "awr_weight_p90": qs[2]}


def prior_params(state, use_prior: bool):
    """The CVAE parameters the update regularises towards (None without a prior)."""
    if not use_prior:
        return None
    if state.prior is None:
        raise ValueError("the update has a target-behaviour prior (cvae_model, lambda > 0) but the state has "
                         "no 'prior' parameters: pass prior=cvae_params to the init function")
    return state.prior


def actor_action(actor: TrainState, obs):
    """The deterministic action tanh(mu(s)) of an actor, used for evaluation."""
    mean, _ = actor.apply_fn(actor.params, obs)
    return mean


def policy_action(state, obs):
    """The deterministic action tanh(mu(s)) of a learner state's actor."""
    return actor_action(state.actor, obs)
