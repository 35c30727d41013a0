"""BOSA (Liu et al. 2024): supported value optimisation and supported policy optimisation.

Its own learner (TD3/SPOT-style, not IQL), with IQL's update signature so the shared loop runs it.

  Q:  E_mix[delta(Q) 1(P_hat_tar(s'|s,a) > eps')] + value_weight E_src[Q(s, a)]     (the appendix's BOSA L_mix)
      delta = (Q(s,a) - r - gamma min Q_target(s', pi(s')))^2; the indicator is the TD weight omega
      that ``Treatment("bosa")`` sets from the target-dynamics scores (``dmc.gap.dynamics``); target
      rows are kept with weight 1. The source and target halves are averaged as in Eq. 10.
  pi: SPOT's supported policy optimisation, -Q(s, pi(s)) / mean|Q| - lambda_pi log pi_hat_b(pi(s)|s)
      on source ∪ target, with the behaviour CVAE pi_hat_b trained on D_mix (lambda_pi 0.1).

The policy is the actor's deterministic action tanh(mu(s)) (the same actor network as IQL's, whose
log-std is unused here), so evaluation is shared too.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState

from dmc.agents.cvae import CVAE, elbo
from dmc.agents.iql import prior_params, td_loss
from dmc.agents.networks import GaussianActor, TwinQ
from dmc.agents.state import BOSAState


@dataclass(frozen=True)
class BOSAConfig:
    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    gamma: float = 0.99
    polyak: float = 0.005
    value_weight: float = 0.1  # weight of E_src[Q(s, a)]
    policy_lambda: float = 0.1  # lambda_pi of the behaviour-support term
    actor_log_std: str = "state"  # the actor's log-std: a clamped head (Table tab:hyper) | "param"


def init_bosa(key, obs_dim: int, action_dim: int, cfg: BOSAConfig = BOSAConfig(), prior=None) -> BOSAState:
    k_q, k_a, key = jax.random.split(key, 3)
    o, a = jnp.zeros((1, obs_dim)), jnp.zeros((1, action_dim))
    q_net, actor = TwinQ(cfg.hidden), GaussianActor(action_dim, cfg.hidden, cfg.actor_log_std)
    q_params, a_params = q_net.init(k_q, o, a), actor.init(k_a, o)
    return BOSAState(
        key=key, step=jnp.zeros((), jnp.int32),
        actor=TrainState.create(apply_fn=actor.apply, params=a_params, tx=optax.adam(cfg.lr)), actor_target=a_params,
        q=TrainState.create(apply_fn=q_net.apply, params=q_params, tx=optax.adam(cfg.lr)), q_target=q_params,
        prior=prior)  # the behaviour CVAE, as in init_iql


def bosa_q_loss(q_pred, target, omega_src, n_src: int, value_weight: float):
    """L_mix: the support-filtered TD loss (Eq. 10's form) plus value_weight E_src[Q] per head."""
    return td_loss(q_pred, target, omega_src, n_src) + value_weight * q_pred[:, :n_src].mean(1).sum()


def make_bosa_update(cfg: BOSAConfig, cvae_model: CVAE | None = None, cvae_beta: float = 0.5):
    use_prior = cvae_model is not None and cfg.policy_lambda > 0

    def update(state, src, tar):
        cvae_params = prior_params(state, use_prior)
        n_src = src["obs"].shape[0]
        cat = {k: jnp.concatenate([src[k], tar[k]]) for k in ("obs", "act", "rew", "nxt", "done")}
        key, k_prior = jax.random.split(state.key)
        q_state, actor = state.q, state.actor

        nxt_act = actor.apply_fn(state.actor_target, cat["nxt"])[0]
        q_next = q_state.apply_fn(state.q_target, cat["nxt"], nxt_act).min(0)
        target = jax.lax.stop_gradient(cat["rew"] + cfg.gamma * (1.0 - cat["done"]) * q_next)

        def q_loss_fn(p):
            return bosa_q_loss(q_state.apply_fn(p, cat["obs"], cat["act"]), target, src["omega"], n_src,
                               cfg.value_weight)

        q_loss, g = jax.value_and_grad(q_loss_fn)(q_state.params)
        q_state = q_state.apply_gradients(grads=g)

        def actor_loss_fn(p):
            pi = actor.apply_fn(p, cat["obs"])[0]
            q = q_state.apply_fn(q_state.params, cat["obs"], pi)[0]
            q_term = -q.mean() / jax.lax.stop_gradient(jnp.abs(q).mean() + 1e-6)
            if not use_prior:
                return q_term, jnp.zeros(())
            log_b = elbo(cvae_model, cvae_params, cat["obs"], pi, k_prior, cvae_beta).mean()
            return q_term - cfg.policy_lambda * log_b, log_b

        (a_loss, log_b), g = jax.value_and_grad(actor_loss_fn, has_aux=True)(actor.params)
        actor = actor.apply_gradients(grads=g)

        new = state.replace(q=q_state, actor=actor, key=key, step=state.step + 1,
                            q_target=optax.incremental_update(q_state.params, state.q_target, cfg.polyak),
                            actor_target=optax.incremental_update(actor.params, state.actor_target, cfg.polyak))
        metrics = {"q_loss": q_loss, "actor_loss": a_loss, "prior_log_lik": log_b,
                   "q_next_mean": q_next.mean(), "omega_mean": src["omega"].mean(),
                   "omega_kept": (src["omega"] > 0).mean()}
        return new, metrics

    return update
