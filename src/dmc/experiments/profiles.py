"""Run profiles: the budgets of every stage. ``demo`` minutes, ``cpu`` ≤ 30 min per DmC task on
2 cores, ``long`` the cpu stages with 300k learner steps, ``paper`` the paper's and official code's
budgets (for a GPU)."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import json
from dataclasses import dataclass, field

from dmc.agents.cvae import CVAE_LOSSES
from dmc.agents.iql import ACTOR_LOSSES, PRIOR_STATES, PRIORS, TD_NORMS
from dmc.agents.networks import LOG_STD_FORMS
from dmc.errors import DmcError


REWARD_SCALES = ("none", "iql")
SYNTHETIC_RULES = ("official", "fixed", "uniform")
MAX_SOURCE_SIZE = 100_000_000  # 1e8 rows of a robot's transitions are ~50 GB: beyond any machine's memory
MAX_STEPS = 100_000_000  # 1e8 learner steps are weeks of a GPU: a typo, not a budget
STAGES_PER = ("task", "run")
# the date of the profiles' current defaults (the second fidelity pass, docs/fidelity.md): a record
# made before it has no ``defaults`` in its budgets, and the report names its profile <name>-v2
DEFAULTS = "2026-12-22"
# budgets, sizes and counts: 0 or less is never meant (a 0-step run would report an untrained policy)
POSITIVE_INTS = ("target_episodes", "knn_k", "iql_steps", "eval_every", "eval_episodes", "cvae_steps", "cvae_hidden",
                 "classifier_steps", "contrastive_steps", "contrastive_dim", "ot_chunk", "dynamics_ensemble",
                 "dynamics_steps", "dynamics_hidden", "prior_samples")


@dataclass(frozen=True)
class RunProfile:
    name: str
    source_size: int | None = None  # transitions of a made source dataset (None: the D4RL size)
    target_episodes: int = 5
    knn_k: int = 5
    knn_exact: bool = False
    diffusion: str = "demo"  # a dmc.diffusion profile name
    diffusion_overrides: dict = field(default_factory=dict)
    iql_steps: int = 1_000_000
    eval_every: int = 5_000
    eval_episodes: int = 10
    # after training, the final and the best-evaluated policy again with this many episodes (0: not):
    # a 10-episode walker2d score has a standard error of several points, and the best of 30 such
    # evaluations is mostly the top of that noise. Evaluation only: not part of a run's identity
    final_eval_episodes: int = 0
    hidden: tuple[int, ...] = (256, 256)
    # the target-behaviour CVAE: SPOT's defaults (the paper: "the default config of SPOT"): 1e5 steps,
    # states normalised, mean squared error + 0.5 mean KL; "sum" / false are the earlier training
    cvae_steps: int = 100_000
    cvae_hidden: int = 750
    cvae_loss: str = "spot"
    cvae_state_norm: bool = True
    # an untrained prior (dmc-official) is initialised as the published PyTorch network is ("torch":
    # U(±1/sqrt(fan_in)) weights and biases) or with Flax's defaults ("flax", the earlier behaviour)
    untrained_prior_init: str = "torch"
    # the baselines' learned gap estimators (dmc.gap.estimators)
    estimator_hidden: tuple[int, ...] = (256, 256)  # DARA classifiers, IGDF encoders
    classifier_steps: int = 100_000  # DARA's two domain classifiers
    classifier_noise: float = 1.0  # std of the input noise while training them
    contrastive_steps: int = 7_000  # IGDF's encoder
    contrastive_dim: int = 64
    ot_chunk: int = 10_000  # OTDF: source rows per Sinkhorn problem
    dynamics_ensemble: int = 5  # BOSA's CVAE target-dynamics ensemble
    dynamics_steps: int = 10_000
    dynamics_hidden: int = 256
    # "none", or "iql": every reward the learner sees x 1000 / (max - min return of the complete
    # source and target episodes), IQL's recipe for locomotion (Kostrikov et al., appendix); the
    # paper does not say whether DmC rescales, so the default leaves rewards as the simulator gives them
    reward_scale: str = "none"
    # The learner's choices where the paper is silent: the defaults follow the authors' code
    # (docs/fidelity.md); the other values are the toolkit's earlier readings, kept to measure against.
    # "gaussian": -exp(beta A) log pi(a|s), the paper's IQL appendix | "mse": the official AWR-weighted MSE
    actor_loss: str = "gaussian"
    actor_log_std: str = "state"  # "state": a head clamped to [-20, 2] (Table tab:hyper) | "param": one vector
    prior_form: str = "official"  # "official" (10-latent dataset_prob at a policy sample) | "elbo" (1-sample at tanh mu)
    prior_samples: int = 10  # latents of the official prior
    td_norm: str = "split"  # "split" (Eq. 10's two expectations) | "joint" (official: one mean over the batch)
    prior_states: str = "all"  # "all" (Eq. 11: source ∪ target states) | "target" (where the CVAE was trained)
    drop_filtered: bool = True  # filtered source rows leave V, Q and pi (official) | only omega = 0 in Q
    # the share of each source batch drawn from the synthetic rows. "official": the official buffer's,
    # max(N, 1M) / (N + max(N, 1M)) for N real source rows (it generates max(N, 1M) and samples uniformly;
    # the paper fixes 1M): 0.5 for a 1M source, whatever number a profile generates. "fixed":
    # synthetic_fraction. "uniform": uniform over real ∪ synthetic rows (~9% at 100k samples for 1M real)
    synthetic_rule: str = "official"
    synthetic_fraction: float = 0.5
    # the score file, the synthetic set and the prior are made once per (source, target) pair and shared
    # by every seed ("task", as the official pipeline's one score file and one extra_transitions file per
    # task), or once per run seed ("run", the earlier behaviour)
    stages_per: str = "task"
    defaults: str = DEFAULTS
    # Eq. 11's lambda for every algorithm with a behaviour prior; -1 = each algorithm's own (dmc 0.1)
    prior_lambda: float = -1.0
    # normalise observations with the real source ∪ target statistics (CORL's IQL default); off until
    # the benchmark says otherwise. The exported policy's card carries the normaliser.
    obs_norm: bool = False
    # the learner's own knobs (``--set learner.expectile=0.8``): IQLConfig / BOSAConfig fields and the
    # batch sizes, see LEARNER_KNOBS; empty = the learner's defaults
    learner_overrides: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.reward_scale not in REWARD_SCALES:
            raise DmcError(f"profile field reward_scale: expected one of {', '.join(REWARD_SCALES)}, "
                           f"got {self.reward_scale!r}")
        for name, allowed in (("actor_loss", ACTOR_LOSSES), ("prior_form", PRIORS), ("td_norm", TD_NORMS),
                              ("prior_states", PRIOR_STATES), ("actor_log_std", LOG_STD_FORMS),
                              ("cvae_loss", CVAE_LOSSES), ("synthetic_rule", SYNTHETIC_RULES),
                              ("stages_per", STAGES_PER), ("untrained_prior_init", ("torch", "flax"))):
            if getattr(self, name) not in allowed:
                raise DmcError(f"profile field {name}: expected one of {', '.join(allowed)}, "
                               f"got {getattr(self, name)!r}")
        if not (self.prior_lambda == -1 or 0 <= self.prior_lambda < math.inf):
            raise DmcError(f"profile field prior_lambda: expected a value >= 0, or -1 for each algorithm's own, "
                           f"got {self.prior_lambda}")
        for name in POSITIVE_INTS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise DmcError(f"profile field {name} (--set {name}=N): expected an integer >= 1, got {v!r}")
        v = self.final_eval_episodes
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or v == 1:
            raise DmcError(f"profile field final_eval_episodes (--set final_eval_episodes=N): expected 0 (none) or "
                           f"an integer >= 2 (a standard error needs two episodes), got {v!r}")
        if self.source_size is not None and (not isinstance(self.source_size, int) or not 1 <= self.source_size
                                             <= MAX_SOURCE_SIZE):
            raise DmcError(f"profile field source_size (--set source_size=N): expected an integer in 1..{MAX_SOURCE_SIZE:,}"
                           f", got {self.source_size!r}")
        for name in ("iql_steps", "cvae_steps", "classifier_steps", "contrastive_steps", "dynamics_steps"):
            if getattr(self, name) > MAX_STEPS:
                raise DmcError(f"profile field {name} (--set {name}=N): expected at most {MAX_STEPS:,} steps, "
                               f"got {getattr(self, name)!r}")
        for name in ("hidden", "estimator_hidden"):
            v = getattr(self, name)
            if not v or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in v):
                raise DmcError(f"profile field {name} (--set {name}=256,256): expected one or more layer widths "
                               f">= 1, got {v!r}")
        if self.iql_steps % self.eval_every:
            raise DmcError(f"profile fields iql_steps and eval_every: iql_steps ({self.iql_steps}) must be a "
                           f"multiple of eval_every ({self.eval_every})")
        if not self.classifier_noise >= 0:
            raise DmcError(f"profile field classifier_noise: expected a value >= 0, got {self.classifier_noise}")
        from dmc.diffusion.profiles import get_profile

        get_profile(self.diffusion, **self.diffusion_overrides)  # its own checks, naming the field
        for key, value in self.learner_overrides.items():
            check_learner_knob(key, value)
        if not (self.synthetic_fraction == -1 or 0.0 <= self.synthetic_fraction <= 1.0):
            raise DmcError(f"profile field synthetic_fraction: expected a share in [0, 1] or -1 (uniform over "
                           f"real and synthetic rows), got {self.synthetic_fraction}")
        if not isinstance(self.cvae_state_norm, bool):
            raise DmcError(f"profile field cvae_state_norm: expected true or false, got {self.cvae_state_norm!r}")

    def learner_settings(self, lam: float) -> dict:
        """What this profile sets in the learners' configs (``SET_BY_PROFILE``; each learner takes the
        fields it has), with ``lam`` as Eq. 11's lambda: the algorithm's, or this profile's ``prior_lambda``."""
        return {**{f: getattr(self, own) for f, own in SET_BY_PROFILE.items()}, "cvae_lambda": lam, "policy_lambda": lam}

    def stage_seed(self, seed: int) -> int:
        """The seed of the cached stages (scores, diffusion, prior): 0 for every run seed when they are
        made once per task (``stages_per="task"``), the run's own seed otherwise."""
        return 0 if self.stages_per == "task" else seed

    def learner_knobs(self) -> dict:
        """``learner.`` overrides for the learner's config (batch sizes go to the train loop instead)."""
        return {k: v for k, v in self.learner_overrides.items() if k not in BATCH_KNOBS}

    def batch_sizes(self) -> dict:
        """``TrainConfig``'s batch_source / batch_target: the defaults unless ``learner.`` sets them."""
        from dmc.train import TrainConfig

        return {k: self.learner_overrides.get(k, getattr(TrainConfig, k)) for k in BATCH_KNOBS}

    def synthetic_share(self, n_real: int | None = None) -> float | None:
        """``TrainConfig.synthetic_fraction`` for a source of ``n_real`` real rows: None for uniform over all
        rows (``synthetic_rule="uniform"``, or the older ``synthetic_fraction=-1``)."""
        if self.synthetic_rule == "uniform" or (self.synthetic_rule == "fixed" and self.synthetic_fraction == -1):
            return None
        if self.synthetic_rule == "fixed" or n_real is None:
            return float(self.synthetic_fraction)
        generated = max(n_real, OFFICIAL_SYNTHETIC)  # the official count, the paper's 1M
        return generated / (n_real + generated)

    def budgets(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "name"}

    def identity(self) -> dict:
        """The budgets that make the run: all but the evaluation-only fields, which a resumed run may
        change (``run.json`` keeps these, so a run folder resumes under another final evaluation)."""
        return {k: v for k, v in self.budgets().items() if k not in EVAL_ONLY}


# fields that change what is measured after training, not the training: not in a run's identity,
# nor in the profile name's tag (a cpu run with 200 final episodes is still a cpu run)
EVAL_ONLY = ("final_eval_episodes",)


BATCH_KNOBS = ("batch_source", "batch_target")
OFFICIAL_SYNTHETIC = 1_000_000  # the paper's and the official driver's number of generated samples
# learner config field -> the profile field that sets it (``learner_settings``): one place per knob, so
# learner.<these> points at the profile field
SET_BY_PROFILE = {"hidden": "hidden", "steps": "iql_steps", "cvae_lambda": "prior_lambda",
                  "policy_lambda": "prior_lambda", "actor_loss": "actor_loss", "actor_log_std": "actor_log_std", "prior": "prior_form",
                  "prior_samples": "prior_samples", "td_norm": "td_norm", "prior_states": "prior_states"}


def learner_knobs() -> dict[str, tuple]:
    """``learner.`` keys -> (default, annotation, configs that have it): the fields of every learner's
    config (``dmc.agents.learners.LEARNERS``) but those the profile sets, each addon's as
    ``<addon>_<field>`` (SRPO's discriminator: ``srpo_coef``), and the batch sizes."""
    from dmc.agents.learners import LEARNERS
    from dmc.overrides import field_types
    from dmc.train import TrainConfig

    def add(cls, prefix: str = "", names=None) -> None:
        types = field_types(cls)
        for f in dataclasses.fields(cls):
            key = prefix + f.name
            if (names is None or f.name in names) and (prefix or key not in SET_BY_PROFILE):
                d, a, have = out.get(key, (getattr(cls, f.name), types[f.name], ()))
                out[key] = (d, a, have + (cls.__name__,))

    out: dict[str, tuple] = {}
    for cls in dict.fromkeys(row.config for row in LEARNERS.values()):
        add(cls)
    for addon in dict.fromkeys(row.addon for row in LEARNERS.values() if row.addon is not None):
        add(addon.config, addon.prefix)
    add(TrainConfig, names=BATCH_KNOBS)
    return out


def check_learner_knob(key: str, value, item: str | None = None) -> None:
    """Refuse a ``learner.`` key that is unknown or set by a profile field, or a value out of range."""
    from dmc.overrides import unknown_key

    knobs = learner_knobs()
    if key in SET_BY_PROFILE:
        raise DmcError(f"learner.{key} is set by the profile field {SET_BY_PROFILE[key]}: "
                       f"use --set {SET_BY_PROFILE[key]}=VALUE")
    if key not in knobs:
        raise unknown_key(item or f"learner.{key}", key, knobs, "learner.FIELD")
    default = knobs[key][0]
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise DmcError(f"learner.{key}: expected a finite number, got {value!r}")
        if key in BATCH_KNOBS and (not isinstance(value, int) or value < 1):
            raise DmcError(f"learner.{key}: expected an integer >= 1, got {value!r}")
        if key in ("lr", "srpo_lr", "adv_clip", "srpo_max_ratio") and not value > 0:
            raise DmcError(f"learner.{key}: expected a value > 0, got {value!r}")
        if key == "polyak" and not 0 < value <= 1:
            raise DmcError(f"learner.{key}: expected a value in (0, 1], got {value!r}")
        # beta = 0 makes every AWR weight exp(0 A) = 1: behaviour cloning of the batch, a reference users ask for
        if key == "beta" and not value >= 0:
            raise DmcError(f"learner.{key}: expected a value >= 0 (0 = behaviour cloning), got {value!r}")
        if key == "actor_source_weight" and not value >= 0:
            raise DmcError(f"learner.{key}: expected a weight >= 0, got {value!r}")
        if key in ("expectile", "gamma") and not 0 < value < 1:
            raise DmcError(f"learner.{key}: expected a value in (0, 1), got {value!r}")


PROFILES = {
    # demo: 15k learner steps. At 15k hopper-gravity-m-m shows the cpu benchmark's ordering at the last
    # evaluation (IQL falls to ~1, DmC and iql-target stay ~22); at 6k all three sat at 11-23 (seed 0,
    # published target). The three algorithms' training: 565 s on one AMD EPYC core (README, "make demo").
    "demo": RunProfile("demo", source_size=100_000, diffusion="demo",
                       diffusion_overrides={"train_steps": 2000, "num_samples": 20_000},
                       iql_steps=15_000, eval_every=3_000, eval_episodes=5, cvae_steps=1_000, cvae_hidden=256,
                       classifier_steps=2_000, contrastive_steps=1_000, ot_chunk=5_000, dynamics_ensemble=3,
                       dynamics_steps=1_000),
    # cpu: sized from per-step rates measured on the 2-core machines (BENCHMARKS.md): diffusion W 512 with
    # 100k Heun-32 samples, CVAE 10k steps (~2 min), 60k DmC steps (~11 min), k-NN (~1 min). The denoiser
    # trains 30k steps: at 10k its guided samples' one-step error was 1.9x that at 30k (hopper-gravity-m-m,
    # results/diffusion-gap/, docs/protocol.md's amendment of 2026-12-22). The official prior's 10 latents
    # cost 3.4x a 1-latent step on a core (bench/bench_learner_variants.py), so cpu takes 1.
    "cpu": RunProfile("cpu", diffusion="cpu", diffusion_overrides={"train_steps": 30_000, "num_samples": 100_000},
                      iql_steps=60_000, eval_every=5_000, eval_episodes=10, prior_samples=1,
                      cvae_steps=10_000, classifier_steps=20_000, dynamics_steps=5_000, final_eval_episodes=100),
    # long: the cpu profile's stages (so its cached scores, diffusion samples and prior are reused)
    # with 300k learner steps, evaluated every 10k: about 1.5 h of training per DmC run on a core
    "long": RunProfile("long", diffusion="cpu", diffusion_overrides={"train_steps": 30_000, "num_samples": 100_000},
                       iql_steps=300_000, eval_every=10_000, eval_episodes=10, prior_samples=1,
                       cvae_steps=10_000, classifier_steps=20_000, dynamics_steps=5_000, final_eval_episodes=100),
    "paper": RunProfile("paper", diffusion="paper", iql_steps=1_000_000, eval_every=5_000, eval_episodes=10,
                        final_eval_episodes=100),
}


def get_run_profile(name: "str | RunProfile", **overrides) -> RunProfile:
    """A profile by name, with fields overridden. Overrides that change a budget also rename it
    ``<name>+<6 hex digits of the changes>``: run folders, published records and report tables are
    keyed by the profile's name, so runs under other budgets never overwrite or average into its own."""
    if isinstance(name, RunProfile):
        p = name
    elif name in PROFILES:
        p = PROFILES[name]
    else:
        raise DmcError(f"unknown profile {name!r}; expected one of {', '.join(PROFILES)}")
    bad = sorted(set(overrides) - {f.name for f in dataclasses.fields(RunProfile)})
    if bad:
        raise DmcError(f"unknown profile field(s) {', '.join(bad)}")
    changed = {k: v for k, v in sorted(overrides.items())
               if k != "name" and k not in EVAL_ONLY and getattr(p, k) != v}
    out = dataclasses.replace(p, **overrides)
    if changed:
        tag = hashlib.sha256(json.dumps(changed, sort_keys=True, default=list).encode()).hexdigest()[:6]
        out = dataclasses.replace(out, name=f"{p.name}+{tag}")
    return out


def parse_run_overrides(items: list[str] | None, base: str = "demo") -> dict:
    """``--set`` items -> RunProfile overrides: ``FIELD=V`` a profile field, ``diffusion.FIELD=V`` a
    diffusion-profile field, ``learner.FIELD=V`` a learner knob (``learner_knobs``). Values take
    their field's type (``dmc.overrides.parse_value``); an unknown key is one error naming its
    nearest neighbours."""
    from dmc.diffusion.profiles import parse_overrides
    from dmc.overrides import field_types, parse_value, split_item, unknown_key

    types = field_types(RunProfile)
    fields = set(types) - {"name", "diffusion_overrides", "learner_overrides"}
    out: dict = {}
    diffusion, learner = [], {}
    for item in items or []:
        key, val, has_value = split_item(item)
        if key.startswith("diffusion."):
            diffusion.append(item)
            continue
        if key.startswith("learner."):
            name = key.split(".", 1)[1]
            knobs = learner_knobs()
            if name not in knobs or name in SET_BY_PROFILE:
                check_learner_knob(name, None, item)  # raises: unknown, or set by a profile field
            if not has_value:
                raise DmcError(f"--set {item!r}: expected learner.{name}=VALUE")
            learner[name] = parse_value(item, key, val, knobs[name][0], knobs[name][1])
            check_learner_knob(name, learner[name])
            continue
        if not has_value or key not in fields:
            raise unknown_key(item, key, sorted(fields) + ["diffusion.FIELD", "learner.FIELD"])
        default = getattr(PROFILES["demo"], key)  # the demo profile sets every field, so it fixes the types
        out[key] = parse_value(item, key, val, default, types[key])
    if diffusion:
        out["diffusion_overrides"] = {**get_run_profile(base).diffusion_overrides, **parse_overrides(diffusion, prefix="diffusion.")}
    if learner:
        out["learner_overrides"] = {**get_run_profile(base).learner_overrides, **learner}
    return out
