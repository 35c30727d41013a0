"""Algorithms as (gap estimator, diffusion or not, source-sample treatment, learner, policy prior).

Every algorithm runs the same pipeline, the same loop, data, evaluation and reporting; only these
fields differ. The baselines are the paper's (IQL, DARA, BOSA, SRPO, IGDF, OTDF; hyperparameters
from its Table tab:hyper), the ablations DmC's (Sec. 6.2 and the appendix). docs/baselines.md says
how each follows the paper and the official code.
"""

from __future__ import annotations

from dataclasses import dataclass

from dmc.agents.treatments import Treatment
from dmc.errors import DmcError


@dataclass(frozen=True)
class Algo:
    name: str
    estimator: str | None  # a dmc.gap.estimators name, or None (no scores: every source sample has w = 1)
    diffusion: bool  # upsample with guided diffusion (stage 2)
    treatment: Treatment
    cvae_lambda: float  # lambda of Eq. 11 (lambda_pi for BOSA); 0 disables the behaviour prior
    guidance: float | None = None  # None: the diffusion profile's default (1.2); 0: unconditional
    description: str = ""
    learner: str = "iql"  # "iql" | "srpo" | "bosa" (dmc.agents.learners)
    diffusion_data: str = "source"  # what the diffusion model learns and upsamples: "source" | "target"
    cvae_lambda_kinematic: float | None = None  # a different lambda under the kinematic shift (OTDF)
    prior_data: str = "target"  # the behaviour CVAE models "target" (Eq. 11) or "mix" = source ∪ target (BOSA)
    use_source: bool = True  # False: the learner never sees the source data (the target-only reference)
    # the scores the diffusion model is trained on, if not the estimator's own (dmc-official)
    diffusion_estimator: str | None = None
    prior_trained: bool = True  # False: the behaviour CVAE keeps its random initialisation (dmc-official)
    learner_fixed: tuple[tuple[str, float], ...] = ()  # learner. knobs the algorithm is defined by (bc-target: beta 0)
    # profile fields the algorithm is defined by (dmc-official: the official joint TD mean, 10 prior latents)
    profile_fixed: tuple[tuple[str, object], ...] = ()
    cvae_steps_max: int | None = None  # a cap on the prior's training steps (OTDF's table: 1e4)
    display: str = ""  # the name in reports and figures (default: ``name``)
    paper_column: int | None = None  # its column in the paper's Table 1 (reports keep that order)

    def __post_init__(self):
        if self.diffusion_data not in ("source", "target") or self.prior_data not in PRIOR_DATA:
            raise DmcError(f"algorithm {self.name}: diffusion_data is 'source' or 'target' (got {self.diffusion_data!r}), "
                           f"prior_data one of {', '.join(PRIOR_DATA)} (got {self.prior_data!r})")

    @property
    def label(self) -> str:
        return self.display or self.name

    # what the pipeline's stages take from the row, so that it runs every algorithm the same way
    @property
    def learner_source(self) -> str:
        """The dataset the source half of every batch is drawn from ("target": a target-only algorithm)."""
        return "source" if self.use_source else "target"

    @property
    def upsampled(self) -> str | None:
        """The dataset the diffusion model learns and whose half of every batch its samples join; None: no stage 2."""
        return self.diffusion_data if self.diffusion else None

    @property
    def model_estimator(self) -> str | None:
        """The estimator whose scores the diffusion model of the source learns: its own, or ``diffusion_estimator``."""
        return self.diffusion_estimator or self.estimator

    @property
    def prior_sets(self) -> tuple[str, ...]:
        """The datasets the behaviour CVAE models, joined in this order."""
        return PRIOR_DATA[self.prior_data]

    def lambda_for(self, shift: str, profile_lambda: float = -1.0) -> float:
        """The policy-prior coefficient for a task with this shift; ``profile_lambda`` (the profile's
        ``prior_lambda``, -1 = each algorithm's own) replaces it where the algorithm has a prior."""
        lam = self.cvae_lambda
        if shift == "kinematic" and self.cvae_lambda_kinematic is not None:
            lam = self.cvae_lambda_kinematic
        return float(profile_lambda) if profile_lambda != -1 and lam > 0 else lam

    def profile(self, p):
        """``p`` with the algorithm's fixed profile fields (the profile keeps its name: these define the
        algorithm, as ``learner_fixed`` does). A profile whose own override sets one of them to another
        value is refused: it would be another algorithm."""
        import dataclasses

        from dmc.experiments.profiles import PROFILES

        if not self.profile_fixed:
            return p
        base = PROFILES.get(p.name.split("+")[0])
        for key, value in self.profile_fixed:
            have = getattr(p, key)
            if base is not None and have != getattr(base, key) and have != value:
                raise DmcError(f"--algo {self.name} fixes {key}={value}; got {key}={have!r} "
                               f"(drop that --set, or use an algorithm that lets it vary)")
        return dataclasses.replace(p, **dict(self.profile_fixed))

    def knobs(self, profile_knobs: dict) -> dict:
        """The learner's knobs: the profile's ``learner.`` overrides and the algorithm's fixed ones; a
        profile that sets one of those to another value is refused (it would be another algorithm)."""
        out = dict(profile_knobs)
        for key, value in self.learner_fixed:
            if key in out and out[key] != value:
                raise DmcError(f"--algo {self.name} fixes learner.{key}={value:g}; got learner.{key}={out[key]!r} "
                               f"(drop that --set, or use an algorithm that lets it vary)")
            out[key] = value
        return out


# what the behaviour CVAE models: the target data (Eq. 11), or BOSA's D_mix = source ∪ target
PRIOR_DATA = {"target": ("target",), "mix": ("source", "target")}

_DMC = Treatment("dmc", xi=0.5)
# what dmc-robust sets beyond dmc-upsample-target's fields: the pre-2026-12-22 defaults it was chosen under
ROBUST_SWITCHES = (("actor_loss", "mse"), ("actor_log_std", "param"), ("cvae_loss", "sum"),
                   ("cvae_state_norm", False), ("synthetic_rule", "fixed"), ("synthetic_fraction", 0.5))

ALGOS = {
    # DmC and the paper's baselines
    "dmc": Algo("dmc", "knn", True, _DMC, 0.1,
                display="DmC", paper_column=6,
                description="DmC: k-NN scores, guided diffusion, weighted+filtered source TD, CVAE prior"),
    "iql": Algo("iql", None, False, Treatment("uniform"), 0.0,
                display="IQL", paper_column=0,
                description="IQL on source ∪ target (the paper's IQL row)"),
    "dara": Algo("dara", "classifier", False, Treatment("dara", alpha=0.1, clip=10.0), 0.0,
                 display="DARA", paper_column=1,
                 description="DARA: domain-classifier reward penalty r - 0.1 clip(Delta_r, ±10), IQL"),
    "bosa": Algo("bosa", "dynamics", False, Treatment("bosa"), 0.1, learner="bosa", prior_data="mix",
                 display="BOSA", paper_column=2,
                 description="BOSA: TD only where the target-dynamics CVAE ensemble supports s', value penalty "
                             "0.1 E_src[Q], SPOT-style supported policy (lambda_pi 0.1)"),
    "srpo": Algo("srpo", None, False, Treatment("uniform"), 0.0, learner="srpo",
                 display="SRPO", paper_column=3,
                 description="SRPO: source rewards + 0.1 D(s)/(1-D(s)), D trained on top-50%-V states, IQL"),
    "igdf": Algo("igdf", "contrastive", False, Treatment("igdf", xi=0.25, alpha=1.0), 0.0,
                 display="IGDF", paper_column=4,
                 description="IGDF: contrastive score h, keep the top 75% of each source batch, TD weight 1.0 h"),
    "otdf": Algo("otdf", "transport", False, Treatment("otdf", xi=0.2), 0.5, cvae_lambda_kinematic=0.1,
                 cvae_steps_max=10_000,
                 display="OTDF", paper_column=5,
                 description="OTDF: OT deviation d (cosine Sinkhorn), keep the top 80%, TD weight exp(d), "
                             "CVAE prior 0.5 (gravity) / 0.1 (kinematic)"),
    # a reference outside the paper: what the target data alone is worth
    "iql-target": Algo("iql-target", None, False, Treatment("uniform"), 0.0, use_source=False,
                       description="IQL on the target data alone (no source data): does the source help at all?"),
    # beta = 0: every AWR weight is 1, so the actor clones the target's actions (Q and V still train)
    "bc-target": Algo("bc-target", None, False, Treatment("uniform"), 0.0, use_source=False,
                      learner_fixed=(("beta", 0.0),),
                      description="behaviour cloning of the target data alone (iql-target with beta = 0)"),
    # DmC's ablations
    "dmc-k": Algo("dmc-k", "knn", False, _DMC, 0.1,
                  description="DmC with the k-NN score only, no diffusion (the paper's DmC-K and 'w/o diffusion')"),
    "dmc-upsample-target": Algo("dmc-upsample-target", "knn", True, _DMC, 0.1, guidance=0.0, diffusion_data="target",
                                description="DmC-K plus an (unconditional) diffusion model trained on the target "
                                            "data; its samples join the target set ('upsample target')"),
    "dmc-no-guidance": Algo("dmc-no-guidance", "knn", True, _DMC, 0.1, guidance=0.0,
                            description="DmC with unconditional diffusion samples of the source ('w/o guidance')"),
    "dmc-classifier": Algo("dmc-classifier", "classifier-score", True, _DMC, 0.1,
                           description="DmC with DARA's classifier penalty mapped to (0, 1] instead of the k-NN score"),
    # what the published DmC code effectively runs (docs/fidelity.md): raw-feature squared-L2 k-NN
    # scores, the diffusion model's condition dropped (unconditional samples, labelled with the
    # chi-percentile of the scores), a CVAE prior that is never trained
    "dmc-official": Algo("dmc-official", "knn-raw", True, _DMC, 0.1, guidance=0.0, diffusion_estimator="knn",
                         prior_trained=False, profile_fixed=(("td_norm", "joint"), ("prior_samples", 10),
                                                             ("actor_loss", "mse")),
                         description="DmC as the published code runs it: raw squared-L2 k-NN, unconditional "
                                     "diffusion samples with percentile labels, untrained CVAE prior"),
    # the protocol's robust DmC (docs/protocol.md): the DmC variant with the highest mean over the four
    # development tasks of the mean of the last five evaluations, chosen from the records that existed on
    # 2026-12-22 (dmc-upsample-target, 23.3) and frozen with the learner settings those records were made
    # with: the MSE actor with a state-independent log-std, the CVAE's summed loss on raw states for at
    # most 1e4 steps, a fixed synthetic share of 0.5
    "dmc-robust": Algo("dmc-robust", "knn", True, _DMC, 0.1, guidance=0.0, diffusion_data="target",
                       cvae_steps_max=10_000,
                       profile_fixed=ROBUST_SWITCHES,
                       description="the protocol's robust DmC: dmc-upsample-target as measured before 2026-12-22 "
                                   "(MSE actor, state-independent log-std, the earlier CVAE training)"),
    "dmc-no-q-weight": Algo("dmc-no-q-weight", "knn", True, Treatment("dmc-filter", xi=0.5), 0.1,
                            description="DmC filtering the source TD without weighting it, omega = 1(w >= w_xi)"),
}

ALIASES = {"dmc-no-diffusion": "dmc-k"}


def get_algo(name: str) -> Algo:
    try:
        return ALGOS[ALIASES.get(name, name)]
    except KeyError:
        known = ", ".join([*ALGOS, *ALIASES])
        raise DmcError(f"unknown algorithm {name!r}; expected one of {known}") from None
