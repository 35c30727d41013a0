"""``run(task, algo, profile, seed)``: every stage of one experiment, each cached by content.

  1. datasets   made with the behaviour policies if missing, or given as files
  2. scores     the algorithm's gap estimator on (source, target)            -> cache
  3. diffusion  guided EDM trained on (source, scores), synthetic samples     -> cache
  4. prior      the target-behaviour CVAE, pre-trained on the target data      -> cache
  5. train      IQL with the algorithm's source-sample treatment, evaluated in the target
                simulator; resumable; written under runs/<name>/
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import jax
import numpy as np
from flax import serialization

from dmc import __version__
from dmc.agents import CVAE, CVAEConfig, train_cvae
from dmc.agents.iql import iql_reward_scale
from dmc.agents.learners import ResolvedLearner, resolve_learner
from dmc.agents.state import LearnerState
from dmc.agents.treatments import DROPPABLE, Treatment
from dmc import checkpoint, compile_cache
from dmc.data import Transitions, check_for_domain, concatenate, load, write_hdf5
from dmc.data.load import dataset_location, dataset_sha256
from dmc.data.obs_norm import ObsNormalizer
from dmc.errors import DmcError
from dmc.experiments.algos import Algo, get_algo
from dmc.experiments.cache import cached_stage
from dmc.experiments.profiles import RunProfile, get_run_profile, parse_run_overrides
from dmc.experiments.runfolder import run_folder
from dmc.experiments.tasks import DataTask, Task, data_task, parse_task
from dmc.names import check_name
from dmc.paths import atomic_path, file_sha256, remove_stale_temps, write_npy_atomic, write_text_atomic
from dmc.stamp import stamp
from dmc.train import TrainConfig, TrainResult, train_offline, train_offline_seeds


def _say(quiet: bool, msg: str) -> None:
    if not quiet:
        print(msg, flush=True)


def dataset_path(domain: str, quality: str, profile: RunProfile, seed: int, role: str,
                 quiet: bool = True) -> tuple[Path, str]:
    """Make (or reuse) the dataset of ``quality`` in ``domain`` with the bundled behaviour policies;
    return its path and sha256.

    A made file's sha256 is kept beside it (``NAME.sha256``); a file that no longer has it is made again."""
    from dmc.behavior.make import default_path, make_dataset

    size = profile.source_size if role == "source" else None
    episodes = profile.target_episodes if role == "target" else None
    path = default_path(domain, quality, seed, size, episodes)
    sidecar = path.with_name(path.name + ".sha256")
    if path.exists():
        digest = file_sha256(path)
        if not sidecar.exists():  # made by `dmc data make` into the cache, which keeps no sha256: adopt it
            write_text_atomic(sidecar, digest)
        elif sidecar.read_text().strip() != digest:
            print(f"[datasets] {path} changed since it was made (sha256 mismatch); making it again",
                  file=sys.stderr, flush=True)
            path.unlink()
    if not path.exists():
        make_dataset(domain, quality, size=size, episodes=episodes, seed=seed, out=path,
                     progress=not quiet and sys.stderr.isatty())  # a bar for a person, not for a log
        digest = file_sha256(path)
        write_text_atomic(sidecar, digest)
    return path, digest


def _stage_scores(estimator: str | None, source, target, hashes, profile, quiet, seed=0) -> tuple[np.ndarray, str]:
    """The gap estimator's scores of every source row (all ones without an estimator), cached."""
    from dmc.gap.estimators import estimate, estimator_config

    if estimator is None:
        return np.ones(len(source), np.float32), "ones"
    config = estimator_config(estimator, profile, seed)

    def compute(folder: Path) -> dict:
        partial = folder / "partial"  # a stopped OT stage's solved chunks; the next run resumes from them
        remove_stale_temps(partial)  # the stage's lock is held: these are a killed writer's
        w = estimate(estimator, source, target, profile, seed, work_dir=partial).values
        write_npy_atomic(folder / "scores.npy", w)
        shutil.rmtree(partial, ignore_errors=True)
        return {"n": len(w), "mean": float(w.mean())}

    folder, _, hit = cached_stage("scores", config, {"source": hashes["source"], "target": hashes["target"]}, compute)
    _say(quiet, f"[scores] {'cached' if hit else 'computed'}: {folder}")
    return np.load(folder / "scores.npy", allow_pickle=False), file_sha256(folder / "scores.npy")


CVAE_FORMAT = "dmc-cvae/1"
MODEL_FILE = "diffusion_model.msgpack"  # the trained model of a diffusion stage, for DiffusionModel.load


def _stage_diffusion(algo, source, scores, hashes, profile, seed, quiet,
                     data: str = "source") -> tuple[Transitions, np.ndarray]:
    """Train on and sample ``source`` (the source data, or the target data when ``data`` is "target").

    The stage folder keeps the trained model as ``diffusion_model.msgpack`` (``DiffusionModel.load``
    reads it), so a user can draw more samples later without training again."""
    from dmc.diffusion import fit, generate

    config = {"profile": profile.diffusion, "overrides": profile.diffusion_overrides, "seed": seed,
              "guidance": algo.guidance}
    if data != "source":
        config["data"] = data

    inputs = {"source": hashes["source"], "scores": hashes["scores"]} if data == "source" else {data: hashes[data]}

    def compute(folder: Path) -> dict:
        ckpt = folder / "model.msgpack"
        _reuse_model(config, inputs, ckpt)

        def fit_and_sample():  # train_and_generate, keeping the model
            overrides = dict(profile.diffusion_overrides)
            n = overrides.pop("num_samples", None)
            model = fit(source, scores, profile.diffusion, seed=seed, checkpoint=ckpt, quiet=quiet, **overrides)
            model.save(folder / MODEL_FILE)
            return generate(model, scores, n=n, guidance=algo.guidance, seed=seed, quiet=quiet)

        try:
            synth, y = fit_and_sample()
        except DmcError as e:  # a damaged partial checkpoint of a killed run: train from scratch
            if not (ckpt.exists() and str(e).startswith(str(ckpt))):
                raise
            print(f"[diffusion] {e}; training from scratch", file=sys.stderr, flush=True)
            ckpt.unlink()
            synth, y = fit_and_sample()
        write_hdf5(synth, folder / "synthetic.hdf5")
        write_npy_atomic(folder / "synthetic_scores.npy", np.asarray(y, np.float32))
        return {"n": len(synth)}

    folder, _, hit = cached_stage("diffusion", config, inputs, compute)
    _say(quiet, f"[diffusion] {'cached' if hit else 'trained'}: {folder}"
         + (f" (model: {folder / MODEL_FILE})" if (folder / MODEL_FILE).exists() else ""))
    return load(folder / "synthetic.hdf5"), np.load(folder / "synthetic_scores.npy", allow_pickle=False)


def _reuse_model(config: dict, inputs: dict, dest: Path) -> None:
    """Copy the trained model of a finished diffusion stage that differs from this one only in its
    guidance into ``dest``: the classifier-free model is the same for every guidance (it is trained
    with the condition dropped at random), so guided and unguided samples share one training run.
    ``fit`` then resumes from the finished checkpoint and trains no further step."""
    import shutil

    from dmc.experiments.cache import stage_folder

    if dest.exists():
        return
    for guidance in (None, 0.0):
        if guidance == config.get("guidance"):
            continue
        other = stage_folder("diffusion", {**config, "guidance": guidance}, inputs)
        if (other / "stage.json").exists() and (other / "model.msgpack").exists():
            with atomic_path(dest) as tmp:
                shutil.copyfile(other / "model.msgpack", tmp)
            return


def _stage_prior(data, data_hash: str, profile, seed, quiet, trained: bool = True, max_steps: int | None = None):
    """The behaviour CVAE of ``data`` (whose hash is ``data_hash``): pre-trained (cached, with the profile's
    stage seed), or the untrained network of ``dmc-official``, initialised with the run's own ``seed`` as
    ``profile.untrained_prior_init`` says. ``max_steps`` caps the training steps (OTDF's table: 1e4)."""
    steps = profile.cvae_steps if max_steps is None else min(profile.cvae_steps, max_steps)
    cfg = CVAEConfig(hidden=profile.cvae_hidden, steps=steps, loss=profile.cvae_loss,
                     state_norm=profile.cvae_state_norm)
    model = CVAE(data.action_dim, cfg.hidden)

    def init(key):
        return model.init(key, np.zeros((1, data.obs_dim), np.float32),
                          np.zeros((1, data.action_dim), np.float32), key)

    if not trained:  # dmc-official: the published code never trains its CVAE (train_DmC.py's guard)
        params = init(jax.random.PRNGKey(seed))
        if profile.untrained_prior_init == "torch":  # the published network's own (PyTorch) initialisation
            from dmc.nn import torch_default_init

            params = torch_default_init(params, jax.random.PRNGKey(seed))
        return model, params
    seed = profile.stage_seed(seed)

    def compute(folder: Path) -> dict:
        _, params, losses = train_cvae(jax.random.PRNGKey(seed), data.observations, data.actions, cfg)
        checkpoint.write(folder / "cvae.msgpack", serialization.to_state_dict(params), CVAE_FORMAT)
        return {"loss_first": losses[0], "loss_last": losses[-1]}

    folder, _, hit = cached_stage("prior", {**asdict(cfg), "seed": seed}, {"target": data_hash}, compute)
    _say(quiet, f"[prior] {'cached' if hit else 'trained'}: {folder}")
    raw = checkpoint.read(folder / "cvae.msgpack", CVAE_FORMAT, "CVAE prior")
    return model, serialization.from_state_dict(init(jax.random.PRNGKey(0)), raw)


def score_histograms(scores: np.ndarray, synthetic: np.ndarray | None, estimator: str | None,
                     bins: int = 40) -> dict | None:
    """Counts of the source scores (and of the synthetic samples' condition values) on shared bins:
    small enough for a result record, enough for the report's Figs. 1/2/5-style histograms."""
    if estimator is None:
        return None
    both = scores if synthetic is None else np.concatenate([scores, synthetic])
    lo, hi = float(both.min()), float(both.max())
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, bins + 1)
    out = {"edges": edges.tolist(), "source": np.histogram(scores, edges)[0].tolist(),
           "label": f"{estimator} score of each source transition"}
    if synthetic is not None:
        out["synthetic"] = np.histogram(synthetic, edges)[0].tolist()
        out["synthetic_label"] = "condition value y of each synthetic sample (χ-th source percentile, χ ~ U[κ, 100])"
    return out


def _load_data_only(t: DataTask, source, target) -> dict:
    """A data task's two files, loaded without a domain: their widths must agree with each other
    (and with ``--obs-dim``/``--act-dim`` where given)."""
    if not (source and target):
        raise DmcError("a run without --task needs both --source and --target (data with no simulator)")
    out = {}
    for role, given in (("source", source), ("target", target)):
        path = dataset_location(given)
        data = load(path)
        for have, want, what in ((data.obs_dim, t.obs_dim, "observation"), (data.action_dim, t.action_dim, "action")):
            if want is not None and have != want:
                flag = "--obs-dim" if what == "observation" else "--act-dim"
                raise DmcError(f"--{role} {given}: {what} width {have}, expected {want} ({flag})")
        out[role] = (data, path, dataset_sha256(path))
    (src, src_path, _), (tar, tar_path, _) = out["source"], out["target"]
    if (src.obs_dim, src.action_dim) != (tar.obs_dim, tar.action_dim):
        raise DmcError(f"--source {source} has observation/action widths {src.obs_dim}/{src.action_dim} but --target "
                       f"{target} has {tar.obs_dim}/{tar.action_dim}: source and target must be the same robot")
    return {"src": src, "tar": tar, "src_path": src_path, "tar_path": tar_path,
            "hashes": {"source": out["source"][2], "target": out["target"][2]}}


def _load_datasets(t: Task, p: RunProfile, source, target, quiet: bool, target_dir=None,
                   use_source: bool = True) -> dict:
    """The run's source and target. A target-only algorithm (``use_source`` False) never makes, loads or
    hashes the source: its "source" is the target itself (both halves of every batch come from the
    target), and the record's ``inputs.source`` is None."""
    if isinstance(t, DataTask):
        data = _load_data_only(t, source, target)
        _say(quiet, f"[datasets] source {data['src_path']} ({len(data['src'])}), target {data['tar_path']} "
                    f"({len(data['tar'])}); no simulator")
        return _warn_one_dataset(data)
    tar, tar_path, tar_hash = _load_role(t.target_domain, t.target_quality, p, target, "target",
                                         target_dir=target_dir, quiet=quiet)
    if not use_source:
        _say(quiet, f"[datasets] target {tar_path} ({len(tar)}); no source (a target-only algorithm)")
        return {"src": tar, "tar": tar, "src_path": None, "tar_path": tar_path,
                "hashes": {"source": None, "target": tar_hash}}
    src, src_path, src_hash = _load_role(t.source_domain, t.source_quality, p, source, "source", quiet=quiet)
    _say(quiet, f"[datasets] source {src_path} ({len(src)}), target {tar_path} ({len(tar)})")
    return _warn_one_dataset({"src": src, "tar": tar, "src_path": src_path, "tar_path": tar_path,
                              "hashes": {"source": src_hash, "target": tar_hash}})


def _warn_one_dataset(data: dict) -> dict:
    """Say (whatever ``quiet`` is) where the source and the target are one dataset: one file, or the same
    rows in two files (``check_pair``). The Python API and the command line both come through here."""
    from dmc.data.validate import check_pair

    for warning in check_pair(data["src_path"], data["tar_path"], data["src"], data["tar"]):
        print(f"[datasets] warning: {warning}", file=sys.stderr, flush=True)
    return data


def _load_role(domain: str, quality: str, p: RunProfile, given, role: str,
               target_dir=None, quiet: bool = True) -> tuple[Transitions, Path, str]:
    """A given file, or the made dataset of the cache, checked against the task (``check_for_domain``:
    another robot's or the other role's data is refused, actions out of bounds and small files warn).
    A made file that no longer loads is said in one line and made again; a given file's error is the user's.

    The target without a given file is the task's published OTDF file (``dmc.data.otdf``: ``target_dir``,
    else $DMC_TARGET_DIR, else $DMC_HOME/targets/otdf) when it is there; one whose sha256 differs is an
    error. Without it the target is made with the bundled behaviour policies, with a note on stderr; where
    those policies do not exist the missing published file is the error. (Random and medium-replay
    targets, which OTDF did not publish, are made as before.)"""
    from dmc.data import otdf
    from dmc.domains import get_domain

    d = get_domain(domain)
    published, key = None, (d.robot.name, d.shift, quality)
    if not given and role == "target" and key in otdf.PUBLISHED:  # OTDF published m, me, e only
        from dmc.behavior.make import can_make

        published = otdf.find_published(key, target_dir)  # a sha256 mismatch raises
        if published is None:
            if not can_make(domain, quality):
                raise otdf.missing_error(key, target_dir)
            print(f"[datasets] note: no published target file {otdf.target_file_for(key)} in "
                  f"{otdf.target_folder(target_dir)[0]}; using a target made with the bundled behaviour policies "
                  f"(for the paper's target data: dmc data fetch otdf)", file=sys.stderr, flush=True)
    if given or published is not None:
        path = dataset_location(given) if given else published
        data = load(path, domain=domain)
        digest = dataset_sha256(path)
    else:
        path, digest = dataset_path(domain, quality, p, 0, role, quiet)
        try:
            data = load(path, domain=domain)
        except DmcError as e:
            print(f"[datasets] the made {role} dataset {path} does not load ({e}); making it again",
                  file=sys.stderr, flush=True)
            path.unlink(missing_ok=True)
            path, digest = dataset_path(domain, quality, p, 0, role, quiet)
            data = load(path, domain=domain)
    batch = TrainConfig.batch_source if role == "source" else TrainConfig.batch_target
    for warning in check_for_domain(data, path, domain, role, batch_size=batch):
        print(f"[datasets] warning: {warning}", file=sys.stderr, flush=True)
    return data, path, digest


@dataclass(frozen=True, eq=False)
class Half:
    """One half of every training batch: its rows and their gap scores; from ``n_real`` on the rows
    are the diffusion model's samples."""

    rows: Transitions
    scores: np.ndarray
    n_real: int | None = None

    def plus(self, synth: Transitions, synth_scores: np.ndarray) -> "Half":
        """These rows with synthetic ones appended."""
        return Half(concatenate([self.rows, synth]), np.concatenate([self.scores, synth_scores]).astype(np.float32),
                    len(self.rows))

    @property
    def synthetic_scores(self) -> np.ndarray | None:
        return None if self.n_real is None else self.scores[self.n_real:]

    def scaled(self, norm: "ObsNormalizer | None", reward_scale: float) -> "Half":
        """The rows as the learner sees them: observations normalised, rewards scaled."""
        rows = self.rows if norm is None else norm.apply(self.rows)
        if reward_scale != 1.0:
            rows = rows.replace(rewards=(rows.rewards * reward_scale).astype(np.float32))
        return dataclasses.replace(self, rows=rows)


@dataclass(frozen=True, eq=False)
class Prepared:
    """One seed's stages 2-4: what the training loop starts from, and what the record says of them."""

    seed: int
    source: Half  # the learner's source half (with the synthetic samples where stage 2 upsamples the source)
    target: Half
    scores: np.ndarray  # the gap estimator's score of every real source row
    hashes: dict  # the inputs' sha256 (source, target, scores)
    obs_norm: "ObsNormalizer | None"
    reward_scale: float
    lam: float  # Eq. 11's lambda (BOSA's lambda_pi)
    learner: ResolvedLearner
    state: LearnerState
    update: Callable
    seconds: dict


def _prepare(t: Task, a: Algo, p: RunProfile, seed: int, data: dict, quiet: bool) -> Prepared:
    """Stages 2-4 for one seed: scores, diffusion, reward scale, prior, and the learner's initial state.
    The algorithm's row says what each stage takes (``Algo.learner_source``, ``upsampled``,
    ``prior_sets``); nothing here depends on which algorithm it is."""
    src, tar, hashes = data["src"], data["tar"], dict(data["hashes"])
    stage_seed = p.stage_seed(seed)  # profile stages_per: the stages of a task are shared by its seeds
    seconds: dict[str, float] = {}
    t0 = time.time()
    scores, hashes["scores"] = _stage_scores(a.estimator, src, tar, hashes, p, quiet, stage_seed)
    seconds["scores"] = time.time() - t0

    real = {"source": Half(src, scores), "target": Half(tar, np.ones(len(tar), np.float32))}
    halves = {"source": real[a.learner_source], "target": real["target"]}
    if a.upsampled is not None:
        t0 = time.time()
        half = halves[a.upsampled]
        halves[a.upsampled] = half.plus(*_synthetic(a, a.upsampled, half, data, hashes, p, stage_seed, quiet))
        seconds["diffusion"] = time.time() - t0

    obs_norm = ObsNormalizer.fit(src, tar) if p.obs_norm else None  # profile obs_norm: real rows' statistics
    reward_scale = iql_reward_scale(src, tar) if p.reward_scale == "iql" else 1.0  # profile reward_scale
    halves = {k: h.scaled(obs_norm, reward_scale) for k, h in halves.items()}

    t0 = time.time()
    cvae_model, cvae_params = (None, None)
    lam = a.lambda_for(t.shift, p.prior_lambda)
    if lam > 0:
        parts = [real[r].rows for r in a.prior_sets]
        cvae_model, cvae_params = _stage_prior(parts[0] if len(parts) == 1 else concatenate(parts),
                                               "+".join(hashes[r] for r in a.prior_sets), p, seed, quiet,
                                               trained=a.prior_trained, max_steps=a.cvae_steps_max)
    seconds["prior"] = time.time() - t0

    learner = resolve_learner(a.learner, p.learner_settings(lam), a.knobs(p.learner_knobs()))
    state, update = learner.build(jax.random.PRNGKey(seed), src.obs_dim, src.action_dim, cvae_model, cvae_params)
    return Prepared(seed, halves["source"], halves["target"], scores, hashes, obs_norm, reward_scale, lam,
                    learner, state, update, seconds)


def _synthetic(a: Algo, role: str, half: Half, data: dict, hashes: dict, p: RunProfile, stage_seed: int,
               quiet: bool) -> tuple[Transitions, np.ndarray]:
    """Stage 2 for one half: the diffusion model's samples of its real rows and their scores. The source's
    model learns the gap scores, the target's none (all ones). Where the model learns another estimator's
    scores (dmc-official, ``Algo.model_estimator``) it is sampled without guidance and its samples are
    labelled with chi-percentiles of the algorithm's own scores, as the published code does."""
    if role == "target" or a.model_estimator == a.estimator:
        return _stage_diffusion(a, half.rows, half.scores, hashes, p, stage_seed, quiet, data=role)
    from dmc.diffusion import condition_values, get_profile

    d_scores, d_hash = _stage_scores(a.model_estimator, data["src"], data["tar"], hashes, p, quiet, stage_seed)
    synth, _ = _stage_diffusion(a, half.rows, d_scores, {**hashes, "scores": d_hash}, p, stage_seed, quiet)
    kappa = get_profile(p.diffusion, **p.diffusion_overrides).kappa
    return synth, condition_values(half.scores, len(synth), kappa, stage_seed)


def treatment_for(a: Algo, p: RunProfile) -> Treatment:
    """The algorithm's source-sample treatment with the profile's ``drop_filtered`` where it applies."""
    if a.treatment.kind in DROPPABLE:
        return dataclasses.replace(a.treatment, drop_filtered=p.drop_filtered)
    return a.treatment


def _record(t: Task, a: Algo, p: RunProfile, data: dict, prep: Prepared, res: TrainResult, seconds: dict, name: str,
            out: Path, publish, extra: dict | None = None) -> dict:
    """The run's result record, written to ``out/result.json`` (and ``publish``) with its metrics.

    The run's policy is exported first (``dmc.policy.export_policy``): ``out/policy.safetensors`` (the
    final actor), ``out/policy_best.safetensors`` (the best-evaluated one) and the card ``out/policy.json``."""
    from dmc.policy import export_policy, policy_card

    record = {
        "task": t.name, "algo": a.name, "learner": a.learner, "cvae_lambda": prep.lam,
        "reward_scale": prep.reward_scale, "seed": prep.seed, "profile": p.name,
        "learner_config": prep.learner.record(),  # the learner's whole resolved config, defaults included
        "budgets": p.budgets(), "treatment": asdict(treatment_for(a, p)),
        "algo_fields": {"estimator": a.estimator, "diffusion": a.diffusion, "guidance": a.guidance,
                        "diffusion_estimator": a.diffusion_estimator, "prior_trained": a.prior_trained},
        "normalized_score": res.normalized_score,
        "curve": [{k: r[k] for k in CURVE_KEYS if k in r} for r in res.curve],
        "score_histograms": score_histograms(prep.scores, prep.source.synthetic_scores, a.estimator),
        "stage_seconds": seconds, "inputs": prep.hashes, "source_file": None if data["src_path"] is None else str(data["src_path"]),
        "target_file": str(data["tar_path"]), "physics": _physics(t), "dmc_version": __version__, "stamp": stamp(),
        "run_dir": str(out),  # where the checkpoint, metrics, TensorBoard logs and exported policy are
        **(extra or {}),
    }
    if res.resumed_at:  # stage_seconds["train"] is this process's share; the curve's clock spans all
        record["resumed"] = {"at_step": res.resumed_at,
                             "train_seconds_total": res.curve[-1].get("seconds") if res.curve else None}
    if isinstance(t, DataTask):  # no simulator: the offline diagnostics are the record's curve
        record["evaluation"] = NO_SIMULATOR
        record["curve"] = [{k: r[k] for k in OFFLINE_KEYS if k in r} for r in res.curve]
    card = policy_card(record, t.source_domain, t.target_domain, p.eval_episodes, res.best_step)
    if prep.obs_norm is not None:  # the actor takes normalised observations: the card says how
        card["obs_norm"] = prep.obs_norm.to_dict()
    export_policy(out, res.state.actor.params, card, best_params=res.best_actor,
                  no_best_note=NO_SIMULATOR if isinstance(t, DataTask) else None)
    if p.final_eval_episodes and not isinstance(t, DataTask):
        record["final_evaluation"] = final_evaluation(out, p.final_eval_episodes)
    # metrics first, each file whole or absent: result.json marks a finished run (sweeps skip it)
    write_text_atomic(out / "metrics.jsonl", "".join(json.dumps(row) + "\n" for row in res.curve))
    write_text_atomic(out / "result.json", json.dumps(record, indent=2))
    if publish is not None:
        check_name(p.name, "profile name")
        (Path(publish) / p.name).mkdir(parents=True, exist_ok=True)
        write_text_atomic(Path(publish) / p.name / f"{name}.json", json.dumps(record, indent=2))
    return record


def final_evaluation(out: Path, episodes: int) -> dict:
    """The exported final and best policies, each with ``episodes`` episodes from the evaluation's starts
    (the first ``eval_episodes`` of them are the training loop's): normalized mean, its standard error
    over the episodes, mean length and falls. What a record's "last" and "best" are, without the noise
    of a few episodes and, for "best", without the selection of the luckiest evaluation."""
    from dmc.evaluate import with_standard_error
    from dmc.policy import BEST_FILE, POLICY_FILE, evaluate

    result = {"episodes": episodes}
    for which, file in (("final", POLICY_FILE), ("best", BEST_FILE)):
        if not (out / file).exists():
            continue
        ev = evaluate(out / file, episodes=episodes)
        result["seed"] = ev["seed"]
        result[which] = {"step": ev["step"], **with_standard_error(ev, episodes)}
    return result


NO_SIMULATOR = "none: no simulator for this data (a run without --task); the curve holds offline diagnostics"
# a data-only run's curve: Q and V on the source and target rows, how far the policy acts from each dataset
# an evaluation row of the record: the scores in both simulators, and the learner's diagnostics of that
# chunk that say why a cross-domain run scores what it does (the policy's sigma, the source weights omega,
# the kept share of source rows and the synthetic share of those; the prior's log-likelihood)
CURVE_KEYS = ("step", "normalized", "return_mean", "source_normalized", "source_return_mean", "length_mean", "falls",
              "target_action_mse", "actor_std", "omega_mean", "omega_kept", "synthetic_share_kept", "prior_log_lik")
OFFLINE_KEYS = ("step", "q_tar", "v_tar", "q_src", "v_src", "target_action_mse", "source_action_mse")


def _physics(t) -> str | None:
    """The simulator physics of the task's domains (``dmc.domains.PHYSICS``); None without a simulator."""
    from dmc.domains import get_domain

    return None if t.target_domain is None else get_domain(t.target_domain).physics


def manifest(t: Task, a: Algo, p: RunProfile, seed: int, data: dict) -> dict:
    """What a run is made from (``run.json``): a run folder is resumed only by a run with the same."""
    return {"task": t.name, "algo": a.name, "seed": seed, "profile": p.name, "budgets": p.identity(),
            "physics": _physics(t),
            "inputs": {k: data["hashes"][k] for k in ("source", "target")},
            "treatment": asdict(treatment_for(a, p)), "learner": a.learner}


def _train_config(p: RunProfile, seed: int, n_real: int | None = None,
                  log_every: int = TrainConfig.log_every) -> TrainConfig:
    """The loop's config; ``n_real`` (the real source rows before the synthetic ones) sets the official
    synthetic share. ``log_every`` is logging only: not in the profile, so it changes no run's identity."""
    return TrainConfig(steps=p.iql_steps, eval_every=p.eval_every, eval_episodes=p.eval_episodes, seed=seed,
                       synthetic_fraction=p.synthetic_share(n_real), log_every=log_every, **p.batch_sizes())


def _task(task, source, target):
    """A task name, a Task, a DataTask, or None (the DataTask of source and target); a DataTask's
    missing simulator is said once on stderr."""
    if task is None or isinstance(task, DataTask):
        t = task or data_task(source, target)
        print(f"[train] no --task: {t.name} has no simulator, so nothing is evaluated; the record carries "
              "offline diagnostics (Q/V on the target rows, the policy's action error on the target data) and "
              "the policy is exported", file=sys.stderr, flush=True)
        return t
    return parse_task(task) if isinstance(task, str) else task


def profile_with(profile: "str | RunProfile", overrides: "dict | list[str] | None" = None) -> RunProfile:
    """``profile`` with ``overrides`` applied through ``--set``'s parser (``parse_run_overrides``), so
    Python and the shell accept, type and refuse the same keys. A dict's values are written as
    ``--set`` text first: numbers and bools as themselves, tuples and lists comma-separated, None as none."""
    if not overrides:
        return get_run_profile(profile)
    if isinstance(overrides, str):
        raise DmcError(f"overrides={overrides!r}: expected a dict of FIELD: VALUE or a list of 'FIELD=VALUE' "
                       "strings, not one string")
    items = [f"{k}={_set_text(v)}" for k, v in overrides.items()] if isinstance(overrides, dict) else list(overrides)
    return get_run_profile(profile, **parse_run_overrides(items, profile))


def _set_text(value) -> str:
    if value is None:
        return "none"
    if isinstance(value, (tuple, list)):
        return ",".join(str(v) for v in value)
    return str(value)


def run(task: "str | Task | None", algo: str = "dmc", profile: "str | RunProfile" = "cpu", seed: int = 0,
        source: "str | Path | None" = None, target: "str | Path | None" = None,
        runs_dir: "str | Path" = "runs", name: str | None = None, quiet: bool = False, wandb: bool = False,
        publish: "str | Path | None" = None, target_dir: "str | Path | None" = None,
        overrides: "dict | list[str] | None" = None, log_every: int = TrainConfig.log_every) -> dict:
    """Run one experiment end to end and return its summary (also written to ``runs/<name>/result.json``;
    the record's ``run_dir`` says where).

    ``overrides``: profile fields changed, the keys of ``dmc run --set`` parsed the same way
    (``{"iql_steps": 3000, "diffusion.num_samples": 5000, "learner.expectile": 0.8}`` or
    ``["iql_steps=3000", ...]``); a changed budget renames the profile ``<profile>+<hash>``.

    Evaluations are logged as TensorBoard scalars under ``runs/<name>/tb/`` and, with ``wandb``, to W&B;
    the training losses every ``log_every`` learner steps.
    ``publish``: also write the record as ``<publish>/<profile>/<name>.json`` (the committed ``results/``
    that ``dmc report`` reads, so later work extends the tables without rerunning).
    ``target_dir``: where the task's published target file is looked for when ``target`` is None
    (else $DMC_TARGET_DIR, else $DMC_HOME/targets/otdf; see ``dmc.data.otdf``)."""
    from dmc.experiments.tracking import Tracker

    compile_cache.enable()  # a further seed or task loads the programs this machine compiled before
    t = _task(task, source, target)
    a = get_algo(algo)
    p = a.profile(profile_with(profile, overrides))  # with the algorithm's fixed profile fields
    a.knobs(p.learner_knobs())  # an algorithm's fixed learner knob set otherwise: refused before any stage
    name = check_name(name, "--name") if name else f"{t.name}-{a.name}-{p.name}-s{seed}"
    out = Path(runs_dir) / name

    t0 = time.time()
    data = _load_datasets(t, p, source, target, quiet, target_dir, a.use_source)
    seconds = {"datasets": time.time() - t0}
    with run_folder(out, manifest(t, a, p, seed, data)):
        prep = _prepare(t, a, p, seed, data, quiet)
        seconds.update(prep.seconds)

        t0 = time.time()
        _say(quiet, f"[train] {a.name} ({a.learner}): {p.iql_steps} steps, evaluation every {p.eval_every} "
                    f"in {t.target_domain or 'no simulator (offline diagnostics only)'}")
        tracker = Tracker(out, name, {"task": t.name, "algo": a.name, "seed": seed, "profile": p.name,
                                      "budgets": p.budgets()}, wandb=wandb)
        try:
            res = train_offline(prep.state, prep.update, prep.source.rows, prep.source.scores, prep.target.rows,
                                t.target_domain, treatment_for(a, p), _train_config(p, seed, prep.source.n_real, log_every),
                                out, quiet, on_eval=tracker.log, source_domain=t.source_domain,
                                n_real=prep.source.n_real, obs_norm=prep.obs_norm, on_losses=tracker.log_losses)
        finally:
            tracker.close()
        seconds["train"] = time.time() - t0
        return _record(t, a, p, data, prep, res, seconds, name, out, publish)


def run_seeds(task: "str | Task | None", algo: str = "dmc", profile: "str | RunProfile" = "cpu",
              seeds: "list[int] | tuple[int, ...]" = (0, 1, 2), source: "str | Path | None" = None,
              target: "str | Path | None" = None, runs_dir: "str | Path" = "runs", quiet: bool = False,
              wandb: bool = False, publish: "str | Path | None" = None,
              target_dir: "str | Path | None" = None, overrides: "dict | list[str] | None" = None,
              log_every: int = TrainConfig.log_every) -> list[dict]:
    """``run`` for several seeds in one process, their training vmapped in one jitted call
    (``overrides`` and ``log_every`` as ``run``'s).

    Each seed gets its own scores, synthetic data, prior and initial state (the stages are the same
    cached stages ``run`` uses, so a seed's stages are shared with its single-seed run) and its own run
    folder and record, ``runs/<task>-<algo>-<profile>-s<seed>/``, which ``dmc report`` reads like any
    other. The shared checkpoint lives in ``runs/<task>-<algo>-<profile>-seeds<a>-<b>-.../``. A seed's
    numbers agree with its single-seed run up to float rounding (vmapped kernels round differently),
    not bitwise; resuming a vmapped run is bitwise.
    """
    from dmc.experiments.tracking import Tracker

    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds) or not seeds:
        raise DmcError(f"--seeds: expected distinct seeds like 0,1,2, got {seeds}")
    t = _task(task, source, target)
    a = get_algo(algo)
    p = a.profile(profile_with(profile, overrides))  # with the algorithm's fixed profile fields
    a.knobs(p.learner_knobs())
    group = Path(runs_dir) / f"{t.name}-{a.name}-{p.name}-seeds{'-'.join(map(str, seeds))}"
    t0 = time.time()
    data = _load_datasets(t, p, source, target, quiet, target_dir, a.use_source)
    load_seconds = time.time() - t0
    names = [f"{t.name}-{a.name}-{p.name}-s{seed}" for seed in seeds]
    outs = [Path(runs_dir) / n for n in names]
    with contextlib.ExitStack() as claimed:
        claimed.enter_context(run_folder(group, {**manifest(t, a, p, seeds[0], data), "seed": seeds}))
        for seed, out in zip(seeds, outs):
            claimed.enter_context(run_folder(out, {**manifest(t, a, p, seed, data), "vmapped_seeds": seeds}))
        preps = [_prepare(t, a, p, seed, data, quiet) for seed in seeds]
        trackers = []
        for seed, n, out in zip(seeds, names, outs):
            trackers.append(Tracker(out, n, {"task": t.name, "algo": a.name, "seed": seed, "profile": p.name,
                                             "budgets": p.budgets()}, wandb=wandb))
        _say(quiet, f"[train] {a.name} ({a.learner}) x {len(seeds)} seeds vmapped: {p.iql_steps} steps, "
                    f"evaluation every {p.eval_every} in {t.target_domain}")
        t0 = time.time()
        try:
            n_real = preps[0].source.n_real
            results = train_offline_seeds([q.state for q in preps], preps[0].update,
                                          [q.source.rows for q in preps], [q.source.scores for q in preps],
                                          [q.target.rows for q in preps], t.target_domain, treatment_for(a, p),
                                          _train_config(p, seeds[0], n_real, log_every), group, quiet,
                                          [tr.log for tr in trackers],
                                          source_domain=t.source_domain, n_real=n_real,
                                          obs_norms=[q.obs_norm for q in preps],
                                          on_losses=[tr.log_losses for tr in trackers])
        finally:
            for tr in trackers:
                tr.close()
        train_seconds = time.time() - t0
        return [_record(t, a, p, data, q, res, {"datasets": load_seconds, **q.seconds, "train": train_seconds},
                        n, out, publish, extra={"vmapped_seeds": seeds})
                for q, res, n, out in zip(preps, results, names, outs)]
