"""The policy as the product: a trained actor exported as safetensors with a card, loaded back as a
NumPy callable, evaluated in any domain, and filmed.

Every finished ``dmc run`` writes into its run folder

  policy.safetensors       the final actor
  policy_best.safetensors  the actor at the evaluation with the highest normalized score
  policy.json              the card: what it was trained on and how, and how to rebuild it, and the
                           sha256 of each weights file (``sha256``), which ``load_policy`` checks

The tensors are the Flax parameters of ``dmc.agents.networks.GaussianActor`` flattened with ".":
``MLP_0.dense_<i>.kernel`` (in, out) and ``.bias``, ReLU between the layers, ``tanh`` on the last
(the mean, already in [-1, 1]). The actor's log-std is either the last layer's second half
(a state-dependent head; the last layer is then 2 x act_dim wide) or one state-independent
``log_std`` tensor; the deterministic action uses neither. ``load_policy`` gives back ``obs -> tanh(mu(obs))``, the action the training loop evaluates.
"""

from __future__ import annotations

import contextlib
import gc
import hashlib
import json
import os
import re
import sys
import warnings
from pathlib import Path

import numpy as np

from dmc.actors import actor_tensors
from dmc.errors import DmcError
from dmc.evaluate import EVAL_SEED, evaluate_policy
from dmc.paths import NotReadable, atomic_path, file_sha256, read_bounded, write_text_atomic

POLICY_FILE = "policy.safetensors"
BEST_FILE = "policy_best.safetensors"
CARD_FILE = "policy.json"
FORMAT = "dmc-policy/1"
META_KEY = "dmc_policy"  # the one safetensors metadata entry: {"format", "which", "card"} as JSON
MAX_EPISODE_STEPS = 1000  # evaluate_policy's episode length, the one the training loop evaluates with
POLICY_LIMIT = 256 * 2**20  # the largest policy file read (a 256 x 256 actor is ~300 KB)

_KERNEL = re.compile(r"MLP_0\.dense_(\d+)\.kernel")


def _architecture(tensors: dict[str, np.ndarray], where: "str | Path") -> dict:
    """obs_dim, act_dim, hidden, the log-std form and the network facts of a GaussianActor's tensors
    (DmcError if they are not one)."""
    n = len([k for k in tensors if _KERNEL.fullmatch(k)])
    layers = {f"MLP_0.dense_{i}.{w}" for i in range(n) for w in ("kernel", "bias")}
    if n == 0 or set(tensors) not in (layers, layers | {"log_std"}):
        raise DmcError(f"{where}: not a dmc policy: expected the tensors MLP_0.dense_<i>.kernel/.bias (and log_std) "
                       f"of a GaussianActor, got {', '.join(sorted(tensors)[:8]) or 'none'}")
    widths = []
    for i in range(n):
        k, b = tensors[f"MLP_0.dense_{i}.kernel"], tensors[f"MLP_0.dense_{i}.bias"]
        if k.ndim != 2 or b.shape != (k.shape[1],) or (widths and k.shape[0] != widths[-1]):
            raise DmcError(f"{where}: not a dmc policy: layer {i} has kernel {k.shape} and bias {b.shape}, "
                           f"which do not chain onto the layers before it")
        if not widths:
            widths.append(k.shape[0])
        widths.append(k.shape[1])
    form = "param" if "log_std" in tensors else "state"
    if form == "param" and tensors["log_std"].shape != (widths[-1],):
        raise DmcError(f"{where}: not a dmc policy: log_std has shape {tensors['log_std'].shape}, "
                       f"expected ({widths[-1]},)")
    if form == "state" and widths[-1] % 2:
        raise DmcError(f"{where}: not a dmc policy: without a log_std tensor the last layer holds the mean and the "
                       f"log-std (2 x act_dim outputs), but it has {widths[-1]}")
    act_dim = widths[-1] if form == "param" else widths[-1] // 2
    bad = [k for k, v in tensors.items() if v.dtype.kind != "f" or not np.isfinite(v).all()]
    if bad:
        raise DmcError(f"{where}: tensor {bad[0]} is not finite floats (a damaged or diverged policy)")
    std = ("log_std (act_dim,), clipped to [-5, 2]: the sampling policy's state-independent std" if form == "param"
           else "the last layer's outputs [act_dim:2 act_dim], clipped to [-20, 2]: the sampling policy's log-std")
    return {"obs_dim": int(widths[0]), "act_dim": int(act_dim), "hidden": [int(w) for w in widths[1:-1]],
            "log_std": form,
            "network": {"module": "dmc.agents.networks.GaussianActor", "layers": [int(w) for w in widths],
                        "activation": "relu", "tanh_squash": True, "layer_norm": False, "log_std": form,
                        "tensors": "MLP_0.dense_<i>.kernel (in, out) and .bias: y = x @ kernel + bias"
                                   + ("; log_std (act_dim,)" if form == "param" else ""),
                        "action": f"tanh(mu(obs)), mu = the last layer's outputs [0:act_dim] (deterministic; {std}, "
                                  f"is not used)"}}


def policy_card(record: dict, source_domain: str, target_domain: str, eval_episodes: int, best_step: int) -> dict:
    """The card of a run's exported policy, from its result record (``dmc.experiments.run``'s)."""
    last = record["curve"][-1]
    best = next((r for r in record["curve"] if r["step"] == best_step), {"step": None})
    inputs = record.get("inputs") or {}
    return {
        "format": FORMAT, "task": record["task"], "algo": record["algo"], "learner": record.get("learner"),
        "profile": record["profile"], "seed": record["seed"],
        "source_domain": source_domain, "target_domain": target_domain,
        "obs_dim": None, "act_dim": None, "hidden": None, "network": None,  # export_policy reads them off the actor
        "obs_norm": None,  # no observation normaliser: the actor takes raw observations
        "data": {"source_sha256": inputs.get("source"), "target_sha256": inputs.get("target"),
                 "source_file": record.get("source_file"), "target_file": record.get("target_file")},
        "evaluation": None if target_domain is None else {
            "domain": target_domain, "episodes": eval_episodes, "seed": EVAL_SEED,
            "max_episode_steps": MAX_EPISODE_STEPS, "action": "deterministic"},
        "final": {"file": POLICY_FILE, "step": last["step"], "normalized": last.get("normalized"),
                  "return_mean": last.get("return_mean"), "target_action_mse": last.get("target_action_mse")},
        "best": {"file": BEST_FILE, "step": best["step"], "normalized": best.get("normalized"),
                 "return_mean": best.get("return_mean")},
        "dmc_version": record.get("dmc_version"), "stamp": record.get("stamp"),
    }


def _write_safetensors(path: Path, tensors: dict, which: str, card: dict) -> None:
    from safetensors.numpy import save_file

    meta = {META_KEY: json.dumps({"format": FORMAT, "which": which, "card": card}, sort_keys=True)}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)


def export_policy(folder: "str | Path", actor_params, card: dict, best_params=None,
                  no_best_note: str | None = None) -> dict:
    """Write ``policy.safetensors`` (``actor_params``), ``policy_best.safetensors`` (``best_params``,
    if given) and the card ``policy.json`` into ``folder``, each atomically; return the card.

    The card gets the actor's obs_dim, act_dim, hidden sizes and network facts, read off the tensors.
    Without ``best_params`` (a run resumed from a checkpoint of an older dmc, which kept no best actor)
    no best file is written, an old one is removed, and the card's ``best.file`` is null.
    ``policy.json`` (not the card inside each file, which cannot hold its own file's hash) also gets
    ``sha256``: {file name: sha256} of each weights file written, so a changed file is refused on load."""
    folder = Path(folder)
    tensors = actor_tensors(actor_params)
    arch = _architecture(tensors, folder / POLICY_FILE)
    card = {**{k: v for k, v in card.items() if k != "sha256"}, **arch}
    card.setdefault("obs_norm", None)
    card["final"] = {**card.get("final", {}), "file": POLICY_FILE}
    card["best"] = dict(card.get("best", {}))
    if best_params is None:
        card["best"].update(file=None, note=no_best_note or "no best-evaluated actor was kept (the run resumed "
                                            "from a checkpoint of an older dmc); only the final actor is exported")
        (folder / BEST_FILE).unlink(missing_ok=True)
    else:
        best_tensors = actor_tensors(best_params)
        if {k: v.shape for k, v in best_tensors.items()} != {k: v.shape for k, v in tensors.items()}:
            raise ValueError("the best and the final actor have different shapes")
        card["best"]["file"] = BEST_FILE
        _write_safetensors(folder / BEST_FILE, best_tensors, "best", card)
    _write_safetensors(folder / POLICY_FILE, tensors, "final", card)
    card["sha256"] = {name: file_sha256(folder / name) for name in (POLICY_FILE, card["best"]["file"]) if name}
    write_text_atomic(folder / CARD_FILE, json.dumps(card, indent=2))
    return card


class Policy:
    """An exported actor as ``policy(obs) -> action`` on NumPy arrays.

    ``obs`` is (obs_dim,) or (N, obs_dim), raw as the simulator gives it (a card's ``obs_norm`` is
    applied here); the action is the deterministic tanh(mu(obs)) the training loop evaluates,
    computed by one jitted call. ``card`` is the export's card, ``which`` "final" or
    "best", ``path`` the file."""

    def __init__(self, path: Path, tensors: dict[str, np.ndarray], card: dict, which: str | None):
        import jax
        from flax.traverse_util import unflatten_dict

        from dmc.agents.networks import GaussianActor

        arch = _architecture(tensors, path)
        for key in ("obs_dim", "act_dim"):
            if key in card and card[key] != arch[key]:
                raise DmcError(f"{path}: its card says {key} {card[key]} but the tensors have {arch[key]}")
        self.path, self.card, self.which = path, card, which
        self.obs_dim, self.act_dim, self.hidden = arch["obs_dim"], arch["act_dim"], tuple(arch["hidden"])
        params = {"params": unflatten_dict({tuple(k.split(".")): v for k, v in tensors.items()})}
        self.obs_norm = None
        if card.get("obs_norm"):
            from dmc.data.obs_norm import ObsNormalizer

            try:
                self.obs_norm = ObsNormalizer.from_dict(card["obs_norm"], self.obs_dim)
            except (KeyError, TypeError, ValueError) as e:
                raise DmcError(f"{path}: its card's obs_norm is not a valid normaliser ({e})") from None
        module = GaussianActor(self.act_dim, self.hidden, arch["log_std"])
        self._params = jax.device_put(params)
        self._act = jax.jit(lambda p, o: module.apply(p, o)[0])

    @property
    def step(self) -> int | None:
        """The training step this actor is from (from the card; None if it has none)."""
        return (self.card.get(self.which or "") or {}).get("step")

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, np.float32)
        if x.ndim not in (1, 2) or x.shape[-1] != self.obs_dim:
            raise DmcError(f"{self.path}: expected observations of shape ({self.obs_dim},) or (N, {self.obs_dim}), "
                           f"got {x.shape}")
        if self.obs_norm is not None:  # trained on normalised observations: raw ones are normalised here
            x = self.obs_norm(x)
        out = np.asarray(self._act(self._params, x if x.ndim == 2 else x[None]))
        return out if x.ndim == 2 else out[0]

    def __repr__(self) -> str:
        what = f"{self.card.get('task')} {self.card.get('algo')} seed {self.card.get('seed')}" if self.card else ""
        return (f"Policy({str(self.path)!r}, {self.which or 'unknown'}, obs_dim={self.obs_dim}, "
                f"act_dim={self.act_dim}, hidden={self.hidden}{', ' + what if what else ''})")


def _policy_file(path: Path, best: bool) -> Path:
    if path.is_dir():
        file = path / (BEST_FILE if best else POLICY_FILE)
        if file.exists():
            return file
        if best and (path / POLICY_FILE).exists():
            try:
                card = _card_beside(path / POLICY_FILE) or {}
            except DmcError:  # a broken card: the missing file is still the error to report
                card = {}
            why = (card.get("best") or {}).get("note") or \
                "the run kept no best actor (it was never evaluated in a simulator, or it resumed from a " \
                "checkpoint of an older dmc)"
            raise DmcError(f"{path}: no {BEST_FILE}: {why}; its final actor is {POLICY_FILE}")
        raise DmcError(f"{path}: no {file.name}; a run folder gets it when its `dmc run` finishes (rerun that "
                       "`dmc run`: it resumes from its checkpoint and exports the policy)")
    if not path.exists():
        raise DmcError(f"{path}: no such policy file or run folder")
    if best:
        raise DmcError(f"{path}: best=True (--best) picks {BEST_FILE} in a run folder; give the run folder, "
                       "or the file you want")
    return path


def _card_beside(file: Path) -> dict | None:
    """The card ``policy.json`` beside ``file`` (None where there is none); read bounded, as it may be anything."""
    path = file.parent / CARD_FILE
    if not path.exists():
        return None
    try:
        card = json.loads(read_bounded(path))
    except NotReadable as e:
        raise DmcError(str(e)) from None
    except ValueError:
        raise DmcError(f"{path}: unreadable policy card (not JSON)") from None
    if not isinstance(card, dict):
        raise DmcError(f"{path}: unreadable policy card (not a JSON object)")
    return card


def _safetensors(data: bytes) -> tuple[dict, dict]:
    """(tensors, metadata) of a safetensors file's bytes: the bytes whose sha256 was checked are the ones used."""
    from safetensors.numpy import load

    tensors = load(data)
    header = json.loads(data[8:8 + int.from_bytes(data[:8], "little")])
    return tensors, header.get("__metadata__") or {}


def load_policy(path: "str | os.PathLike", best: bool = False) -> Policy:
    """An exported policy: ``path`` is a policy ``.safetensors`` file or a run folder (its
    ``policy.safetensors``, or with ``best`` its ``policy_best.safetensors``).

    Where the card ``policy.json`` beside the file records the file's sha256 (``sha256``, written by
    ``export_policy``), the file must still have it: a flipped bit would change every action silently.
    Policies exported before the card had it load unchecked. Only a regular file of at most
    ``POLICY_LIMIT`` bytes is read (a FIFO or ``/dev/zero`` is refused, not read).

    Returns a ``Policy``: ``policy(obs) -> action`` on NumPy, deterministic, with ``.card``."""
    file = _policy_file(Path(path), best)
    try:
        data = read_bounded(file, POLICY_LIMIT)
    except NotReadable as e:
        raise DmcError(str(e)) from None
    beside = _card_beside(file)
    sums = (beside or {}).get("sha256")
    expected = sums.get(file.name) if isinstance(sums, dict) else None
    if expected is not None and (got := hashlib.sha256(data).hexdigest()) != expected:
        raise DmcError(f"{file}: sha256 {got[:16]}... differs from the {str(expected)[:16]}... that its card "
                       f"{file.parent / CARD_FILE} recorded at export: the weights changed since (a damaged or "
                       "replaced file); restore the file, or rerun the run's dmc run to export it again")
    try:
        tensors, meta = _safetensors(data)
    except Exception as e:  # SafetensorError for a truncated or foreign file, a header that is not JSON, ...
        raise DmcError(f"{file}: not a readable safetensors file ({type(e).__name__}: {e})") from None
    which, card = None, {}
    if META_KEY in meta:
        try:
            info = json.loads(meta[META_KEY])
            which, card = info.get("which"), info.get("card") or {}
        except (ValueError, AttributeError):
            raise DmcError(f"{file}: its {META_KEY} metadata is not the JSON dmc writes") from None
        if expected is not None:  # the card beside it, checked: the file's card with its checksums
            card = {**card, "sha256": sums}
    elif beside is not None:  # a file written without the metadata: the card beside it
        card = beside
        which = {BEST_FILE: "best", POLICY_FILE: "final"}.get(file.name)
    return Policy(file, tensors, card, which)


def _as_policy(policy) -> Policy:
    return policy if isinstance(policy, Policy) else load_policy(policy)


def _check_domain(policy: Policy, domain: str):
    from dmc.domains import get_domain

    d = get_domain(domain)
    if d.robot.obs_dim != policy.obs_dim or d.robot.action_dim != policy.act_dim:
        raise DmcError(f"{policy.path}: a policy for {policy.obs_dim}-dim observations and {policy.act_dim}-dim "
                       f"actions cannot act in {d.name} ({d.robot.obs_dim} and {d.robot.action_dim})")
    return d


def evaluate(policy, domain: str | None = None, episodes: int | None = None, seed: int | None = None) -> dict:
    """Evaluate an exported policy (a ``Policy``, a file or a run folder) in ``domain`` with the training
    loop's own evaluation (``dmc.evaluate.evaluate_policy``: episode i starts from ``reset(seed=seed + i)``).

    The defaults are the card's: its run's target domain, its number of evaluation episodes and the
    evaluation seed, so that ``evaluate(run_folder)`` reproduces the run's last evaluation. Returns
    return mean/std, the normalized score (and its std over episodes), and the settings used."""
    policy = _as_policy(policy)
    ev_card = policy.card.get("evaluation") or {}
    domain = domain or ev_card.get("domain")
    if domain is None:
        raise DmcError(f"{policy.path}: its card names no evaluation domain; give one (--domain)")
    episodes = int(episodes or ev_card.get("episodes") or 10)
    seed = EVAL_SEED if seed is None else int(seed)
    d = _check_domain(policy, domain)
    result = evaluate_policy(d.name, policy, episodes, seed=seed, max_episode_steps=MAX_EPISODE_STEPS)
    return {"policy": str(policy.path), "which": policy.which, "step": policy.step, "domain": d.name,
            "episodes": episodes, "seed": seed, **result}


@contextlib.contextmanager
def _quiet_fork():
    """JAX warns at every fork; imageio-ffmpeg's fork is straight into ``exec`` of ffmpeg, which is safe."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        yield


def video_encoder():
    """imageio-ffmpeg's ``write_frames``, or a DmcError saying how to install it."""
    try:
        import imageio_ffmpeg

        with _quiet_fork():
            imageio_ffmpeg.get_ffmpeg_exe()
    except ImportError:
        raise DmcError("writing an mp4 needs the imageio-ffmpeg package, which is not installed: "
                       "pip install 'dmc[video]' (or pip install imageio-ffmpeg)") from None
    except RuntimeError as e:  # installed without its ffmpeg binary and none on PATH
        raise DmcError(f"writing an mp4 needs an ffmpeg binary ({e}): pip install --force-reinstall imageio-ffmpeg, "
                       "or install ffmpeg (apt-get install ffmpeg)") from None
    return imageio_ffmpeg.write_frames


def record_video(policy, domain: str, path: "str | os.PathLike", seed: int = EVAL_SEED,
                 max_episode_steps: int = MAX_EPISODE_STEPS, width: int = 480, height: int = 480) -> dict:
    """Film one episode of ``policy`` in ``domain`` (its start is evaluation episode 0's) to the mp4 ``path``.

    Renders offscreen with MuJoCo (``MUJOCO_GL``, default ``egl``; ``osmesa`` also works) and encodes
    with imageio-ffmpeg; a missing GL backend or encoder is a DmcError saying what to install.
    Returns the file, frames, fps and the episode's return."""
    policy = _as_policy(policy)
    d = _check_domain(policy, domain)
    path = Path(path)
    write_frames = video_encoder()
    os.environ.setdefault("MUJOCO_GL", "egl")
    backend = os.environ["MUJOCO_GL"]
    install = "apt-get install libegl1 (MUJOCO_GL=egl) or apt-get install libosmesa6 (MUJOCO_GL=osmesa)"
    lib = {"egl": "EGL", "osmesa": "OSMesa"}.get(backend.lower())
    if lib is not None:
        import ctypes.util

        with _quiet_fork():  # find_library runs ldconfig
            found = ctypes.util.find_library(lib)
        if found is None:
            raise DmcError(f"{path}: MuJoCo offscreen rendering with MUJOCO_GL={backend} needs lib{lib}, which is "
                           f"not installed: {install}")
    from dmc.domains import make_env

    env, failure, hook = None, None, sys.unraisablehook
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", module="glfw")  # MUJOCO_GL=glfw without a display: the error says it
            env = make_env(d, max_episode_steps, render_mode="rgb_array", width=width, height=height)
            obs, _ = env.reset(seed=seed)
            frame = env.render()
    except Exception as e:  # a GL library that is there but cannot make a context (no device, ...)
        failure = f"{type(e).__name__}: {e}"
        # the half-made viewer's destructors fail on the context never made; they run once the error
        # is dropped, and would print "Exception ignored in ... __del__" tracebacks: silenced for that
        sys.unraisablehook = lambda unraisable: None
    if failure is not None:
        try:
            with contextlib.suppress(Exception):
                env.close()
            env = None
            gc.collect()
        finally:
            sys.unraisablehook = hook
        raise DmcError(f"{path}: MuJoCo offscreen rendering failed with MUJOCO_GL={backend} ({failure}); "
                       f"it needs a working EGL or OSMesa: {install}")
    fps = int(env.metadata.get("render_fps") or 30)
    frames, ret = 0, 0.0
    try:
        with atomic_path(path) as tmp:
            writer = write_frames(str(tmp), (width, height), fps=fps, codec="libx264", pix_fmt_in="rgb24",
                                  pix_fmt_out="yuv420p", macro_block_size=16, output_params=["-f", "mp4"])
            with _quiet_fork():
                writer.send(None)  # starts ffmpeg
            try:
                while True:
                    writer.send(np.ascontiguousarray(frame))
                    frames += 1
                    obs, r, term, trunc, _ = env.step(policy(np.asarray(obs, np.float32)))
                    ret += float(r)
                    frame = env.render()
                    if term or trunc:
                        writer.send(np.ascontiguousarray(frame))
                        frames += 1
                        break
            finally:
                writer.close()
    finally:
        env.close()
    return {"video": str(path), "frames": frames, "fps": fps, "return": ret, "domain": d.name, "seed": seed}
