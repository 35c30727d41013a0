"""What a sweep will cost before it runs: core-hours per task from the stage times of existing records.

Each record's ``stage_seconds`` says what its datasets, scores, diffusion, prior and training took on
one core. A job of the grid is predicted by the median of the records of the same robot, algorithm
and learner-step count, falling back to the same robot and an algorithm of the same kind (with or
without diffusion, with or without the source), then to the same algorithm on any robot, then to any
record of that step count. Shared work is counted once: the source dataset of a robot once per
grid (the largest ``datasets`` time seen for that robot: a made source, not a cached one), and under
``stages_per="task"`` the cached stages (scores, diffusion, prior) once per (task, algorithm), by
its first seed, priced by the records that made them (not those that loaded them from the cache).
Jobs whose ``result.json`` or published record exists are done and cost nothing. What this machine's
stage cache already holds is free: a (task, algorithm) whose record's scores and diffusion stages are
there (matched by the record's input hashes) trains only, and a robot whose source file is there pays no
source. The total with an empty cache (a fresh clone) is given beside.
The diffusion stage comes from records of the job's own denoiser training steps where there are any;
else from the others' scaled by the ratio of training steps (an upper bound: the sampling in that
stage does not scale), and the job's basis says so.
"""

from __future__ import annotations

import json
import statistics
from collections import defaultdict
from pathlib import Path

from dmc.experiments.cache import MARKER, stages_root
from dmc.paths import NotReadable, read_bounded

STAGES = ("scores", "diffusion", "prior")


def _records(paths) -> list[dict]:
    out = []
    for root in paths:
        root = Path(root)
        files = [root] if root.is_file() else sorted(root.rglob("*.json"))
        for f in files:
            try:  # regular files of a record's size only (dmc.paths.read_bounded)
                rec = json.loads(read_bounded(f))
            except (NotReadable, ValueError):  # UnicodeDecodeError is a ValueError
                continue
            if isinstance(rec, dict) and isinstance(rec.get("stage_seconds"), dict) and "task" in rec and "algo" in rec:
                out.append(rec)
    return out


def _robot(task: str) -> str:
    return str(task).split("-")[0]


def _steps(rec: dict):
    return (rec.get("budgets") or {}).get("iql_steps")


def _diffusion_steps(budgets: dict | None):
    """The denoiser's training steps of a profile's budgets (its diffusion profile with its overrides);
    None where the budgets do not say (records from before they named the diffusion profile)."""
    from dmc.diffusion.profiles import PROFILES

    budgets = budgets or {}
    steps = (budgets.get("diffusion_overrides") or {}).get("train_steps")
    if steps is None and budgets.get("diffusion") in PROFILES:
        steps = PROFILES[budgets["diffusion"]].train_steps
    return steps if isinstance(steps, int) else None


def _kind(algo: str):
    """What drives an algorithm's cost: diffusion or not, the source or not, and which gap estimator (an optimal
    transport costs far more than a classifier)."""
    from dmc.experiments.algos import ALGOS

    a = ALGOS.get(algo)
    return None if a is None else ("kind", a.diffusion, a.use_source, a.estimator)


def _median(values) -> float:
    values = [float(v) for v in values if isinstance(v, (int, float))]
    return statistics.median(values) if values else 0.0


MADE = 0.1  # a cached stage loads in under this share of the time that making it took


def _made(items, seconds=float) -> list:
    """The items (stage times, or records by ``seconds``) that made a cacheable stage: under
    ``stages_per="task"`` a task's later seeds load its stages in a fraction of a second, and a median over
    all seeds would price the making at that."""
    top = max((seconds(x) for x in items), default=0.0)
    return [x for x in items if seconds(x) >= MADE * top]


def _made_median(values) -> float:
    """The median time of a cacheable stage over the records that made it (``_made``)."""
    return _median(_made([float(v) for v in values if isinstance(v, (int, float))]))


class CostModel:
    """Per-stage medians of the records, looked up by (robot, algorithm, learner steps)."""

    def __init__(self, records: list[dict]):
        self.by_key: dict[tuple, list[dict]] = defaultdict(list)
        self.making: dict[str, float] = defaultdict(float)
        for r in records:
            s = {**r["stage_seconds"], "_diffusion_steps": _diffusion_steps(r.get("budgets"))}
            self.by_key[_robot(r["task"]), r["algo"], _steps(r)].append(s)
            self.by_key[_robot(r["task"]), _kind(r["algo"]), _steps(r)].append(s)
            self.by_key[None, r["algo"], _steps(r)].append(s)
            self.by_key[None, None, _steps(r)].append(s)
            self.making[_robot(r["task"])] = max(self.making[_robot(r["task"])], float(s.get("datasets", 0) or 0))
        self.n = len(records)

    def stages(self, task: str, algo: str, steps, diffusion_steps=None) -> tuple[dict, str]:
        """Median seconds of each stage for this job, and which records they come from."""
        for key, what in (((_robot(task), algo, steps), "same robot and algorithm"),
                          ((_robot(task), _kind(algo), steps), "same robot, an algorithm of the same kind"),
                          ((None, algo, steps), "same algorithm, other robots"),
                          ((None, None, steps), "any record of this step count")):
            rows = self.by_key.get(key)
            if rows:
                names = {k for r in rows for k in r if not k.startswith("_")}
                med = {k: (_made_median if k in STAGES else _median)(r.get(k) for r in rows) for k in names}
                basis = f"{what} ({len(rows)} records)"
                if "diffusion" in med and diffusion_steps is not None:
                    med["diffusion"], note = _diffusion_seconds(rows, diffusion_steps)
                    basis += note
                return med, basis
        return {}, "no record"


def _diffusion_seconds(rows: list[dict], steps: int) -> tuple[float, str]:
    """The diffusion stage of a job whose denoiser trains ``steps`` steps: the median of the records
    with that many, else of the others scaled by steps / theirs (said in the basis)."""
    timed = _made([r for r in rows if isinstance(r.get("diffusion"), (int, float)) and r["diffusion"] > 0],
                  lambda r: r["diffusion"])
    same = [r["diffusion"] for r in timed if r.get("_diffusion_steps") == steps]
    if same:
        return _median(same), ""
    known = [r for r in timed if r.get("_diffusion_steps")]
    if not known:
        return _made_median(r.get("diffusion") for r in rows), ""
    theirs = sorted({r["_diffusion_steps"] for r in known})
    return (_median(r["diffusion"] * steps / r["_diffusion_steps"] for r in known),
            f"; diffusion scaled from {'/'.join(map(str, theirs))}-step records to {steps}")


def _cache_index(root: Path) -> dict[str, list[tuple[dict, set]]]:
    """(config, input hashes) of every finished stage in a stage cache, by stage name."""
    out: dict[str, list[tuple[dict, set]]] = defaultdict(list)
    for marker in root.glob(f"*/*/{MARKER}"):
        try:
            rec = json.loads(read_bounded(marker))
        except (NotReadable, ValueError):
            continue
        # the keys verify_stage requires of a finished stage (a marker without `info` is not one of ours)
        if isinstance(rec, dict) and isinstance(rec.get("inputs"), dict) and "info" in rec:
            out[str(rec.get("stage"))].append((rec.get("config") or {}, {str(v) for v in rec["inputs"].values()}))
    return out


def _stages_cached(rec: dict, index) -> bool:
    """Whether the stage cache holds the expensive stages this record ran: its estimator's scores and its
    diffusion, each a finished stage on the record's own input hashes (the prior, minutes, goes with them)."""
    fields, inputs = rec.get("algo_fields"), {str(v) for v in (rec.get("inputs") or {}).values()}
    if not isinstance(fields, dict) or not inputs:  # a record that does not say what it ran
        return False
    needed = [("scores", fields.get("estimator"))] if fields.get("estimator") else []
    needed += [("diffusion", None)] if fields.get("diffusion") else []
    return all(any(ins and ins <= inputs and (est is None or cfg.get("estimator") == est) for cfg, ins in index[stage])
               for stage, est in needed)


def _made_here(records, profile, cache_root: Path) -> tuple[set, set]:
    """The (task, algorithm) pairs whose stages, and the robots whose source dataset, this machine's cache
    holds, from the records at the profile's learner steps."""
    index = _cache_index(cache_root)
    recs = [r for r in records if _steps(r) == profile.iql_steps]
    stages = {(r["task"], r["algo"]) for r in recs if _stages_cached(r, index)}
    robots = {_robot(r["task"]) for r in recs if isinstance(r.get("source_file"), str) and Path(r["source_file"]).is_file()}
    return stages, robots


def _price(jobs, done_of, model, profile, here: tuple[set, set] = (set(), set())) -> list[tuple]:
    """(job, seconds, basis) for each job, a task's first seed to go paying its stages; ``here`` holds the
    (task, algorithm) pairs and robots whose stages and sources are already in the cache (``_made_here``)."""
    def stage_key(job):
        return (job.task, job.algo) if profile.stages_per == "task" else (job.task, job.algo, job.seed)

    paid_stages = set(here[0]) if profile.stages_per == "task" else set()
    paid_robots = set(here[1])
    out = []
    for job in sorted(jobs, key=lambda j: j.seed):
        med, basis = model.stages(job.task, job.algo, profile.iql_steps, _diffusion_steps(profile.budgets()))
        seconds = 0.0
        if not done_of[job.name]:
            seconds += med.get("train", 0.0)
            if stage_key(job) not in paid_stages:
                seconds += sum(med.get(k, 0.0) for k in STAGES)
                paid_stages.add(stage_key(job))
            if _robot(job.task) not in paid_robots:
                seconds += model.making.get(_robot(job.task), 0.0)
                paid_robots.add(_robot(job.task))
        out.append((job, seconds, basis))
    return out


def predict(jobs, profile, paths, cache_root: Path | None = None) -> dict:
    """The predicted core-seconds of ``jobs`` (``dmc.experiments.sweep.Job``) under ``profile``
    (a ``RunProfile``), from the records under ``paths``: per task, per job and in all, with what the stage
    cache under ``cache_root`` (default this machine's) holds free; ``core_hours_uncached`` is the total
    with an empty cache."""
    records = _records(paths)
    model = CostModel(records)
    here = _made_here(records, profile, Path(cache_root) if cache_root else stages_root())
    done_of = {j.name: (j.folder / "result.json").exists() or j.published_record() is not None for j in jobs}
    per_task: dict[str, float] = {j.task: 0.0 for j in jobs}  # the grid's task order
    rows = []
    fresh = {job.name: seconds for job, seconds, _ in _price(jobs, done_of, model, profile)}
    for job, seconds, basis in _price(jobs, done_of, model, profile, here):
        per_task[job.task] += seconds
        rows.append({"name": job.name, "done": done_of[job.name], "seconds": seconds,
                     "seconds_uncached": fresh[job.name], "basis": basis})
    return {"records": model.n, "jobs": rows, "tasks": dict(per_task), "core_hours": sum(per_task.values()) / 3600,
            "core_hours_uncached": sum(fresh.values()) / 3600}


def format_plan(plan: dict) -> str:
    lines = [f"predicted from {plan['records']} records' stage times (one core each):"]
    for task, s in plan["tasks"].items():
        n = sum(1 for j in plan["jobs"] if j["name"].startswith(task + "-") and not j["done"])
        lines.append(f"  {task:28s} {n:3d} runs to go  {s / 3600:6.2f} core-hours")
    todo = sum(1 for j in plan["jobs"] if not j["done"])
    guesses = sorted({j["basis"].split("; ", 1)[0] for j in plan["jobs"]
                      if not j["done"] and not j["basis"].startswith("same robot")})
    scaled = sorted({j["basis"].split("; ", 1)[1] for j in plan["jobs"] if not j["done"] and "; diffusion scaled" in j["basis"]})
    lines.append(f"  in all: {todo} runs to go, {plan['core_hours']:.1f} core-hours")
    extra = plan.get("core_hours_uncached", plan["core_hours"]) - plan["core_hours"]
    if extra > 0.05:
        lines.append(f"  (the sources and stages already in this machine's cache cost nothing; with an empty cache "
                     f"{plan['core_hours_uncached']:.1f} core-hours)")
    for g in guesses:
        lines.append(f"  (some jobs have no record of their own robot and algorithm: {g})")
    for g in scaled:
        lines.append(f"  (some jobs have no record of their denoiser's training steps: {g}, an upper bound)")
    return "\n".join(lines)
