"""Bundled behaviour policies: SAC actors as safetensors, one folder and one card per domain.

``src/dmc/behavior/weights/<domain>/`` holds ``expert.safetensors``, ``medium.safetensors`` and,
for source domains, ``replay_00.safetensors ...`` (the checkpoints from random to medium that
medium-replay data is drawn from), plus ``card.json`` (training steps, seed, network, and each kept
checkpoint's return, mean ± std over 10 episodes). ``export_policies`` picks them from a SAC run.
The actor itself (``NumpyActor``) lives in ``dmc.actors``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file, save_file

from dmc.actors import NumpyActor, actor_from_tensors, actor_tensors
from dmc.domains import get_domain
from dmc.errors import DmcError
from dmc.paths import atomic_path, write_text_atomic

WEIGHTS = Path(__file__).parent / "weights"
def load_policy(domain: str, which: str) -> NumpyActor:
    """A bundled policy: ``which`` is ``expert``, ``medium`` or ``replay_NN``."""
    d = get_domain(domain)
    path = WEIGHTS / d.key / f"{which}.safetensors"
    if not path.exists():
        have = sorted(p.stem for p in (WEIGHTS / d.key).glob("*.safetensors")) if (WEIGHTS / d.key).is_dir() else []
        raise DmcError(f"no bundled {which!r} policy for {d.name} ({path}); bundled: {', '.join(have) or 'none'}")
    return actor_from_tensors(load_file(str(path)), f"{d.name}/{which}")


def replay_sequence(domain: str) -> list[str]:
    """The bundled replay_NN checkpoints a medium-replay dataset rolls out, in training order: those up
    to the medium's step (D4RL's medium-replay is the buffer of a run trained up to the medium
    level). A re-picked medium can come before the last exported replay_NN (walker2d: medium 320k,
    replay_09 360k), which is then left out."""
    d = get_domain(domain)
    names = sorted(p.stem for p in (WEIGHTS / d.key).glob("replay_*.safetensors"))
    steps = _card_or_empty(domain).get("checkpoints", {})
    medium = steps.get("medium", {}).get("step")
    if medium is None:
        return names
    return [n for n in names if steps.get(n, {}).get("step", -1) <= medium]


def _card_or_empty(domain: str) -> dict:
    """The domain's policy card, or {} where it has none (a domain without bundled policies)."""
    path = WEIGHTS / get_domain(domain).key / "card.json"
    return json.loads(path.read_text()) if path.exists() else {}


def read_card(domain: str) -> dict:
    path = WEIGHTS / get_domain(domain).key / "card.json"
    if not path.exists():
        raise DmcError(f"no policy card for {domain} ({path})")
    return json.loads(path.read_text())


# D4RL's medium level per robot (return of its early-stopped SAC medium policy): where a robot's
# expert is not D4RL's, 40% of our expert lands far from D4RL's medium (Ant: 1,600 against 3,000).
# Walker2d: robomimic's BC on D4RL Walker2d-Medium returns 3050 (its HalfCheetah-Medium, 4791, is
# the 4800 above); 40% of our walker2d expert picked a crouched, left-knee-locked gait 5.6-7.1 D4RL
# state stds from D4RL's (docs/results-intro.md), so walker2d was re-picked (revision 2, ``repick_medium``).
# Hopper keeps the relative rule (its medium data sits within 2.3 D4RL stds of D4RL's on every state).
MEDIUM_RETURN = {"halfcheetah": 4800.0, "ant": 3000.0, "walker2d": 3000.0}


def pick_checkpoints(curve: list[dict], medium_band=(1 / 3, 1 / 2), replay_count: int = 10,
                     medium_return: float | None = None) -> dict:
    """Choose the expert (best evaluation), the medium and an evenly spaced replay sequence up to it.

    The medium is the evaluation before the expert closest to ``medium_return`` where given (D4RL's
    level, ``MEDIUM_RETURN``; "in band" then means within 15% of it), else closest to 40% of the
    expert's return ("in band": inside ``medium_band`` of the expert's)."""
    if not curve:
        raise DmcError("the SAC run has no evaluations yet")
    best = max(curve, key=lambda r: r["return_mean"])
    if medium_return is None:
        rule, target = "40% of the expert", 0.4 * best["return_mean"]
        lo, hi = medium_band[0] * best["return_mean"], medium_band[1] * best["return_mean"]
    else:
        rule, target = f"D4RL's medium level {medium_return:g}", min(medium_return, best["return_mean"])
        lo, hi = 0.85 * medium_return, 1.15 * medium_return
    before = [r for r in curve if r["step"] <= best["step"]]
    medium = min(before, key=lambda r: abs(r["return_mean"] - target))
    seq = [r for r in curve if r["step"] <= medium["step"]]
    idx = np.unique(np.linspace(0, len(seq) - 1, min(replay_count, len(seq))).round().astype(int))
    return {"expert": best, "medium": medium, "replay": [seq[i] for i in idx], "medium_target": target,
            "medium_rule": rule, "medium_in_band": bool(lo <= medium["return_mean"] <= hi)}


def export_policies(run_dir: "str | Path", domain: str, dest: "str | Path | None" = None,
                    source_run: str | None = None) -> Path:
    """Write the chosen snapshots of a SAC run as safetensors and a card."""
    run_dir = Path(run_dir)
    d = get_domain(domain)
    dest = Path(dest) if dest else WEIGHTS / d.key
    dest.mkdir(parents=True, exist_ok=True)
    curve = [json.loads(line) for line in (run_dir / "curve.jsonl").read_text().splitlines() if line.strip()]
    config = json.loads((run_dir / "config.json").read_text())
    last = curve[-1]["step"] if curve else 0
    # A run restored from committed files keeps only some early snapshots: pick among those.
    curve = [r for r in curve if (run_dir / "snapshots" / f"step_{r['step']:08d}.msgpack").exists()]
    picks = pick_checkpoints(curve, medium_return=MEDIUM_RETURN.get(d.robot.name) if d.shift == "source" else None)
    chosen = {"expert": picks["expert"], "medium": picks["medium"]}
    if d.shift == "source":
        chosen.update({f"replay_{i:02d}": r for i, r in enumerate(picks["replay"])})
    for old in dest.glob("*.safetensors"):
        old.unlink()
    card = {"domain": d.key, "physics": config.get("physics", "native"),  # trained in; older runs: native
            "algorithm": "SAC (dmc.behavior.sac)", "seed": config["seed"],
            "network": {"hidden": config["hidden"], "layers": config["layers"], "critic": "twin, LayerNorm"},
            "batch": config["batch"], "utd": config["utd"], "lr": config["lr"], "warmup": config["warmup"],
            "training_steps": last, "fine_tuned_from": source_run,
            "evaluation": "deterministic (tanh of the mean), 10 episodes", "medium_in_band": picks["medium_in_band"],
            "medium_rule": picks["medium_rule"], "medium_target": picks["medium_target"],
            "checkpoints": {}}
    from dmc.behavior.sac import read_snapshot

    for name, row in chosen.items():
        tensors = actor_tensors(read_snapshot(run_dir / "snapshots" / f"step_{row['step']:08d}.msgpack"))
        with atomic_path(dest / f"{name}.safetensors") as tmp:
            save_file(tensors, str(tmp))
        card["checkpoints"][name] = {"step": row["step"], "return_mean": row["return_mean"],
                                     "return_std": row["return_std"]}
    write_text_atomic(dest / "card.json", json.dumps(card, indent=2))
    return dest


def policy_revision(domain: str) -> int:
    """The card's ``revision`` (1 when absent): bumped when a domain's bundled weights change, so that
    datasets cached under the old weights are not reused (``dmc.behavior.make.default_path``)."""
    return int(_card_or_empty(domain).get("revision", 1))


def replay_revision(domain: str) -> int:
    """The card's ``replay_revision`` (its ``revision`` when absent): bumped when the medium-replay
    sequence changes while the weights do not, so that only medium-replay datasets get new cache names."""
    card = _card_or_empty(domain)
    return int(card.get("replay_revision", card.get("revision", 1)))


def repick_medium(domain: str, medium_return: float, dest: "str | Path | None" = None) -> dict:
    """Re-pick a bundled medium among the checkpoints a card kept, by D4RL's medium level.

    For policies exported before their run's curve was committed: only the kept checkpoints
    (expert, medium, replay_NN) are candidates. The chosen one's weights become ``medium.safetensors``,
    the card records the rule and the old pick and its ``revision`` goes up by one. Returns the card."""
    d = get_domain(domain)
    folder = Path(dest) if dest else WEIGHTS / d.key
    card = json.loads((folder / "card.json").read_text())
    kept = {name: dict(row, name=name) for name, row in card["checkpoints"].items()}
    by_step = {}
    for name in sorted(kept, key=lambda n: (n == "medium", n)):  # a replay_NN names a step before "medium" does
        by_step.setdefault(kept[name]["step"], kept[name])
    picks = pick_checkpoints(sorted(by_step.values(), key=lambda r: r["step"]), medium_return=medium_return)
    if picks["expert"]["step"] != kept["expert"]["step"]:
        raise DmcError(f"{folder / 'card.json'}: the best kept checkpoint is {picks['expert']['name']}, "
                       f"not the card's expert; re-export the run instead")
    new = picks["medium"]
    tensors = load_file(str(folder / f"{new['name']}.safetensors"))
    old = card["checkpoints"]["medium"]
    with atomic_path(folder / "medium.safetensors") as tmp:
        save_file(tensors, str(tmp))
    card["checkpoints"]["medium"] = {k: new[k] for k in ("step", "return_mean", "return_std")}
    revision = int(card.get("revision", 1)) + 1
    if "replay_revision" in card:  # the medium-replay sequence may be trimmed anew: a name of its own again
        card["replay_revision"] = max(int(card["replay_revision"]) + 1, revision)
    card.update(revision=revision, medium_in_band=picks["medium_in_band"],
                medium_target=picks["medium_target"],
                medium_rule=picks["medium_rule"] + " among the card's kept checkpoints (repick_medium)",
                medium_before={**old, "rule": card.get("medium_rule", "40% of the expert")})
    write_text_atomic(folder / "card.json", json.dumps(card, indent=2))
    return card
