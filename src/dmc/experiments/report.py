"""Tables (CSV, Markdown, LaTeX), figures and one HTML page from run records: ``dmc report``.

Run records come from places that overlap: a sweep's ``results.jsonl`` (one line per run, failed
runs included), each run's ``<run>/result.json`` and the committed ``results/*.json``. They are
merged by (task, algo, profile, seed), later files winning, so pointing the report at a sweep
folder and at ``results/`` together counts each run once. The tables follow the paper's layout
(Table 1 gravity, Table 5 kinematic): source × target rows, algorithm columns, mean ± std over
seeds, the best per row in bold, a total row. Profiles are never mixed in one table: a demo-profile
score and a paper-profile score are different experiments, and a sum over both would mean nothing.
Beside them, rliable-style aggregates (``aggregates``; the statistics are ``dmc.experiments.aggregate``):
IQM and mean with stratified bootstrap CIs, the probability of improvement of DmC over each baseline and
performance profiles, per profile × shift and over all shifts (aggregate.csv, results.md, index.html).
"""

from __future__ import annotations

import csv
import hashlib
import html
import io
import json
import math
import os
import re
import subprocess
from functools import lru_cache
from itertools import combinations, groupby, product
from pathlib import Path

import numpy as np

from dmc.data.qualities import SHORT_OF
from dmc.errors import DmcError
from dmc.experiments import aggregate as agg
from dmc.experiments.algos import ALGOS
from dmc.experiments.tasks import parse_task
from dmc.names import ALLOWED, name_problem
from dmc.paths import RECORD_LIMIT, NotReadable, check_output, read_bounded, write_text_atomic

# the paper's column order and the display names, from the algorithm table
ALGO_ORDER = tuple(a.name for a in sorted((a for a in ALGOS.values() if a.paper_column is not None),
                                          key=lambda a: a.paper_column))
DISPLAY = {a.name: a.label for a in ALGOS.values()}
ROBOT_SHORT = {"ant": "Ant", "halfcheetah": "Half", "hopper": "Hopp", "walker2d": "Walker"}
SOURCE_ORDER = ("m", "me", "mr", "r", "e")  # the paper's row order; r and e are not in its tables
TARGET_ORDER = ("m", "me", "e", "r", "mr")
SHIFT_ORDER = ("gravity", "kinematic")
VARIANTS = ("last", "best")
# the aggregates' scores: the final policy over many episodes (the protocol's primary metric), the record's
# last and best evaluation, and the mean of its last five evaluations (where a record has them)
AGG_VARIANTS = ("final", "last", "best", "last5")
P_REFS = (("dmc", "p_dmc_gt"), ("dmc-robust", "p_robust_gt"))  # P(ref > X) is reported for these refs
ESTIMATOR_KEYS = {"estimator", "spearman", "auroc", "domain"}
CSV_FIELDS = ["profile", "task", "shift", "algo", "n_seeds", "seeds", "last_mean", "last_std", "best_mean", "best_std"]
AGGREGATE_FIELDS = ["profile", "scope", "variant", "algo", "n_tasks", "n_runs", "iqm", "iqm_lo", "iqm_hi", "mean",
                    "mean_lo", "mean_hi", *(f"{key}{end}" for _, key in P_REFS for end in ("", "_lo", "_hi"))]
PAIRWISE_FIELDS = ["profile", "scope", "variant", "algo",
                   *(f"{key}{end}" for _, key in P_REFS for end in ("", "_lo", "_hi", "_tasks"))]
ABBREVIATIONS = "Half=Halfcheetah, Hopp=Hopper, m=medium, me=medium-expert, mr=medium-replay, e=expert"


# ---- reading ---------------------------------------------------------------------------------------


RECORD_FILES = ("result.json", "results.jsonl")  # where every value is meant to be a run record
LINES_LIMIT = 10 * RECORD_LIMIT  # a .jsonl holds many records (a sweep's results.jsonl, ~10 KB a run)


def _key(rec: dict) -> tuple:
    seed = rec.get("seed")
    seed = int(seed) if isinstance(seed, str) and seed.isdigit() else seed  # "0" and 0 are one seed
    return (rec.get("task"), rec.get("algo"), rec.get("profile", "unknown"), seed)


def _is_failed(obj) -> bool:
    return isinstance(obj, dict) and obj.get("status") == "failed"


def _number_problem(value, what: str) -> str | None:
    if value is None:
        return f"{what} is null"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{what} is not a number ({value!r:.40})"
    if not math.isfinite(value):
        return f"{what} is not finite ({value})"
    return None


def _run_problem(obj: dict) -> str | None:
    """Why a would-be run record cannot be counted (None: it can)."""
    missing = [k for k in ("task", "algo", "seed") if k not in obj]
    if missing:
        return ", ".join(missing) + " missing"
    for k in ("task", "algo"):
        if not isinstance(obj[k], str) or not obj[k]:
            return f"{k} is not a name ({obj[k]!r:.40})"
    if isinstance(obj["seed"], bool) or not isinstance(obj["seed"], (int, str)):
        return f"seed is not an integer ({obj['seed']!r:.40})"
    if "profile" in obj and not isinstance(obj["profile"], str):
        return f"profile is not a name ({obj['profile']!r:.40})"
    if (problem := _names_problem(obj)) is not None:
        return problem
    if isinstance(obj["seed"], str) and not obj["seed"].isdigit():
        return "seed is not a whole number >= 0"  # the value is not repeated: the report renders reasons
    ns = obj.get("normalized_score")
    if ns is None and isinstance(obj.get("evaluation"), str) and obj["evaluation"].startswith("none"):
        return "a run on data with no simulator: nothing was evaluated, so it has no normalized score"
    if ns is None:
        return "normalized_score missing" if "normalized_score" not in obj else "normalized_score is null"
    if not isinstance(ns, dict):
        return f"normalized_score is not an object ({ns!r:.40})"
    for v in VARIANTS:
        if v not in ns:
            return f"normalized_score.{v} missing"
        if (p := _number_problem(ns[v], f"normalized_score.{v}")) is not None:
            return p
        if abs(ns[v]) > MAX_SCORE:
            return f"normalized_score.{v} is {ns[v]:.3g}, beyond any normalised return (|x| <= {MAX_SCORE:g})"
    if ns["best"] < ns["last"]:
        return f"normalized_score.best ({ns['best']:.4g}) is below .last ({ns['last']:.4g}): not a record dmc writes"
    return None


MAX_SCORE = 1e4  # a normalised score is 100 x a return over the expert's; 1e4 would be 100 experts


def _names_problem(obj: dict) -> str | None:
    """Why a record's task, algo, profile, physics or string seed cannot go into a report (None: they can).

    They are written as they are into results.md, results.tex and index.html, so each must be a plain name
    (``dmc.names.check_name``'s rule; a profile may carry one ``@physics``): ``<script>``, a ``](javascript:``
    link or ``\\input{...}`` never reaches a page. The reason leaves the value out, for the same reason."""
    for k in ("task", "algo", "profile", "physics", "seed"):
        value = obj.get(k)
        if value is None or (k == "seed" and not isinstance(value, str)):
            continue
        for part in value.split("@", 1) if k == "profile" and isinstance(value, str) else [value]:
            if (why := name_problem(part)) is not None:
                return f"{k} is not a valid name: {why}; a name may use {ALLOWED}"
    return None


def _curve_problem(curve) -> str | None:
    if curve is None:
        return None
    if not isinstance(curve, list):
        return "curve is not a list"
    for i, row in enumerate(curve):
        if not isinstance(row, dict):
            return f"curve[{i}] is not an object"
        for k in ("step", "normalized"):
            if k not in row:
                return f"curve[{i}].{k} missing"
            if (p := _number_problem(row[k], f"curve[{i}].{k}")) is not None:
                return p
        if i and row["step"] <= curve[i - 1]["step"]:  # a curve dmc writes has increasing steps
            return f"curve[{i}].step ({row['step']:g}) is not after curve[{i - 1}].step ({curve[i - 1]['step']:g})"
    return None


def _final_problem(fe) -> str | None:
    """Why a record's ``final_evaluation`` cannot be read (None: it can, or there is none)."""
    if fe is None:
        return None
    if not isinstance(fe, dict):
        return "final_evaluation is not an object"
    if (p := _number_problem(fe.get("episodes"), "final_evaluation.episodes")) is not None:
        return p
    for which in ("final", "best"):
        e = fe.get(which)
        if e is not None and not isinstance(e, dict):
            return f"final_evaluation.{which} is not an object"
        for k in ("normalized", "se", "length_mean") if e is not None else ():
            if (p := _number_problem(e.get(k), f"final_evaluation.{which}.{k}")) is not None:
                return p
    return None


_TAG = re.compile(r"\+([0-9a-f]{6})(?=@|$)")


def _setting(key: str, value) -> str:
    """One change as ``--set`` spells it: ``beta=0``, ``learner.beta=0`` (an overrides dict)."""
    if isinstance(value, dict):
        return "+".join(_setting(f"{key.split('_')[0]}.{k}", v) for k, v in sorted(value.items()))
    text = f"{value:g}" if isinstance(value, float) else value if isinstance(value, str) else json.dumps(value)
    return f"{key}={text}"


@lru_cache(maxsize=None)
def _spelled(tag: str, budgets_json: str) -> str | None:
    """The one or two budget fields whose change ``dmc.experiments.profiles.get_run_profile`` hashed into
    ``tag``, spelled out (``learner.beta=0``); None where none do or the spelling is not a name."""
    items = [(k, v) for k, v in sorted(json.loads(budgets_json).items()) if v != {}]
    for n in (1, 2):
        for combo in combinations(items, n):
            if hashlib.sha256(json.dumps(dict(combo), sort_keys=True, default=list).encode()).hexdigest()[:6] == tag:
                text = "+".join(_setting(k, v) for k, v in combo)
                return text if name_problem(text) is None else None
    return None


def _changes_label(rec: dict) -> dict:
    """A profile named by a hash of its changes (``cpu+7380db``) gets them spelled out instead
    (``cpu+learner.beta=0``), found in its budgets: a name that says what differs from the base profile."""
    profile, budgets = rec.get("profile"), rec.get("budgets")
    m = _TAG.search(profile) if isinstance(profile, str) and isinstance(budgets, dict) else None
    spelled = m and _spelled(m.group(1), json.dumps(budgets, sort_keys=True, default=str))
    return {**rec, "profile": f"{profile[:m.start()]}+{spelled}{profile[m.end():]}"} if spelled else rec


def _physics_label(rec: dict) -> dict:
    """A record made in other physics than the default gets ``<profile>@<physics>`` as its profile, so
    that its tables never mix with the default physics' (a record without ``physics`` is from before
    dmc.domains.PHYSICS existed: native)."""
    from dmc.domains.registry import DEFAULT_PHYSICS

    physics = rec.get("physics", "native") if "evaluation" not in rec else rec.get("physics")
    if physics in (None, DEFAULT_PHYSICS) or "@" in str(rec.get("profile", "")):
        return rec
    return {**rec, "profile": f"{rec.get('profile', 'unknown')}@{physics}"}


def _inputs(rec: dict) -> tuple:
    """A record's data: the sha256 of its source and target (None where unknown)."""
    inputs = rec.get("inputs") if isinstance(rec.get("inputs"), dict) else {}
    return inputs.get("source"), inputs.get("target")


def _short_inputs(rec: dict) -> str:
    """``_inputs`` for a message: the first 8 hex digits of each ("?" where unknown)."""
    return "source {}, target {}".format(*(str(h or "?")[:8] for h in _inputs(rec)))


def _defaults_label(rec: dict) -> dict:
    """A record of a named profile made before the profiles' current defaults (its budgets have no
    ``defaults``, ``dmc.experiments.profiles.DEFAULTS``) gets ``<name>-v2`` for the name's base, so the
    older defaults' runs never mix with today's under one name (``cpu`` -> ``cpu-v2``, ``cpu+f6522e``
    -> ``cpu-v2+f6522e``, ``cpu@native`` -> ``cpu-v2@native``)."""
    from dmc.experiments.profiles import PROFILES

    budgets, profile = rec.get("budgets"), str(rec.get("profile", ""))
    if not isinstance(budgets, dict):
        return rec
    cut = min([i for i in (profile.find("+"), profile.find("@")) if i >= 0], default=len(profile))
    if profile[:cut] not in PROFILES:
        return rec
    if "defaults" in budgets:
        return _diffusion_label(rec, profile, PROFILES[profile[:cut]])
    return {**rec, "profile": f"{profile[:cut]}-v2{profile[cut:]}"}


def _diffusion_label(rec: dict, profile: str, named) -> dict:
    """A record of a named profile (no ``+``) whose algorithm trains a diffusion model, made under another
    diffusion budget than the profile's today (the cpu denoiser trained 10k steps before the protocol's
    amendment of 2026-12-22), is named by that difference (``cpu+diffusion.train_steps=10000``), so its
    runs never mix with today's; an algorithm without a diffusion model keeps its name."""
    from dmc.experiments.algos import ALGOS

    algo = ALGOS.get(str(rec.get("algo")))
    had = rec["budgets"].get("diffusion_overrides")
    if "+" in profile or "@" in profile or algo is None or not algo.diffusion or not isinstance(had, dict):
        return rec
    now = named.diffusion_overrides
    diff = [f"diffusion.{k}={had.get(k)}" for k in sorted(set(had) | set(now)) if had.get(k) != now.get(k)]
    return {**rec, "profile": f"{profile}+{'+'.join(diff)}"} if diff else rec


def _estimator_rows(obj) -> list[dict] | None:
    """The rows of an estimator-vs-oracle file (a bare list of rows, or {"kind": "estimator-oracle", "rows"})."""
    if isinstance(obj, dict) and obj.get("kind") == "estimator-oracle":
        obj = obj.get("rows")
    if isinstance(obj, list) and obj and all(isinstance(r, dict) and ESTIMATOR_KEYS <= r.keys() for r in obj):
        return obj
    return None


def _files(path: Path) -> list[Path]:
    """A file as given; a folder's .json/.jsonl files, recursively, in path order.

    Hidden entries (``.venv``, ``.git``, the atomic writers' ``.name.tmp``) and W&B's ``wandb/``
    folders (its own JSON, possibly mid-write) are skipped: they hold no run records.
    """
    if not path.exists():
        raise DmcError(f"{path}: no such file or folder")
    if not path.is_dir():
        return [path]
    found = []
    for root, dirs, names in os.walk(path):
        dirs[:] = [d for d in dirs if not d.startswith(".") and d != "wandb"]
        found += [Path(root) / n for n in names if n.endswith((".json", ".jsonl")) and not n.startswith(".")]
    return sorted(found)


def _read(path: Path, skip) -> list[tuple[object, str]]:
    """The JSON values in a file, each with where it came from ("file" or "file:line"); what cannot be
    read goes to ``skip(where, reason)``."""
    try:  # only a regular file, of a bounded size: a FIFO or /dev/zero would hang the report or fill the memory
        text = read_bounded(path, LINES_LIMIT if path.suffix == ".jsonl" else RECORD_LIMIT).decode()
    except NotReadable as e:
        skip(str(path), e.reason)
        return []
    except (OSError, UnicodeDecodeError) as e:
        skip(str(path), f"cannot read ({e})")
        return []
    if path.suffix != ".jsonl":
        try:
            return [(json.loads(text), str(path))]
        except json.JSONDecodeError as e:
            skip(str(path), f"invalid JSON at line {e.lineno} ({e.msg})")
            return []
    values, lines = [], text.split("\n")
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            values.append((json.loads(line), f"{path}:{i}"))
        except json.JSONDecodeError as e:
            if i == len(lines):  # no newline after it: a writer killed mid-line, not a corrupt file
                skip(f"{path}:{i}", "torn final line (a run killed mid-write?)")
            else:
                skip(f"{path}:{i}", f"invalid JSON ({e.msg})")
    return values


def load_records(paths) -> tuple[list[dict], list[dict], list[dict], list[dict]]:
    """Run records, estimator rows, failed-run lines and skipped records from files and folders:
    ``(runs, estimators, failed, skipped)``.

    ``paths`` mixes folders (searched recursively for ``*.json`` and ``*.jsonl``), ``.jsonl`` and
    ``.json`` files. Runs are deduplicated by (task, algo, profile, seed): a later file (argument
    order, then path order inside a folder, then line order) overrides an earlier one. A failed
    line is kept only while no successful record of the same run exists, so a rerun that worked
    clears it. Estimator rows are deduplicated by (domain, estimator). Every returned dict carries
    ``"_from"``, the file (and line) it was read from.

    A record that cannot be counted is never dropped silently, and never fails the others: it goes to
    ``skipped`` as ``{"from": "file[:line]", "reason": "normalized_score.best missing"}`` (invalid JSON,
    not a JSON object, a run record with a key missing or a score null or not a number, a torn last
    line). A record is only skipped, never overridden by what replaced it: an earlier good record of the
    same run still counts. A run whose ``curve`` is malformed keeps its scores, loses its curve, and is
    listed too. JSON in a folder that is no run record (curve rows in ``metrics.jsonl``, configs,
    manifests) is ignored, except in ``result.json`` / ``results.jsonl``, where everything is meant to be
    a run record; a file named on its own must be a run record or estimator rows.
    """
    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    runs, failed, estimators, skipped = {}, {}, {}, []

    def skip(where: str, reason: str) -> None:
        skipped.append({"from": where, "reason": reason})

    for arg in map(Path, paths):
        for f in _files(arg):
            named = f == arg and f.suffix != ".jsonl"
            for obj, where in _read(f, skip):
                if _is_failed(obj):
                    if (problem := _names_problem(obj)) is not None:  # its names go into 'Failed runs'
                        skip(where, problem)
                        continue
                    try:
                        failed[_key(obj)] = {**obj, "_from": where}
                    except TypeError:  # an unhashable task/algo/seed
                        skip(where, "a failed-run line whose task, algo or seed is not a name")
                    continue
                if (rows := _estimator_rows(obj)) is not None:
                    for i, r in enumerate(rows):
                        problem = _number_problem(r["spearman"], f"rows[{i}].spearman") or \
                            _number_problem(r["auroc"], f"rows[{i}].auroc")
                        if not (isinstance(r["domain"], str) and isinstance(r["estimator"], str)):
                            problem = f"rows[{i}]: domain or estimator is not a name"
                        elif bad := [k for k in ("domain", "estimator") if name_problem(r[k])]:
                            problem = f"rows[{i}]: {bad[0]} is not a valid name: {name_problem(r[bad[0]])}"
                        if problem:
                            skip(where, problem)
                        else:
                            estimators[(r["domain"], r["estimator"])] = {**r, "_from": where}
                    continue
                if not isinstance(obj, dict):
                    skip(where, f"not a JSON object (a {type(obj).__name__})")
                    continue
                if "normalized_score" not in obj and f.name not in RECORD_FILES:
                    if named:
                        skip(where, "neither a run record (keys task, algo, seed, normalized_score.last/best) "
                                    "nor estimator rows (keys estimator, spearman, auroc, domain)")
                    continue  # a config, a manifest, a curve row: not a record
                if (problem := _run_problem(obj)) is not None:
                    skip(where, problem)
                    continue
                if (problem := _curve_problem(obj.get("curve"))) is not None:
                    skip(where, f"{problem}: left out of the learning curves (its scores are counted)")
                    obj = {k: v for k, v in obj.items() if k != "curve"}
                if (problem := _final_problem(obj.get("final_evaluation"))) is not None:
                    skip(where, f"{problem}: its many-episode scores are left out (its other scores are counted)")
                    obj = {k: v for k, v in obj.items() if k != "final_evaluation"}
                obj = _defaults_label(_physics_label(_changes_label(obj)))
                earlier = runs.get(_key(obj))
                if earlier is not None and _inputs(earlier) != _inputs(obj):
                    # the same run's name, made from other data: not the same run, so never silently one row
                    skip(earlier["_from"], f"same task, algorithm, profile and seed as {where} but made from other "
                                           f"inputs ({_short_inputs(earlier)} against {_short_inputs(obj)}): {where}, the later "
                                           f"argument, is the one reported")
                runs[_key(obj)] = {**obj, "_from": where}
    if not (runs or failed or estimators):
        why = "".join(f"\n  {s['from']}: {s['reason']}" for s in skipped)
        raise DmcError("no run records or estimator rows in " + ", ".join(map(str, paths))
                       + " (folders are searched recursively for result.json, *.jsonl and *.json)"
                       + (f"; skipped:{why}" if why else ""))
    return (list(runs.values()), list(estimators.values()), [r for k, r in failed.items() if k not in runs],
            skipped)


# ---- summarising -----------------------------------------------------------------------------------


@lru_cache(maxsize=None)
def _task_info(task: str) -> dict:
    """Shift, the paper's row labels ("Hopp-m", "me") and sort key; a name parse_task rejects sorts last."""
    try:
        t = parse_task(task)
    except DmcError:
        return {"shift": "other", "source": task, "target": "", "order": (1, task)}
    sq, tq = SHORT_OF[t.source_quality], SHORT_OF[t.target_quality]
    robot = ROBOT_SHORT.get(t.robot, t.robot)
    return {"shift": t.shift, "source": f"{robot}-{sq}", "target": tq,
            "order": (0, robot, SOURCE_ORDER.index(sq), TARGET_ORDER.index(tq))}


def _algo_key(algo: str) -> tuple:
    return (0, ALGO_ORDER.index(algo), "") if algo in ALGO_ORDER else (1, 0, algo)


def _shift_key(shift: str) -> tuple:
    return (SHIFT_ORDER.index(shift), "") if shift in SHIFT_ORDER else (len(SHIFT_ORDER), shift)


def _seed_key(seed) -> tuple:
    return (0, seed, "") if isinstance(seed, int) else (1, 0, str(seed))


def _groups(runs: list[dict]) -> list[tuple[tuple, list[dict]]]:
    """The runs by (profile, task, algo), in table order, each group's records in seed order."""
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r.get("profile", "unknown"), r["task"], r["algo"]), []).append(r)
    order = sorted(groups, key=lambda k: (k[0], _shift_key(_task_info(k[1])["shift"]), _task_info(k[1])["order"],
                                          _algo_key(k[2])))
    return [(k, sorted(groups[k], key=lambda r: _seed_key(r["seed"]))) for k in order]


def summarize(runs: list[dict]) -> list[dict]:
    """One row per (profile, task, algo), in table order: the seeds, and mean ± population std (ddof=0)
    of the last and best normalized scores. These are the rows of results.csv."""
    rows = []
    for (profile, task, algo), recs in _groups(runs):
        row = {"profile": profile, "task": task, "shift": _task_info(task)["shift"], "algo": algo,
               "n_seeds": len(recs), "seeds": ";".join(str(r["seed"]) for r in recs)}
        for v in VARIANTS:
            x = np.array([float(r["normalized_score"][v]) for r in recs])
            row[f"{v}_mean"], row[f"{v}_std"] = float(x.mean()), float(x.std())
        rows.append(row)
    return rows


def _tables(summary: list[dict]) -> list[dict]:
    """The paper-layout tables as data the renderers share: one per (profile, shift, variant).

    The total is a sum of per-task means, so it only compares algorithms fairly over tasks where
    every one of them has a result; other tasks still get their row but stay out of the total.
    """
    tables = []
    for (profile, shift), group in groupby(summary, key=lambda r: (r["profile"], r["shift"])):
        group = list(group)
        algos = sorted({r["algo"] for r in group}, key=_algo_key)
        tasks = list(dict.fromkeys(r["task"] for r in group))  # summary is already in row order
        cell = {(r["task"], r["algo"]): r for r in group}
        complete = [t for t in tasks if all((t, a) in cell for a in algos)]
        seeds = {r["n_seeds"] for r in group}
        n_seeds = seeds.pop() if len(seeds) == 1 else None  # None: the count differs, so each cell shows its n
        for v in VARIANTS:
            rows = []
            for t in tasks:
                cells = {a: (cell[t, a][f"{v}_mean"], cell[t, a][f"{v}_std"], cell[t, a]["n_seeds"])
                         for a in algos if (t, a) in cell}
                top = max(m for m, _, _ in cells.values())
                rows.append({"task": t, "source": _task_info(t)["source"], "target": _task_info(t)["target"],
                             "cells": cells, "bold": {a for a, (m, _, _) in cells.items() if m == top}})
            totals = {a: sum(cell[t, a][f"{v}_mean"] for t in complete) for a in algos} if complete else {}
            tables.append({"profile": profile, "shift": shift, "variant": v, "algos": algos, "rows": rows,
                           "totals": totals, "n_complete": len(complete), "n_tasks": len(tasks),
                           "seeds": n_seeds})
    return tables


def _compared(tasks_of: dict[str, set]) -> tuple[list[str], list[str]]:
    """The algorithms an aggregate compares and those it leaves out: all of them while some task has a record
    of every one; otherwise algorithms are dropped one at a time (the one whose removal leaves the most
    shared tasks; ties: the one with fewer tasks, then the later in column order) until one does."""
    kept = sorted(tasks_of, key=_algo_key)

    def shared(algos) -> set:
        return set.intersection(*(tasks_of[a] for a in algos)) if algos else set()

    while kept and not shared(kept):
        drop = max(kept, key=lambda a: (len(shared([b for b in kept if b != a])), -len(tasks_of[a]), _algo_key(a)))
        kept.remove(drop)
    return kept, sorted(set(tasks_of) - set(kept), key=_algo_key)


def _separated(rows: list[dict], stat: str) -> str | None:
    """The algorithm with the best ``stat`` if its CI lies wholly above the next-best one's, else None.

    Both need two or more runs on every task: a task with one run has nothing to resample, so its interval
    is a point however noisy that run is, and two such points never overlap."""
    if len(rows) < 2:
        return None
    first, second = sorted(rows, key=lambda r: -r[stat])[:2]
    if min(first["min_runs"], second["min_runs"]) < 2:
        return None
    return first["algo"] if first[stat] > second[stat] and first[f"{stat}_lo"] > second[f"{stat}_hi"] else None


def score(rec: dict, variant: str) -> float | None:
    """A run's score under ``variant`` (``AGG_VARIANTS``): its record's last or best evaluation, its final
    policy over many episodes, or the mean of its last five evaluations; None where the record has none."""
    if variant in VARIANTS:
        return float(rec["normalized_score"][variant])
    if variant == "final":
        e = (rec.get("final_evaluation") or {}).get("final")
        return None if e is None else float(e["normalized"])
    curve = rec.get("curve") or []
    return float(np.mean([r["normalized"] for r in curve[-5:]])) if len(curve) >= 5 else None


def _pairwise(by: dict[tuple, list[float]], reps: int, seed: int) -> list[dict]:
    """P(ref > X) for each ref of ``P_REFS`` with runs here and every other algorithm X, each pair on the tasks
    both have (the protocol's rule where an algorithm lacks a task), with its 95% CI and those tasks' count."""
    tasks_of: dict[str, list] = {}
    for t, a in by:
        tasks_of.setdefault(a, []).append(t)
    refs = [(ref, key) for ref, key in P_REFS if ref in tasks_of]
    rows = []
    for a in sorted(tasks_of, key=_algo_key):
        row = {"algo": a}
        for ref, key in refs:
            both = sorted(t for t in tasks_of[ref] if (t, a) in by) if a != ref else []
            row[key] = (agg.probability_of_improvement_ci([np.array(by[t, ref]) for t in both],
                                                          [np.array(by[t, a]) for t in both], reps=reps, seed=seed)
                        if both else None)
            row[f"{key}_tasks"] = len(both)
        if any(row[key] is not None for _, key in refs):
            rows.append(row)
    return rows


def aggregates(runs: list[dict], reps: int = agg.DEFAULT_REPS, seed: int = 0,
               algos: "tuple[str, ...] | None" = None) -> list[dict]:
    """rliable-style aggregates (``dmc.experiments.aggregate``), one per (profile, scope, variant); scope is
    each shift and "overall" (all of the profile's tasks), variant each of ``AGG_VARIANTS`` that some of the
    runs have (see ``score``).

    An aggregate covers the tasks where every compared algorithm has a record (the rule of the tables'
    totals), each run (seed) one sample; an algorithm that would leave no such task is left out (see
    ``_compared``) and named in ``"dropped"``. Every row has n_tasks, n_runs, the IQM and the mean with
    their 95% CIs and, when "dmc" ("dmc-robust") is compared, P(dmc > algo) as "p_dmc_gt" (P(dmc-robust > algo)
    as "p_robust_gt") with its CI (None on its own row);
    ``"bold"`` names the algorithm whose IQM (mean) CI lies above the next-best one's (see ``_separated``),
    or None; ``"min_runs"`` is an algorithm's fewest runs on one task; ``"taus"``
    and each row's ``"profile"`` (fraction of runs > τ, lo, hi) are the performance profile. Every
    statistic draws its ``reps`` resamples from ``np.random.default_rng(seed)`` afresh, so an algorithm's
    numbers do not depend on which others are in the report.
    ``algos``: where given, only these algorithms enter the aggregate (the protocol's; the others are named in
    ``"not_aggregated"``); ``"pairwise"`` (see ``_pairwise``) still covers every algorithm of the scope.
    """
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        profile = r.get("profile", "unknown")
        groups.setdefault((profile, _task_info(r["task"])["shift"]), []).append(r)
        groups.setdefault((profile, "overall"), []).append(r)
    order = sorted(groups, key=lambda k: (k[0], k[1] == "overall", _shift_key(k[1])))
    out = []
    for (profile, scope), v in product(order, AGG_VARIANTS):
        by: dict[tuple, list[float]] = {}
        for r in sorted(groups[profile, scope], key=lambda r: _seed_key(r["seed"])):
            if (x := score(r, v)) is not None:
                by.setdefault((r["task"], r["algo"]), []).append(x)
        tasks = sorted({t for t, _ in by}, key=lambda t: (_shift_key(_task_info(t)["shift"]), _task_info(t)["order"]))
        tasks_of: dict[str, set] = {}
        for t, a in by:
            if algos is None or a in algos:
                tasks_of.setdefault(a, set()).add(t)
        outside = sorted({a for _, a in by} - set(tasks_of), key=_algo_key)
        compared, dropped = _compared(tasks_of)
        complete = [t for t in tasks if compared and all((t, a) in by for a in compared)]
        if not complete:
            continue
        scores = {a: [np.array(by[t, a]) for t in complete] for a in compared}
        taus = agg.tau_grid([x for s in scores.values() for x in s])
        rows = []
        for a in compared:
            est = agg.interval_estimates(scores[a], reps=reps, seed=seed)
            row = {"algo": a, "n_tasks": len(complete), "n_runs": sum(len(x) for x in scores[a]),
                   "min_runs": min(len(x) for x in scores[a])}
            for stat in ("iqm", "mean"):
                row[stat], row[f"{stat}_lo"], row[f"{stat}_hi"] = est[stat]
            for ref, key in P_REFS:
                row[key] = (agg.probability_of_improvement_ci(scores[ref], scores[a], reps=reps, seed=seed)
                            if ref in compared and a != ref else None)
            row["profile"] = agg.performance_profile(scores[a], taus, reps=reps, seed=seed)
            rows.append(row)
        out.append({"profile": profile, "scope": scope, "variant": v, "algos": compared, "dropped": dropped,
                    "not_aggregated": outside, "pairwise": _pairwise(by, reps, seed),
                    "tasks": complete, "left_out_tasks": [t for t in tasks if t not in complete],
                    "rows": rows, "taus": taus, "reps": reps, "seed": seed,
                    "bold": {stat: _separated(rows, stat) for stat in ("iqm", "mean")}})
    return out


def _p_fields(key: str, p) -> dict:
    """A P(ref > X), (p, lo, hi) or None, as CSV fields: key, key_lo, key_hi ("" where there is none)."""
    return {f"{key}{end}": x for end, x in zip(("", "_lo", "_hi"), p or ("",) * 3)}


def _p_text(p) -> str:
    return "–" if p is None else "{:.2f} [{:.2f}, {:.2f}]".format(*p)


def _aggregate_csv(aggs: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=AGGREGATE_FIELDS, lineterminator="\n")
    writer.writeheader()
    for g in aggs:
        for r in g["rows"]:
            ps = {k: x for _, key in P_REFS for k, x in _p_fields(key, r[key]).items()}
            writer.writerow({"profile": g["profile"], "scope": g["scope"], "variant": g["variant"],
                             **{k: r[k] for k in AGGREGATE_FIELDS[3:12]}, **ps})
    return buf.getvalue()


def _pairwise_csv(aggs: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=PAIRWISE_FIELDS, lineterminator="\n")
    writer.writeheader()
    for g in aggs:
        for r in g.get("pairwise") or []:
            ps = {}
            for _, key in P_REFS:
                ps.update(_p_fields(key, r.get(key)), **{f"{key}_tasks": r.get(f"{key}_tasks", "")})
            writer.writerow({"profile": g["profile"], "scope": g["scope"], "variant": g["variant"], "algo": r["algo"],
                             **ps})
    return buf.getvalue()


@lru_cache(maxsize=1)
def paper_tables() -> dict:
    """The paper's Table 1 (gravity) and Table 5 (kinematic), {shift: {"tasks": {task: {algo: [mean, std]}}}},
    extracted from its LaTeX by bench/extract_paper_tables.py (1M steps, 5 seeds)."""
    return json.loads((Path(__file__).parent / "paper_tables.json").read_text())["tables"]


def _order(means: dict[str, float]) -> str:
    return " > ".join(DISPLAY.get(a, a) for a in sorted(means, key=lambda a: -means[a]))


def paper_comparison(summary: list[dict]) -> list[dict]:
    """For each (profile, task) the paper has: our means beside the paper's, and how many algorithm pairs
    are ordered the same way (the question is the direction and the ordering, not the absolute
    level: our budgets are far below the paper's 1M steps)."""
    paper = {t: row for table in paper_tables().values() for t, row in table["tasks"].items()}
    out = []
    for (profile, task), group in groupby(summary, key=lambda r: (r["profile"], r["task"])):
        if task not in paper:
            continue
        group = [r for r in group if r["algo"] in paper[task]]
        if not group:
            continue
        theirs = {r["algo"]: paper[task][r["algo"]][0] for r in group}
        row = {"profile": profile, "task": task, "paper": theirs, "paper_order": _order(theirs)}
        pairs = [(a, b) for i, a in enumerate(theirs) for b in list(theirs)[i + 1:]]
        for v in VARIANTS:
            ours = {r["algo"]: r[f"{v}_mean"] for r in group}
            agree = sum(np.sign(ours[a] - ours[b]) == np.sign(theirs[a] - theirs[b]) for a, b in pairs)
            row[v] = {"means": ours, "order": _order(ours), "pairs_agree": int(agree), "pairs": len(pairs)}
        out.append(row)
    return out


def _comparison_rows(comp: list[dict]) -> list[list[str]]:
    rows = []
    for c in comp:
        cells = "; ".join(f"{DISPLAY.get(a, a)} {c['last']['means'][a]:.1f} / {c['best']['means'][a]:.1f} / {m:.1f}"
                          for a, m in c["paper"].items())
        rows.append([c["profile"], c["task"], cells, c["last"]["order"], c["best"]["order"], c["paper_order"],
                     f"{c['last']['pairs_agree']}/{c['last']['pairs']}", f"{c['best']['pairs_agree']}/{c['best']['pairs']}"])
    return rows


COMPARISON_HEADER = ["Profile", "Task", "ours last / ours best / paper", "order (ours, last)", "order (ours, best)",
                     "order (paper)", "pairs agreeing (last)", "pairs agreeing (best)"]
COMPARISON_NOTE = ("The paper's numbers are its Tables 1 and 5 (1M training steps, 5 seeds); ours are the "
                   "profile's budgets and seeds above. A pair agrees when both order the two algorithms the same way.")


# ---- rendering -------------------------------------------------------------------------------------


VARIANT_LABELS = {
    "last": "last evaluation",
    # the DmC paper's tables are this: each seed's best of ~100 evaluations, averaged over seeds
    "best": "best evaluation (the paper's metric: mean over seeds of each seed's best)",
}


def _title(t: dict) -> str:
    return f"Profile {t['profile']}: {t['shift']} shift, {VARIANT_LABELS.get(t['variant'], t['variant'])}"


def _notes(t: dict, pm: str) -> tuple[str, str]:
    """The caption (what a cell is) and the footnote (what the total covers) of a table."""
    over = _n(t["seeds"], "seed") if t["seeds"] else "the seeds (their number n shown in each cell)"
    caption = (f"Normalized score in the target domain at the {t['variant']} evaluation, mean {pm} std over {over}; "
               f"std is the population std (ddof=0). The best per row (by mean) is bold.")
    if t["variant"] == "best":
        caption += (" This is the metric of the paper's tables (each seed's best evaluation, averaged over seeds); "
                    "the paper takes the best of ~100 evaluations over 1M steps, ours of fewer, so ours is lower "
                    "for the same policy quality.")
    footnote = (f"Total Score: sum of the per-task means over the {t['n_complete']} of {_n(t['n_tasks'], 'task')} "
                "where every algorithm shown has a result.")
    return caption, footnote


def _n(count: int, word: str) -> str:
    return f"{count} {word}{'' if count == 1 else 's'}"


def _grid(t: dict, pm: str, bold, esc, missing: str = "–") -> tuple[list[str], list[list[str]], list[str] | None]:
    """Header, body and total row of a table as strings, in one markup (``pm``, ``bold``, ``esc``)."""
    header = ["Source", "Target", *(esc(DISPLAY.get(a, a)) for a in t["algos"])]
    body = []
    for row in t["rows"]:
        cells = []
        for a in t["algos"]:
            if a not in row["cells"]:
                cells.append(missing)
                continue
            m, s, n = row["cells"][a]
            text = f"{m:.1f}{pm}{s:.1f}" + ("" if t["seeds"] else f" (n={n})")
            cells.append(bold(text) if a in row["bold"] else text)
        body.append([esc(row["source"]), esc(row["target"]), *cells])
    total = None
    if t["totals"]:
        top = max(t["totals"].values())
        total = ["Total Score", "", *(bold(f"{x:.1f}") if x == top else f"{x:.1f}" for x in t["totals"].values())]
    return header, body, total


AGGREGATE_HEADING = "Aggregate (IQM and mean, stratified bootstrap 95% CI)"


def _aggregate_note(aggs: list[dict]) -> str:
    reps, seed = aggs[0]["reps"], aggs[0]["seed"]
    return ("In the style of rliable (Agarwal et al. 2021): each table aggregates one profile's runs over the tasks "
            "where every algorithm shown has a record (the rule of the Total Score), one sample per run (seed). "
            "IQM: the interquartile mean, the mean of the middle 50% of all runs × tasks; mean: the mean over tasks "
            "of the per-task means; where the tasks' seed counts differ, every task weighs the same. Scores: the final "
            "policy over many episodes where the records have it, the last and the best of the evaluations during "
            "training, the mean of the last five. P(DmC > X) (and P(dmc-robust > X)): per "
            "task, the probability that a DmC run scores above an X run (ties count ½), averaged over the tasks. "
            f"Intervals: 95% percentile intervals of {reps} stratified bootstrap resamples (every task's runs redrawn "
            f"with replacement from that task's runs only; seed {seed}). The best IQM, and separately the best mean, "
            "is bold only where its interval does not overlap the interval of the next-best one; overlapping "
            "intervals mean these runs do not tell the two apart. Nothing is bold where either of the two has a "
            "single run on some task: one run has no spread to resample, so its interval shrinks to a point. "
            "Where some algorithm lacks a task, a pairwise table follows the aggregate: P(DmC > X) and "
            "P(dmc-robust > X) for every algorithm X, each on the tasks both have.")


AGG_LABELS = {"final": "final policy over many episodes", "last": "last evaluation", "best": "best evaluation",
              "last5": "mean of the last five evaluations"}


def _agg_title(g: dict) -> str:
    scope = "overall (all shifts)" if g["scope"] == "overall" else f"{g['scope']} shift"
    return f"Aggregate: profile {g['profile']}, {scope}, {AGG_LABELS[g['variant']]}"


def _agg_caption(g: dict) -> str:
    n = len(g["tasks"]) + len(g["left_out_tasks"])
    text = f"Over {len(g['tasks'])} of {_n(n, 'task')}"
    if g["left_out_tasks"]:
        names = g["left_out_tasks"]
        text += (" (left out, not every algorithm has a record: " + ", ".join(names[:8])
                 + (f" and {len(names) - 8} more" if len(names) > 8 else "") + ")")
    text += "."
    if g["dropped"]:
        text += (" Left out: " + ", ".join(DISPLAY.get(a, a) for a in g["dropped"])
                 + " (no task with a record of every other algorithm shown).")
    if g.get("not_aggregated"):
        text += (" Not aggregated (no aggregate claim rests on them; their pairwise comparisons follow): "
                 + ", ".join(DISPLAY.get(a, a) for a in g["not_aggregated"]) + ".")
    return text


PAIRWISE_NOTE = ("Each comparison on every task where both algorithms have a record (the number of tasks in "
                 "brackets), so a pair is not limited to the tasks every algorithm has; same statistic and "
                 "resampling as above.")


def _pairwise_grid(g: dict, esc) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the pairwise table: algorithm X, then P(ref > X) [CI] (tasks) for each ref."""
    rows = g.get("pairwise") or []
    refs = [(ref, key) for ref, key in P_REFS if any(f"{key}_tasks" in r for r in rows)]
    header = [esc(h) for h in ["Algorithm X"] + [f"P({DISPLAY.get(ref, ref)} > X) [95% CI] (tasks)" for ref, _ in refs]]
    body = [[esc(DISPLAY.get(r["algo"], r["algo"]))]
            + [_p_text(r[key]) + ("" if r[key] is None else f" ({r[f'{key}_tasks']})") for _, key in refs]
            for r in sorted(rows, key=lambda r: _page_key(r["algo"]))]
    return header, body


def _pairwise_shown(g: dict) -> bool:
    """Whether an aggregate gets its pairwise table: not where it would only repeat the aggregate's P columns
    (every pair compared there, on the aggregate's tasks)."""
    rows = g.get("pairwise") or []
    return any(r["algo"] not in g["algos"]
               or any(r.get(f"{key}_tasks", 0) not in (0, len(g["tasks"])) for _, key in P_REFS) for r in rows)


def _pairwise_title(g: dict) -> str:
    return _agg_title(g).replace("Aggregate: ", "Pairwise, on the tasks both have: ", 1)


def _pairwise_lines(g: dict, heading: str) -> list[str]:
    """The pairwise table under an aggregate, in Markdown (see ``_pairwise_shown``)."""
    if not _pairwise_shown(g):
        return []
    header, body = _pairwise_grid(g, _md_esc)
    return [f"{heading} {_pairwise_title(g)}", "", PAIRWISE_NOTE, ""] + _md_rows(header, body) + [""]


def _agg_grid(g: dict, bold, esc) -> tuple[list[str], list[list[str]]]:
    """Header and rows of an aggregate table: algorithm, runs, IQM [CI], mean [CI] (and P(DmC > algorithm) [CI],
    P(dmc-robust > algorithm) [CI])."""
    refs = [(ref, key) for ref, key in P_REFS if ref in g["algos"] and len(g["algos"]) > 1]
    header = [esc(h) for h in ["Algorithm", "Runs", "IQM [95% CI]", "Mean [95% CI]"]
              + [f"P({DISPLAY.get(ref, ref)} > algorithm) [95% CI]" for ref, _ in refs]]
    body = []
    for r in g["rows"]:
        cells = [esc(DISPLAY.get(r["algo"], r["algo"])), str(r["n_runs"])]
        for stat in ("iqm", "mean"):
            text = f"{r[stat]:.1f} [{r[f'{stat}_lo']:.1f}, {r[f'{stat}_hi']:.1f}]"
            cells.append(bold(text) if g["bold"][stat] == r["algo"] else text)
        cells += [_p_text(r[key]) for _, key in refs]
        body.append(cells)
    return header, body


def _md_esc(s) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def _md_rows(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|",
            *("| " + " | ".join(r) + " |" for r in rows)]


def _tex_esc(s) -> str:
    return re.sub(r"([&%$#_{}])", r"\\\1", str(s))


def budgets(runs: list[dict]) -> dict[str, dict]:
    """Per profile: each budget field's value (or sorted distinct values where runs disagree), and the
    data files the runs read; a table is only as meaningful as the budgets behind it."""
    out: dict[str, dict] = {}
    for r in runs:
        p = out.setdefault(r.get("profile", "unknown"), {"fields": {}, "data": set()})
        algo = ALGOS.get(str(r.get("algo")))  # a run without a denoiser spent no diffusion budget
        unused = () if algo is None or algo.diffusion else ("diffusion", "diffusion_overrides")
        for k, v in (r.get("budgets") or {}).items():
            if k not in unused:
                p["fields"].setdefault(k, set()).add(json.dumps(v, sort_keys=True))
        for k in ("source_file", "target_file"):
            if r.get(k):  # the file's name and content hash: paths differ between machines, bytes don't
                role = k.split("_")[0]
                sha = (r.get("inputs") or {}).get(role)
                p["data"].add(f"{role}: {Path(r[k]).name}" + (f" (sha256 {sha[:12]})" if sha else ""))
    return {prof: {"fields": {k: sorted(v) for k, v in p["fields"].items()}, "data": sorted(p["data"])}
            for prof, p in out.items()}


def _budget_lines(b: dict) -> list[str]:
    fields = ", ".join(f"{k} {v[0]}" if len(v) == 1 else f"{k} (differs: {' / '.join(v)})"
                       for k, v in b["fields"].items())
    lines = [f"Budgets: {fields}." if fields else "Budgets: not recorded."]
    if b["data"]:
        lines += ["", "Data: " + "; ".join(f"`{d}`" for d in b["data"]) + "."]
    return lines + [""]


def _problem_lines(failed, skipped) -> list[str]:
    """The failed runs and the skipped records, listed: what a report did not count is never dropped silently."""
    lines = []
    if failed:
        lines += [f"## Failed runs ({len(failed)})", ""]
        lines += _md_rows(["Task", "Algo", "Profile", "Seed", "Error", "From"],
                          [[_md_esc(c) for c in _failed_cells(r)] for r in failed]) + [""]
    if skipped:
        lines += [f"## Skipped records ({len(skipped)})", "",
                  "Read but not counted: each file (and line) and why.", ""]
        lines += _md_rows(["From", "Reason"], [[_md_esc(s["from"]), _md_esc(s["reason"])] for s in skipped]) + [""]
    return lines


def _markdown(tables, estimators, failed, runs, paths, figures, comparison=(), intro: str = "", skipped=(),
              aggs=(), title: str = "# dmc report") -> str:
    """Every table of every profile: results.md, and the archive of older profiles (``write_report``)."""
    profiles = sorted({r.get("profile", "unknown") for r in runs})
    lines = [title, "",
             f"{_n(len(runs), 'run')} ({_n(len({r['task'] for r in runs}), 'task')}, "
             f"{_n(len({r['algo'] for r in runs}), 'algorithm')}, "
             f"profiles: {', '.join(profiles) or 'none'}) read from {', '.join(map(str, paths))}. "
             f"{_n(len(failed), 'failed run')} skipped" + (" (listed under 'Failed runs')." if failed else "."),
             *([f"{_n(len(skipped), 'skipped record')} (listed under 'Skipped records')."]
               if skipped else []),
             f"Rows: {ABBREVIATIONS}.", ""]
    if intro:
        lines += [intro.strip(), ""]
    profile, spent = None, budgets(runs)
    for t in tables:
        if t["profile"] != profile:
            profile = t["profile"]
            lines += [f"## Profile {profile}", ""] + _budget_lines(spent.get(profile, {"fields": {}, "data": []}))
        caption, footnote = _notes(t, "±")
        header, body, total = _grid(t, "±", lambda s: f"**{s}**", _md_esc)
        lines += [f"### {_title(t)}", "", caption, ""]
        lines += _md_rows(header, body + ([[f"{total[0]}¹", *total[1:]]] if total else [])) + [""]
        lines += [f"¹ {footnote}", ""]
    many = many_episode_rows(runs)
    if many:
        lines += [f"## {MANY_HEADING}", "", MANY_NOTE, ""]
        lines += _md_rows(MANY_HEADER, [[_md_esc(c) for c in _many_cells(r)] for r in many]) + [""]
    if aggs:
        lines += [f"## {AGGREGATE_HEADING}", "", _aggregate_note(aggs), ""]
        for g in aggs:
            header, body = _agg_grid(g, lambda s: f"**{s}**", _md_esc)
            lines += [f"### {_agg_title(g)}", "", _agg_caption(g), ""] + _md_rows(header, body) + [""]
            lines += _pairwise_lines(g, "####")
    if comparison:
        lines += ["## Against the paper", "", COMPARISON_NOTE, ""]
        lines += _md_rows(COMPARISON_HEADER, [[_md_esc(c) for c in r] for r in _comparison_rows(comparison)]) + [""]
    if estimators:
        lines += ["## Gap estimators vs the simulator oracle", "",
                  "Spearman correlation of each estimator's gap score with the simulator-oracle gap, and its "
                  "AUROC at flagging the transitions with the largest oracle gap.", ""]
        lines += _md_rows(["Domain", "Estimator", "Spearman", "AUROC", "Used by", "N source", "N target"],
                          [[_md_esc(c) for c in _estimator_cells(r)] for r in estimators]) + [""]
    lines += _problem_lines(failed, skipped)
    if figures:
        lines += ["## Figures", "", *(f"- [{cap}]({p})" for _, cap, p in figures), ""]
    return "\n".join(lines)


# ---- the results page (--markdown): what was run, per-task tables, aggregates, curves, findings -----------


PAGE_ALGOS = ("dmc", "dmc-robust", "iql", "iql-target", "otdf")  # the benchmark's algorithms first (docs/protocol.md)
PAGE_VARIANTS = ("final", "last", "last5", "best")  # the primary metric first, the paper's last
PAGE_LABELS = {"final": "final policy, many episodes", "last": "last evaluation", "last5": "mean of the last five",
               "best": "best evaluation (the paper's metric)"}


def _page_key(algo: str) -> tuple:
    return (PAGE_ALGOS.index(algo), ()) if algo in PAGE_ALGOS else (len(PAGE_ALGOS), _algo_key(algo))


def _primary(runs: list[dict]) -> tuple[str, str]:
    """The page's metric and its name: the final policy over many episodes where any run has it, else the last
    evaluation."""
    episodes = sorted({r["final_evaluation"]["episodes"] for r in runs if score(r, "final") is not None})
    if not episodes:
        return "last", PAGE_LABELS["last"]
    return "final", f"final policy over {'/'.join(f'{e:g}' for e in episodes)} episodes"


def _cell(recs: list[dict], variant: str) -> tuple | None:
    """(mean over seeds, its standard error, n, whether the error is one seed's over its episodes) of a cell."""
    xs = [x for x in (score(r, variant) for r in recs) if x is not None]
    if not xs:
        return None
    if len(xs) > 1:
        return float(np.mean(xs)), float(np.std(xs, ddof=1) / math.sqrt(len(xs))), len(xs), False
    one = next(r for r in recs if score(r, variant) is not None)
    se = one["final_evaluation"]["final"]["se"] if variant == "final" else None
    return xs[0], se, 1, se is not None


def _cell_text(c: tuple | None) -> str:
    if c is None:
        return "–"
    m, se, n, episodes = c
    return f"{m:.1f}" + ("" if se is None else f" ± {se:.1f}" + ("†" if episodes else "")) + f" ({n})"


def _paper_cell(shift: str, task: str, algo: str) -> str:
    m = paper_tables().get(shift, {}).get("tasks", {}).get(task, {}).get(algo)
    return "–" if m is None else f"{m[0]:.1f} ± {m[1]:.1f}"


def _fmt_steps(n) -> str:
    return f"{n / 1000:g}k" if isinstance(n, (int, float)) and n >= 1000 else str(n)


def _budget_text(fields: dict) -> str:
    """A profile's budgets in words, from ``budgets``' fields (a value the runs disagree on is said to differ)."""
    def one(key):
        v = fields.get(key)
        return None if v is None else json.loads(v[0]) if len(v) == 1 else "differs: " + " / ".join(v)

    parts = []
    if (steps := one("iql_steps")) is not None:
        parts.append(f"{_fmt_steps(steps)} learner steps")
    if one("eval_every") is not None:
        parts.append(f"a {one('eval_episodes')}-episode evaluation every {_fmt_steps(one('eval_every'))} steps")
    if one("final_eval_episodes"):
        parts.append(f"then the final policy over {one('final_eval_episodes')} episodes")
    diffusion = one("diffusion_overrides")
    if isinstance(diffusion, dict) and diffusion:
        parts.append("the diffusion model " + ", ".join(f"{k} {_fmt_steps(v)}" for k, v in sorted(diffusion.items())))
    if one("defaults") is not None:
        parts.append(f"the defaults of {one('defaults')}")
    return "; ".join(parts) or "budgets not recorded"


def _run_minutes(rec: dict) -> float | None:
    """A run's wall time over all its stages; a resumed run's training counts every process that trained it
    (``resumed.train_seconds_total``; ``train_seconds_all_sessions`` in records before 2026-12-22)."""
    stages = rec.get("stage_seconds")
    if not isinstance(stages, dict):
        return None
    seconds = {k: v for k, v in stages.items() if isinstance(v, (int, float))}
    resumed = rec.get("resumed") if isinstance(rec.get("resumed"), dict) else {}
    total = resumed.get("train_seconds_total", resumed.get("train_seconds_all_sessions"))
    if isinstance(total, (int, float)):
        seconds["train"] = total
    return sum(seconds.values()) / 60


def _git_commit(path) -> str | None:
    """The short commit that last changed ``path`` (None outside a git checkout)."""
    try:
        out = subprocess.run(["git", "log", "-1", "--format=%h", "--", Path(path).name],
                             cwd=Path(path).resolve().parent, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _names(items, limit: int = 6) -> str:
    items = list(items)
    return ", ".join(items) if len(items) <= limit else f"{', '.join(items[:limit])} and {len(items) - limit} more"


def _what_was_run(runs: list[dict], protocol, archive_link: str | None, out_link: str) -> str:
    """The page's first paragraph: tasks, algorithms, seeds, budgets, physics, the protocol's commit."""
    if not runs:
        return "No run records yet: the tables below fill in as records land."
    tasks = sorted({r["task"] for r in runs},
                   key=lambda t: (_shift_key(_task_info(t)["shift"]), _task_info(t)["order"]))
    algos = sorted({r["algo"] for r in runs}, key=_page_key)
    seeds = sorted({r["seed"] for r in runs}, key=_seed_key)
    spent = budgets(runs)
    under = ""
    if protocol is not None:
        commit = _git_commit(protocol)
        under = f" of the benchmark in `{protocol}`" + (f" (commit {commit})" if commit else "")
    minutes = [m for m in map(_run_minutes, runs) if m is not None]
    sources: dict[str, set] = {}
    for r in runs:
        if _inputs(r)[0] is not None:  # a target-only run reads no source
            sources.setdefault(r["task"].split("-")[0], set()).add(_inputs(r)[0])
    several = [f"{robot}: {len(s)} source files" for robot, s in sorted(sources.items()) if len(s) > 1]
    text = (f"{_n(len(runs), 'run')}{under}: {_n(len(tasks), 'task')} ({_names(tasks)}), "
            f"{_n(len(algos), 'algorithm')} ({', '.join(DISPLAY.get(a, a) for a in algos)}), "
            f"seeds {', '.join(map(str, seeds))}; "
            + "; ".join(f"profile {p}: {_budget_text(spent[p]['fields'])}" for p in sorted(spent))
            + f"; physics {', '.join(sorted({str(r.get('physics', 'native')) for r in runs}))}"
            + (f"; {', '.join(several)} (one per robot expected)" if several else "")
            + (f". A run took {np.median(minutes):.0f} min (median) on one core" if minutes else "")
            + ". Scores are normalised (100: the expert's return).")
    if archive_link:
        text += f" Older profiles' records: [{Path(archive_link).name}]({archive_link})."
    return text + f" Every table (each metric, the paper's layout) and every figure: `{out_link}`."


def _task_table(profile: str, shift: str, group: list[dict], variant: str) -> list[str]:
    """A task per row, an algorithm per column, the ``variant`` score (mean ± s.e. (n)), the paper's DmC and IQL."""
    by: dict[tuple, list[dict]] = {}
    for r in group:
        by.setdefault((r["task"], r["algo"]), []).append(r)
    tasks = sorted({t for t, _ in by}, key=lambda t: _task_info(t)["order"])
    algos = sorted({a for _, a in by}, key=_page_key)
    rows = []
    for t in tasks:
        cells = {a: _cell(by.get((t, a), []), variant) for a in algos}
        top = max((c[0] for c in cells.values() if c), default=None)
        rows.append([t, *(f"**{_cell_text(c)}**" if c and c[0] == top else _cell_text(c) for c in cells.values()),
                     _paper_cell(shift, t, "dmc"), _paper_cell(shift, t, "iql")])
    header = ["Task", *(DISPLAY.get(a, a) for a in algos), "paper DmC", "paper IQL"]
    return [f"### {profile}: {shift} shift", ""] + _md_rows(header, rows) + [""]


# the paper's own headline numbers (its Section 5.2 text and Table 3), stated beside ours
PAPER_WINS_OVER_IQL = {"gravity": (36, 36), "kinematic": (35, 36)}
PAPER_TOTALS = {"gravity": "DmC 1632.7, 40.7% above OTDF (36 tasks)", "kinematic": "DmC 1902.2, OTDF 1547.6 (36 tasks)"}
TABLE3 = ("dara", "igdf", "otdf", "dmc-k")  # Table 3: DmC-K against the baselines with learned gap estimators


def _headline(group: list[dict], variant: str) -> list[str]:
    """The paper's headline claims, one line each, with our number (docs/protocol.md, "Metrics"): wins of DmC
    (and dmc-robust) over IQL and every other algorithm by the per-task mean, the total against OTDF's per
    shift, and the order of Table 3's four where they were run. Empty without DmC records."""
    means: dict[tuple, float] = {}
    for (_, task, algo), recs in _groups(group):
        if (c := _cell(recs, variant)) is not None:
            means[task, algo] = c[0]
    ours = [a for a in ("dmc", "dmc-robust") if any(x == a for _, x in means)]
    if not ours:
        return []
    shift = {t: _task_info(t)["shift"] for t, _ in means}
    lines = []
    for mine in ours:
        name = DISPLAY.get(mine, mine)
        for other in sorted({a for _, a in means} - set(ours[:ours.index(mine) + 1]), key=_page_key):  # each pair once
            both = [t for t, a in means if a == mine and (t, other) in means]
            if not both:
                continue
            by_shift = {s: [t for t in both if shift[t] == s] for s in sorted({shift[t] for t in both}, key=_shift_key)}
            count = "; ".join(f"{s} {sum(means[t, mine] > means[t, other] for t in ts)} of {len(ts)}"
                              for s, ts in by_shift.items())
            line = (f"- {name} above {DISPLAY.get(other, other)} on "
                    f"{sum(means[t, mine] > means[t, other] for t in both)} of {_n(len(both), 'task')} ({count})")
            if other == "iql" and mine == "dmc":
                line += "; the paper: " + ", ".join(f"{s} {w} of {n}" for s, (w, n) in PAPER_WINS_OVER_IQL.items())
            lines.append(line + ".")
            if other == "otdf":
                for s, ts in by_shift.items():
                    a, b = sum(means[t, mine] for t in ts), sum(means[t, "otdf"] for t in ts)
                    rel = f", {100 * (a / b - 1):+.1f}% against OTDF" if b > 0 else ""
                    lines.append(f"- Total score, {s} shift, over the {_n(len(ts), 'task')} both have: {name} "
                                 f"{a:.1f}, OTDF {b:.1f}{rel}; the paper: {PAPER_TOTALS.get(s, 'not stated')}.")
    common = [t for t in {t for t, _ in means} if all((t, a) in means for a in TABLE3)]
    if common:
        totals = {a: sum(means[t, a] for t in common) for a in TABLE3}
        lines.append(f"- Table 3's four, total over the {_n(len(common), 'task')} all have: {_order(totals)} "
                     f"({', '.join(f'{DISPLAY.get(a, a)} {v:.1f}' for a, v in totals.items())}); the paper (its "
                     "me-* and mr-* source groups): DmC-K or OTDF first, DARA and IGDF last in every group.")
    else:
        lines.append("- Table 3's order (DARA, IGDF, OTDF, DmC-K): not run here on a common task.")
    return ["### Headline claims of the paper, with our number", "",
            "By the per-task mean of the score above (no interval: see the aggregates); a task counts once "
            "both algorithms have a record on it.", "", *lines, ""]


DIAGNOSTICS = (("source_normalized", "source simulator"), ("actor_std", "σ"), ("omega_mean", "ω mean"),
               ("omega_kept", "kept share"), ("synthetic_share_kept", "synthetic share of kept"))


def _diagnostics_table(group: list[dict], variant: str) -> list[str]:
    """For every DmC-family cell, beside its score and IQL's, the learner's diagnostics at the last
    evaluation (mean over seeds): the score of the same policy in the source simulator, the policy's σ,
    the source weights ω, the share of sampled source rows kept, the synthetic share of those. Where DmC
    loses, these say whether the source pulled the policy (a high source-simulator score), the filter
    kept mostly synthetic rows, or the policy collapsed (σ). Records from before 2026-12-22 carry only
    the source-simulator score."""
    cells: dict[tuple, list[dict]] = {}
    for (_, task, algo), recs in _groups(group):
        cells[task, algo] = recs
    rows = []
    for (task, algo), recs in sorted(cells.items(), key=lambda kv: (_task_info(kv[0][0])["order"], _page_key(kv[0][1]))):
        if algo not in ("dmc", "dmc-robust"):
            continue
        mine, iql = _cell(recs, variant), _cell(cells.get((task, "iql"), []), variant)
        diag = []
        for key, _ in DIAGNOSTICS:
            values = [r["curve"][-1][key] for r in recs if r.get("curve") and key in r["curve"][-1]]
            diag.append(f"{np.mean(values):.2f}" if values else "–")
        rows.append([task, DISPLAY.get(algo, algo), _cell_text(mine), _cell_text(iql), *diag])
    if not rows:
        return []
    header = ["Task", "Algorithm", "score", "IQL", *(label for _, label in DIAGNOSTICS)]
    return ["### DmC's diagnostics at the last evaluation", "",
            "Mean over seeds of the last evaluation's row: the same policy's normalised score in the source simulator, "
            "and the means over the last 5k learner steps of the policy's σ, the source weights ω, the share of "
            "sampled source rows kept by the filter, and the synthetic share of those kept.", ""] \
        + _md_rows(header, rows) + [""]


def _metrics_table(aggs: list[dict], profile: str) -> list[str]:
    """Each algorithm's overall IQM under each metric: how much the choice of metric changes the picture."""
    overall = {g["variant"]: g for g in aggs if g["profile"] == profile and g["scope"] == "overall"}
    variants = [v for v in PAGE_VARIANTS if v in overall]
    if len(variants) < 2:
        return []
    algos = sorted({r["algo"] for g in overall.values() for r in g["rows"]}, key=_page_key)
    rows = []
    for a in algos:
        cells = []
        for v in variants:
            r = next((r for r in overall[v]["rows"] if r["algo"] == a), None)
            cells.append("–" if r is None else f"{r['iqm']:.1f} [{r['iqm_lo']:.1f}, {r['iqm_hi']:.1f}]")
        rows.append([DISPLAY.get(a, a), *cells])
    header = ["Algorithm", *(f"{PAGE_LABELS[v]} ({_n(len(overall[v]['tasks']), 'task')})" for v in variants)]
    return ([f"### {profile}: IQM [95% CI] over all shifts, by metric", ""] + _md_rows(header, rows)
            + ["", "Each column covers the tasks where every algorithm has that score. The best evaluation selects "
                   "the highest of many noisy evaluations, so it is biased upwards.", ""])


def _findings_lines(findings, link: str) -> list[str]:
    """Each ``## `` question of the findings file with the first line of its answer, linked."""
    text = read_bounded(findings).decode()
    lines = ["## Findings", "", f"One section per question in [{Path(link).name}]({link}):", ""]
    for section in text.split("\n## ")[1:]:
        heading, _, body = section.partition("\n")
        paragraph = " ".join(body.strip().split("\n\n", 1)[0].split())
        first = m[1] if (m := re.match(r"(.+?\.)(\s|$)", paragraph)) else paragraph  # its first sentence
        anchor = re.sub(r"[^a-z0-9 _-]", "", heading.strip().lower()).replace(" ", "-")
        lines.append(f"- [{heading.strip()}]({link}#{anchor}) {first}")
    return lines + [""]


def _page(runs, failed, skipped, aggs, figures, *, protocol=None, archive_link=None, findings=None,
          findings_link=None, out_link="", intro: str = "") -> str:
    """The results page: what was run; per profile and shift a task per row and an algorithm per column (the
    primary metric, mean ± s.e. over seeds, n); the aggregates with intervals; the learning curves; the findings.
    ``figures``: (section, caption, path relative to the page)."""
    lines = ["# dmc report: results", "", _what_was_run(runs, protocol, archive_link, out_link), ""]
    if intro:
        lines += [intro.strip(), ""]
    profiles = sorted({r.get("profile", "unknown") for r in runs})
    for profile in profiles:
        group = [r for r in runs if r.get("profile", "unknown") == profile]
        v, label = _primary(group)
        lines += [f"## Per task: {profile}, {label}", "",
                  f"Normalised score of the {label}: mean ± standard error over seeds (n seeds); † one seed, "
                  "± its standard error over episodes. Bold: the highest mean of the row. Paper: its Tables 1 and 5 "
                  "(1M steps, 5 seeds, mean ± std of each seed's best evaluation, another metric and budget).", ""]
        for shift, in_shift in groupby(sorted(group, key=lambda r: _shift_key(_task_info(r["task"])["shift"])),
                                       key=lambda r: _task_info(r["task"])["shift"]):
            lines += _task_table(profile, shift, list(in_shift), v)
        lines += _headline(group, v)
        lines += _diagnostics_table(group, v)
    if aggs:
        lines += ["## Aggregates", "", _aggregate_note(aggs), ""]
        for profile in profiles:
            v, _ = _primary([r for r in runs if r.get("profile", "unknown") == profile])
            for g in (g for g in aggs if g["profile"] == profile and g["variant"] == v):
                g = {**g, "rows": sorted(g["rows"], key=lambda r: _page_key(r["algo"]))}
                header, body = _agg_grid(g, lambda s: f"**{s}**", _md_esc)
                lines += [f"### {_agg_title(g)}", "", _agg_caption(g), ""] + _md_rows(header, body) + [""]
                lines += _pairwise_lines(g, "####")
            lines += _metrics_table(aggs, profile)
            lines += [f"![{c}]({p})" for s, c, p in figures if s == ("aggregate", profile) and f"overall-{v}-" in p]
            lines += [""]
    curves = [(c, p) for s, c, p in figures if p.endswith("-curves.png")]
    if curves:
        lines += ["## Learning curves", "", "Mean over seeds ± std of the normalised score at each evaluation.", ""]
        lines += [f"![{c}]({p})" for c, p in curves] + [""]
    if findings is not None:
        lines += _findings_lines(findings, findings_link)
    return "\n".join(lines + _problem_lines(failed, skipped))


MANY_HEADING = "The final and best policies evaluated again over many episodes"
MANY_NOTE = ("Runs whose record has a final evaluation (profile field final_eval_episodes): the exported final "
             "policy and the best-evaluated one, each over that many episodes from the evaluation's starts. A cell is "
             "the mean over seeds of each seed's many-episode score ± the std over seeds, then in brackets the mean "
             "standard error of one seed's score over its episodes, and the mean episode length. 'best policy' is the "
             "actor of the paper's metric scored without the noise that selected it.")
MANY_HEADER = ["Profile", "Task", "Algo", "Seeds", "Episodes", "last (record)", "final policy", "best (record)",
               "best policy"]


def many_episode_rows(runs: list[dict]) -> list[dict]:
    """One row per (profile, task, algo) with records that carry ``final_evaluation``, in table order:
    the last and best of the record beside the same two policies over many episodes."""
    rows = []
    for key, recs in _groups([r for r in runs
                              if isinstance(r.get("final_evaluation"), dict) and "final" in r["final_evaluation"]]):
        row = {"profile": key[0], "task": key[1], "algo": key[2], "seeds": [r["seed"] for r in recs],
               "episodes": sorted({int(r["final_evaluation"]["episodes"]) for r in recs})}
        for v in VARIANTS:  # the record's own (10-episode) last and best, beside the policies' many-episode scores
            row[f"record_{v}"] = [float(r["normalized_score"][v]) for r in recs]
        for which in ("final", "best"):
            evs = [r["final_evaluation"].get(which) for r in recs]
            evs = [e for e in evs if e]
            row[which] = None if not evs else {
                "mean": float(np.mean([e["normalized"] for e in evs])), "std": float(np.std([e["normalized"] for e in evs])),
                "se": float(np.mean([e["se"] for e in evs])), "length": float(np.mean([e["length_mean"] for e in evs])),
                "n": len(evs)}
        rows.append(row)
    return rows


def _many_cells(r: dict) -> list[str]:
    def ev(e):
        return "–" if e is None else f"{e['mean']:.1f} ± {e['std']:.1f} [se {e['se']:.1f}, {e['length']:.0f} steps]"

    return [r["profile"], r["task"], DISPLAY.get(r["algo"], r["algo"]), ",".join(map(str, r["seeds"])),
            "/".join(map(str, r["episodes"])), f"{np.mean(r['record_last']):.1f}", ev(r["final"]),
            f"{np.mean(r['record_best']):.1f}",
            ev(r["best"])]


def _estimator_cells(r: dict) -> list[str]:
    used = r.get("used_by", "")
    used = ", ".join(map(str, used)) if isinstance(used, (list, tuple)) else str(used)
    return [str(r["domain"]), str(r["estimator"]), f"{float(r['spearman']):.3f}", f"{float(r['auroc']):.3f}", used,
            str(r.get("n_source", "")), str(r.get("n_target", ""))]


def _failed_cells(r: dict) -> list[str]:
    error = str(r.get("error", "")).strip().splitlines()
    return [str(r.get("task", "?")), str(r.get("algo", "?")), str(r.get("profile", "unknown")), str(r.get("seed", "?")),
            (error[-1][:200] if error else ""), str(r["_from"])]


def _latex(tables) -> str:
    out = ["% dmc report: the paper-layout tables (needs \\usepackage{booktabs})", ""]
    for t in tables:
        caption, footnote = _notes(t, "$\\pm$")
        header, body, total = _grid(t, "$\\pm$", lambda s: f"\\textbf{{{s}}}", _tex_esc, missing="--")
        label = re.sub(r"[^A-Za-z0-9]+", "-", f"{t['profile']}-{t['shift']}-{t['variant']}")
        out += ["\\begin{table}[t]", "\\centering",
                f"\\caption{{{_tex_esc(_title(t))}. {caption} {footnote} {ABBREVIATIONS}.}}",
                f"\\label{{tab:{label}}}", f"\\begin{{tabular}}{{@{{}}ll|{'l' * len(t['algos'])}@{{}}}}", "\\toprule",
                " & ".join(header) + " \\\\ \\midrule"]
        out += [" & ".join(r) + " \\\\" for r in body]
        if total:
            out += ["\\midrule", " & ".join(total) + " \\\\ \\bottomrule"]
        else:
            out += ["\\bottomrule"]
        out += ["\\end{tabular}", "\\end{table}", ""]
    return "\n".join(out)


def _html_table(header, rows, total=None) -> str:
    th = "".join(f"<th>{h}</th>" for h in header)
    trs = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    if total:
        trs += '<tr class="total">' + "".join(f"<td>{c}</td>" for c in total) + "</tr>"
    return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"


def _html_figures(figs, out: Path) -> str:
    return "".join(f'<figure><img src="{html.escape(Path(p).relative_to(out).as_posix())}" alt="{html.escape(cap)}">'
                   f"<figcaption>{html.escape(cap)}</figcaption></figure>" for cap, p in figs)


_CSS = ("body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
        "table{border-collapse:collapse;margin:.5em 0;font-size:14px}th,td{padding:2px 10px;text-align:right}"
        "th{border-bottom:1px solid #000}td:nth-child(-n+2),th:nth-child(-n+2){text-align:left}"
        "tr.total td{border-top:1px solid #000}p.note{font-size:13px;color:#555;max-width:60em}"
        "figure{display:inline-block;margin:.5em;vertical-align:top}img{max-width:560px}"
        "figcaption{font-size:12px;color:#555}")


def _html(tables, estimators, failed, runs, figures, out: Path, comparison=(), skipped=(), aggs=()) -> str:
    esc = html.escape
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>dmc report</title>"
             f"<style>{_CSS}</style></head><body><h1>dmc report</h1>",
             f"<p>{_n(len(runs), 'run')}, {_n(len(failed), 'failed run')} skipped"
             + (f", {_n(len(skipped), 'skipped record')}" if skipped else "")
             + f". Rows: {esc(ABBREVIATIONS)}.</p>"]
    by_section: dict[str, list] = {}
    for section, cap, p in figures:
        by_section.setdefault(section, []).append((cap, p))
    for profile, group in groupby(tables, key=lambda t: t["profile"]):
        parts.append(f"<h2>Profile {esc(profile)}</h2>")
        for t in group:
            caption, footnote = _notes(t, "±")
            header, body, total = _grid(t, "±", lambda s: f"<b>{s}</b>", esc)
            parts += [f"<h3>{esc(_title(t))}</h3>", f"<p class='note'>{esc(caption)}</p>",
                      _html_table(header, body, total), f"<p class='note'>{esc(footnote)}</p>"]
        parts.append(_html_figures(by_section.get(profile, []), out))
    if aggs:
        parts += [f"<h2>{esc(AGGREGATE_HEADING)}</h2>", f"<p class='note'>{esc(_aggregate_note(aggs))}</p>"]
        for profile, group in groupby(aggs, key=lambda g: g["profile"]):
            for g in group:
                header, body = _agg_grid(g, lambda s: f"<b>{s}</b>", esc)
                parts += [f"<h3>{esc(_agg_title(g))}</h3>", f"<p class='note'>{esc(_agg_caption(g))}</p>",
                          _html_table(header, body)]
                if _pairwise_shown(g):
                    parts += [f"<h4>{esc(_pairwise_title(g))}</h4>", f"<p class='note'>{esc(PAIRWISE_NOTE)}</p>",
                              _html_table(*_pairwise_grid(g, esc))]
            parts.append(_html_figures(by_section.get(("aggregate", profile), []), out))
    if comparison:
        parts += ["<h2>Against the paper</h2>", f"<p class='note'>{esc(COMPARISON_NOTE)}</p>",
                  _html_table(COMPARISON_HEADER, [[esc(c) for c in r] for r in _comparison_rows(comparison)])]
    if estimators:
        parts += ["<h2>Gap estimators vs the simulator oracle</h2>",
                  _html_table(["Domain", "Estimator", "Spearman", "AUROC", "Used by", "N source", "N target"],
                              [[esc(c) for c in _estimator_cells(r)] for r in estimators]),
                  _html_figures(by_section.get("estimators", []), out)]
    if failed:
        parts += [f"<h2>Failed runs ({len(failed)})</h2>",
                  _html_table(["Task", "Algo", "Profile", "Seed", "Error", "From"],
                              [[esc(c) for c in _failed_cells(r)] for r in failed])]
    if skipped:
        parts += [f"<h2>Skipped records ({len(skipped)})</h2>",
                  _html_table(["From", "Reason"], [[esc(s["from"]), esc(s["reason"])] for s in skipped])]
    return "\n".join(parts + ["</body></html>", ""])


# ---- figures and the whole report ------------------------------------------------------------------


SLUG_MAX = 200  # a figure's file name is its slug and a suffix ("-curves.png"): within one name's 255 bytes


def _slug(*parts) -> str:
    """The parts as a file name; a long one (a 300-character task) is cut and keeps a hash of the whole, so
    one long name in a record neither fails the report nor shares a figure with another."""
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", "-".join(map(str, parts)))
    if len(slug) > SLUG_MAX:
        slug = slug[:SLUG_MAX - 9] + "~" + hashlib.sha256(slug.encode()).hexdigest()[:8]
    return slug


def _figure_jobs(runs, estimators, tables, figdir: Path, aggs=()) -> list[tuple]:
    """What to draw, as (section, caption, path, function, args); drawing is left to the caller's loop."""
    from dmc.experiments import figures as F

    jobs = []
    for (profile, shift), pair in groupby(tables, key=lambda t: (t["profile"], t["shift"])):
        last, best = list(pair)
        if last["totals"]:
            totals = {DISPLAY.get(a, a): {"last": last["totals"][a], "best": best["totals"][a]} for a in last["algos"]}
            cap = f"{profile}: {shift} shift, total score over {_n(last['n_complete'], 'task')}"
            jobs.append((profile, cap, figdir / f"{_slug(profile, shift)}-totals.png", F.total_bars, (totals,)))
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r.get("profile", "unknown"), r["task"]), []).append(r)
    for (profile, task) in sorted(groups, key=lambda k: (k[0], _shift_key(_task_info(k[1])["shift"]),
                                                          _task_info(k[1])["order"])):
        by_algo: dict[str, list[dict]] = {}
        for r in sorted(groups[profile, task], key=lambda r: (_algo_key(r["algo"]), _seed_key(r["seed"]))):
            by_algo.setdefault(r["algo"], []).append(r)
        if any(r.get("curve") for recs in by_algo.values() for r in recs):
            labelled = {DISPLAY.get(a, a): recs for a, recs in by_algo.items()}
            jobs.append((profile, f"{profile}: {task} learning curves", figdir / f"{_slug(profile, task)}-curves.png",
                         F.mean_learning_curves, (labelled,)))
        for algo, recs in by_algo.items():
            rec = next((r for r in recs if isinstance(r.get("score_histograms"), dict)), None)
            if rec is not None:
                cap = f"{profile}: {task} {DISPLAY.get(algo, algo)} scores (seed {rec['seed']})"
                jobs.append((profile, cap, figdir / f"{_slug(profile, task, algo)}-hist.png", F.score_histograms,
                             (rec["score_histograms"],), rec["_from"]))
    for g in aggs:  # rliable's performance profiles, shown with the aggregate tables
        curves = {DISPLAY.get(r["algo"], r["algo"]): (g["taus"], *r["profile"]) for r in g["rows"]}
        scope = "all shifts" if g["scope"] == "overall" else f"{g['scope']} shift"
        cap = (f"{g['profile']}: performance profile, {scope}, {g['variant']} evaluation "
               f"({_n(len(g['tasks']), 'task')}, 95% CI)")
        path = figdir / f"{_slug(g['profile'], g['scope'], g['variant'])}-profile.png"
        jobs.append((("aggregate", g["profile"]), cap, path, F.performance_profiles, (curves,)))
    for domain, rows in groupby(sorted(estimators, key=lambda r: str(r["domain"])), key=lambda r: str(r["domain"])):
        jobs.append(("estimators", f"{domain}: gap estimators vs the oracle",
                     figdir / f"estimators-{_slug(domain)}.png", F.estimator_bars, (list(rows),)))
    return jobs


def _is_report_md(path) -> bool:
    with open(path, "rb") as f:  # check_output has made sure it is a regular file
        return f.read(12) == b"# dmc report"


REPORT_MD = ("a Markdown report (dmc report's: its first line is '# dmc report')", _is_report_md)


def _check_outputs(paths, out: Path, intro, markdown, force: bool, archive=None, read=()) -> None:
    """Refuse, before anything is read or written, a report whose outputs would replace what it reads (the
    records, the intro), a file where its folder goes, and a --markdown or --archive file that another tool made."""
    inputs = [("the input", f) for arg in paths for f in _files(Path(arg))] + [("--intro", intro), *read]
    if out.exists() and not out.is_dir():
        raise DmcError(f"--out {out}: is a file; expected a folder for the report (results.md, index.html, ...)")
    for name in ("results.csv", "results.md", "results.tex", "index.html", "aggregate.csv"):
        check_output(out / name, inputs)
    for flag, path in (("--markdown", markdown), ("--archive", archive)):
        if path is not None:
            check_output(path, inputs, flag, force=force, kind=REPORT_MD)


def _read_text(path, flag: str) -> str:
    if not Path(path).exists():
        raise DmcError(f"{flag} {path}: no such file")
    try:
        return read_bounded(path).decode()
    except NotReadable as e:
        raise DmcError(f"{flag} {e}") from None
    except UnicodeDecodeError:
        raise DmcError(f"{flag} {path}: not UTF-8 text") from None


def is_current(rec: dict) -> bool:
    """Whether a run was made under a named profile as it is today: no ``--set`` change, today's defaults, the
    default physics (the labels of ``load_records`` say each of these in the profile's name)."""
    from dmc.experiments.profiles import PROFILES

    return rec.get("profile") in PROFILES


ARCHIVE_NOTE = ("Records made under older defaults or other settings, kept for reference and never mixed into the "
                "results page's tables. A profile's name says how it differs from the named profile: `-v2` (`-v1`), "
                "made under the defaults before 2026-12-22 (an older revision); `@native`, made in the installed "
                "MuJoCo's physics instead of mujoco210; `+field=value`, a `--set` change (`learner.` a learner knob), "
                "spelled out here where the record's name holds a hash of it.")


def _relative(path, to) -> str:
    return Path(os.path.relpath(Path(path).resolve(), Path(to).resolve().parent)).as_posix()


def write_report(paths, out: "str | os.PathLike" = "report", quiet: bool = True,
                 intro: "str | os.PathLike | None" = None, markdown: "str | os.PathLike | None" = None,
                 reps: int = agg.DEFAULT_REPS, seed: int = 0, force: bool = False,
                 archive: "str | os.PathLike | None" = None, findings: "str | os.PathLike | None" = None,
                 protocol: "str | os.PathLike | None" = None, aggregate: "tuple[str, ...] | None" = None) -> dict:
    """Read records from ``paths`` and write results.csv/.tex, aggregate.csv, pairwise.csv, the figures (PNG),
    index.html and results.md (every table) under ``out``.
    ``intro``: a Markdown file placed after the Markdown page's header.
    ``markdown``: write the results page there instead of results.md (e.g. RESULTS.md), its links relative to it:
    what was run, per-task tables of the primary metric, aggregates, learning curves, and with ``findings`` (a
    Markdown file of ``## `` questions) a linked list of them; ``protocol`` names the protocol file and its commit.
    ``archive``: write the runs of profiles that are not today's (``is_current``) there, every table, and leave
    them out of everything else.
    ``reps``, ``seed``: the bootstrap resamples behind the aggregates' intervals (see ``aggregates``);
    ``aggregate``: the algorithms that enter them (``aggregates``' ``algos``; not applied to the archive).
    No output may be one of the files read, and an existing ``markdown`` or ``archive`` file that is not a report is
    replaced only with ``force`` (``dmc.paths.check_output``).

    Returns the paths written: {"csv", "md", "tex", "html", "aggregate_csv", "pairwise_csv": str,
    "figures": [str, ...]} ("md" is
    ``markdown`` where given; "markdown", "archive" where given), and "skipped": [{"from", "reason"}, ...], the
    records read but not counted (see ``load_records``) and the figures that could not be drawn from a record; the
    Markdown page and index.html list them too.
    """
    from tqdm import tqdm

    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    out = Path(out)
    _check_outputs(paths, out, intro, markdown, force, archive, [("--findings", findings), ("--protocol", protocol)])
    runs, estimators, failed, skipped = load_records(paths)
    intro_text = "" if intro is None else _read_text(intro, "--intro")
    if findings is not None:
        _read_text(findings, "--findings")
    archived = [r for r in runs if not is_current(r)] if archive is not None else []
    runs = [r for r in runs if is_current(r)] if archive is not None else runs
    summary = summarize(runs)
    tables = _tables(summary)
    aggs = aggregates(runs, reps=reps, seed=seed, algos=aggregate)
    figures = []
    for section, cap, path, draw, args, *where in tqdm(_figure_jobs(runs, estimators, tables, out / "figures", aggs),
                                                       desc="figures", disable=quiet):
        try:
            figures.append((section, cap, str(draw(*args, path, cap))))
        except (KeyError, ValueError, TypeError, IndexError) as e:  # one bad record does not fail the report
            skipped.append({"from": where[0] if where else path.name,
                            "reason": f"cannot draw {cap!r} ({type(e).__name__}: {e}); figure left out"})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(summary)
    written = {"csv": out / "results.csv", "md": Path(markdown) if markdown is not None else out / "results.md",
               "tex": out / "results.tex", "html": out / "index.html", "aggregate_csv": out / "aggregate.csv",
               "pairwise_csv": out / "pairwise.csv"}
    write_text_atomic(written["csv"], buf.getvalue())
    write_text_atomic(written["aggregate_csv"], _aggregate_csv(aggs))
    write_text_atomic(written["pairwise_csv"], _pairwise_csv(aggs))
    comparison = paper_comparison(summary)
    if markdown is None:
        rel = [(s, c, Path(p).relative_to(out).as_posix()) for s, c, p in figures]
        write_text_atomic(written["md"], _markdown(tables, estimators, failed, runs, paths, rel, comparison, intro_text,
                                                   skipped, aggs))
    else:
        rel = [(s, c, _relative(p, markdown)) for s, c, p in figures]
        link = (lambda f: None if f is None else _relative(f, markdown))
        write_text_atomic(written["md"], _page(
            runs, failed, skipped, aggs, rel, protocol=protocol, archive_link=link(archive), findings=findings,
            findings_link=link(findings), out_link=link(out) + "/", intro=intro_text))
        written["markdown"] = written["md"]
    if archive is not None:
        old = summarize(archived)
        text = _markdown(_tables(old), estimators, [], archived, paths, [], paper_comparison(old), ARCHIVE_NOTE, [],
                         aggregates(archived, reps=reps, seed=seed), title="# dmc report: archive of older profiles")
        write_text_atomic(archive, text)
        written["archive"] = Path(archive)
    write_text_atomic(written["tex"], _latex(tables))
    write_text_atomic(written["html"], _html(tables, estimators, failed, runs, figures, out, comparison, skipped,
                                             aggs))
    return {**{k: str(v) for k, v in written.items()}, "figures": [p for _, _, p in figures], "skipped": skipped}
