"""Sweeps: a grid of (task, algo, seed) runs of ``pipeline.run``, locally or on Ray.

Every run lives in ``<out>/runs/<name>/`` and is resumable there (stages are cached by content,
training resumes from its checkpoint), so rerunning a sweep skips what finished and continues
what was interrupted. Finished runs are appended to ``<out>/results.jsonl``, one record a line;
a run that fails twice (the retry) gets a ``"status": "failed"`` line and the sweep goes on.

The local backend starts one fresh process per run (``spawn``): a run that crashes the
interpreter (or is killed for memory) cannot take the others down, and each process pins JAX to
``threads`` threads so that ``cores // threads`` runs share the machine without oversubscribing it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing as mp
import os
import pickle
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from dmc.errors import DmcError
from dmc.names import check_name
from dmc.paths import FolderBusy, NotReadable, folder_lock, naming, read_bounded, write_text_atomic
from dmc.process import end_with_parent

BACKENDS = ("local", "ray")
FOLDER_KEYS = ("out", "publish")  # a sweep file's folders: relative, inside the current folder
CONFIG_LIMIT = 2**20  # bytes of a sweep file (a grid of 72 tasks is ~3 KB)


@dataclass(frozen=True)
class SweepSpec:
    tasks: tuple[str, ...]
    algos: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    profile: str = "cpu"
    overrides: tuple[str, ...] = ()  # ``--set FIELD=VALUE`` items, applied to every run
    out: str = "sweeps/sweep"
    backend: str = "local"
    address: str | None = None  # Ray cluster address (None: start a local Ray)
    workers: int | None = None  # concurrent runs (None: cores // threads)
    threads: int = 1  # CPU threads per run
    retries: int = 1
    wandb: bool = False
    publish: str | None = None  # also write each finished record to <publish>/<profile>/<name>.json
    data: tuple = ()  # ((task, "source" | "target", file), ...): given datasets instead of made ones
    target_dir: str | None = None  # folder of the published OTDF target files (as dmc run --target-dir)
    log_every: int | None = None  # training losses every N learner steps (None: dmc run's default, 1000)
    also: tuple = ()  # ((tasks, algos, seeds), ...): further grids run with this one (a campaign's baselines)


@dataclass(frozen=True)
class Job:
    task: str
    algo: str
    seed: int
    profile: str
    overrides: tuple[str, ...]
    runs_dir: str
    wandb: bool = False
    publish: str | None = None
    source: str | None = None  # dataset files for this job's task (None: made by the pipeline)
    target: str | None = None
    runner: Callable | None = None  # a module-level function with pipeline.run's signature (None: pipeline.run)
    target_dir: str | None = None
    log_every: int | None = None  # passed on only where set, so a custom runner need not take it

    @property
    def profile_name(self) -> str:  # the profile renamed by its overrides (cpu+3d18ce)
        from dmc.experiments.profiles import get_run_profile, parse_run_overrides

        return get_run_profile(self.profile, **parse_run_overrides(list(self.overrides), self.profile)).name

    @property
    def name(self) -> str:  # the pipeline's default name
        return f"{self.task}-{self.algo}-{self.profile_name}-s{self.seed}"

    @property
    def folder(self) -> Path:
        return Path(self.runs_dir) / self.name

    def published_record(self) -> dict | None:
        """This job's record in ``publish/<profile>/<name>.json``, if one was published before (by this
        sweep on another machine, or by ``dmc run --publish``): the committed records are what a
        campaign resumes from, as its run folders are not committed. Only for jobs on the task's own
        datasets (given files would need their hashes compared), and only a record of this very job."""
        if self.publish is None or self.source is not None or self.target is not None:
            return None
        path = Path(self.publish) / self.profile_name / f"{self.name}.json"
        if not path.is_file():
            return None
        try:
            rec = json.loads(read_bounded(path))
        except (NotReadable, ValueError) as e:
            raise DmcError(f"{path}: a published record this sweep would skip on is not readable JSON ({e}); "
                           "move it away to rerun the job") from None
        mine = {"task": self.task, "algo": self.algo, "seed": self.seed, "profile": self.profile_name}
        if not isinstance(rec, dict) or any(rec.get(k) != v for k, v in mine.items()):
            raise DmcError(f"{path}: a published record under this job's name is not this job's (expected "
                           f"{mine}); move it away to rerun the job")
        return rec


def _as_tuple(value, key: str, source: str, kind=str) -> tuple:
    if isinstance(value, str):
        value = [v for v in value.split(",") if v.strip()]
    if isinstance(value, (int, float)) and kind is int:
        value = [value]
    if not isinstance(value, (list, tuple)) or not value:
        raise DmcError(f"{source}: {key!r} must be a non-empty list or comma-separated string")
    try:
        return tuple(kind(v.strip() if isinstance(v, str) else v) for v in value)
    except (TypeError, ValueError):
        raise DmcError(f"{source}: {key!r} has a value that is not a valid {kind.__name__}: {value!r}") from None


def _seeds(value, source: str) -> tuple[int, ...]:
    """Seeds as whole numbers >= 0: ``0.5`` would be truncated, ``true`` read as 1, ``-1`` is no seed."""
    seeds = []
    for v in _as_tuple([value] if isinstance(value, (int, float)) else value, "seeds", source, lambda x: x):
        if isinstance(v, str) and v.isascii() and v.isdigit():
            v = int(v)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise DmcError(f"{source}: 'seeds' value {v!r}: expected an integer >= 0")
        seeds.append(v)
    return tuple(seeds)


def _data_items(data, source: str) -> tuple:
    """``{task: {source: FILE, target: FILE}}`` (YAML) or ``(task, role, file)`` triples -> sorted triples."""
    if isinstance(data, dict):
        items = []
        for task, roles in data.items():
            if not isinstance(roles, dict) or not set(roles) <= {"source", "target"}:
                raise DmcError(f"{source}: data.{task} must map 'source' and/or 'target' to a dataset file")
            items += [(task, role, str(path)) for role, path in roles.items()]
        return tuple(sorted(items))
    try:
        return tuple(sorted((str(t), str(r), str(p)) for t, r, p in data))
    except (TypeError, ValueError):
        raise DmcError(f"{source}: data must be {{task: {{source: FILE, target: FILE}}}}") from None


def _also_items(also, source: str, seeds: tuple[int, ...] | None) -> tuple:
    """``also: [{tasks: [...], algos: [...], seeds: [...]}, ...]`` -> ((tasks, algos, seeds), ...);
    a block without seeds takes the sweep's."""
    if not isinstance(also, (list, tuple)):
        raise DmcError(f"{source}: 'also' must be a list of {{tasks, algos, seeds}} grids")
    items = []
    for i, block in enumerate(also):
        where = f"{source}: also[{i}]"
        if isinstance(block, dict):
            bad = sorted(set(block) - {"tasks", "algos", "seeds"})
            if bad or not {"tasks", "algos"} <= set(block):
                raise DmcError(f"{where} must have 'tasks' and 'algos' (and optionally 'seeds'), got "
                               f"{', '.join(map(str, block)) or 'nothing'}")
            block = (block["tasks"], block["algos"], block.get("seeds", seeds if seeds is not None else DEFAULT_SEEDS))
        try:
            tasks, algos, bseeds = block
        except (TypeError, ValueError):
            raise DmcError(f"{where} must be a mapping with 'tasks', 'algos' and 'seeds'") from None
        tasks, algos = _as_tuple(tasks, "tasks", where), _as_tuple(algos, "algos", where)
        for key, names in (("tasks", tasks), ("algos", algos)):
            for name in names:
                check_name(name, f"{where}: {key}")
        items.append((tasks, algos, _seeds(bseeds, where)))
    return tuple(items)


GRID_KEYS = ("tasks", "algos", "seeds")
DEFAULT_SEEDS = next(f.default for f in dataclasses.fields(SweepSpec) if f.name == "seeds")


def _sliced(grids: list[tuple], flags: dict, source: str) -> list[tuple]:
    """A sweep file's grids cut to the slice that ``--tasks``/``--algos``/``--seeds`` ask for: with a
    file, these flags choose a slice of its grids (a campaign and its baselines), so a grid outside the
    slice runs nothing, and a value in none of the file's grids is refused rather than run."""
    wanted = []
    for i, key in enumerate(GRID_KEYS):
        if flags.get(key) is None:
            wanted.append(None)
            continue
        values = _seeds(flags[key], f"--{key}") if key == "seeds" else _as_tuple(flags[key], key, f"--{key}")
        known = {v for g in grids for v in g[i]}
        missing = [str(v) for v in values if v not in known]
        if missing:
            raise DmcError(f"--{key} {','.join(missing)}: not in the grids of {source} "
                           f"({', '.join(map(str, sorted(known, key=str)))}); a slice of a sweep file takes "
                           "values from its grids (run without the file, or add them to it)")
        wanted.append(set(values))
    cut = [tuple(tuple(v for v in vals if keep is None or v in keep) for vals, keep in zip(g, wanted)) for g in grids]
    cut = [g for g in cut if all(g)]
    if not cut:
        asked = " ".join(f"--{k} {','.join(map(str, flags[k])) if isinstance(flags[k], (list, tuple)) else flags[k]}"
                         for k in GRID_KEYS if flags.get(k) is not None)
        raise DmcError(f"the slice {asked} "
                       f"selects no run of {source}: no one grid of it has all of these")
    return cut


def load_config(path: "str | os.PathLike", **flags) -> SweepSpec:
    """A sweep from a YAML file (keys: tasks, algos, seeds, profile, set, out, backend, address,
    workers, threads, retries, wandb, publish, target_dir, log_every, data, also); ``flags`` that are
    not None override the file.
    ``also: [{tasks: [...], algos: [...], seeds: [...]}, ...]`` adds further grids to the sweep (a
    campaign's baselines on some of its tasks). The ``tasks``, ``algos`` and ``seeds`` flags do not
    override the file: they choose a slice of its grids (``_sliced``).
    ``data: {task: {source: FILE, target: FILE}}`` gives a task's datasets (e.g. the published target
    files) instead of making them; relative paths are taken from the config file's folder.
    ``out`` and ``publish`` in the file must be relative folders without ``..`` or hidden parts (a
    sweep file cannot write elsewhere; ``flags`` can). There is no ``runner`` key: the code a sweep
    runs is chosen in Python (``run_sweep(spec, runner=...)``), never by a file."""
    import yaml

    path = Path(path)
    if not path.exists():
        raise DmcError(f"sweep config {path} does not exist")
    try:
        raw = yaml.load(read_bounded(path, CONFIG_LIMIT).decode(), Loader=_loader()) or {}
    except NotReadable as e:
        raise DmcError(f"sweep config {e}") from None
    except UnicodeDecodeError:
        raise DmcError(f"sweep config {path}: not UTF-8 text") from None
    except _Refused as e:
        raise DmcError(f"sweep config {path}, line {e.line}: {e}") from None
    except yaml.YAMLError as e:
        raise DmcError(f"sweep config {path}: not valid YAML ({e})") from None
    if not isinstance(raw, dict):
        raise DmcError(f"sweep config {path}: expected a mapping of keys, got {type(raw).__name__}")
    raw = {k.replace("-", "_"): v for k, v in raw.items()}
    for key in FOLDER_KEYS:
        if raw.get(key) is not None and flags.get(key) is None:
            _check_folder(raw[key], key, str(path))
    if isinstance(raw.get("data"), dict):
        raw["data"] = {t: {r: os.path.normpath(path.parent / f) if isinstance(f, str) and not Path(f).is_absolute() else f
                           for r, f in roles.items()} if isinstance(roles, dict) else roles
                       for t, roles in raw["data"].items()}
    if "set" in raw:
        s = raw.pop("set")
        raw["overrides"] = [f"{k}={v}" for k, v in s.items()] if isinstance(s, dict) else s
    # the grid keys the file gives are sliced by the flags; those it leaves out the flags fill in
    slice_by = {k: flags[k] for k in GRID_KEYS if flags.get(k) is not None and raw.get(k) is not None}
    flags = {k: v for k, v in flags.items() if v is not None and k not in slice_by}
    return make_spec(str(path), slice_by=slice_by, **{**raw, **flags})


class _Refused(Exception):
    """YAML that parses but is not accepted in a sweep file; ``line`` is 1-based."""

    def __init__(self, message: str, mark):
        super().__init__(message)
        self.line = mark.line + 1


def _loader():
    """``yaml.SafeLoader`` without anchors and aliases, whose mappings refuse a repeated key. Why: aliases
    let a 1 KB file expand into billions of values (the "billion laughs"), and a repeated key would
    silently replace the first (two ``tasks:`` lines run only the second grid)."""
    import yaml

    class SweepLoader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
                raise _Refused("YAML anchors and aliases (&name, *name) are not accepted in a sweep file (they can "
                               "expand a small file into billions of values); write the values out", event.start_mark)
            return super().compose_node(parent, index)

        def construct_mapping(self, node, deep=False):
            seen = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    if key in seen:
                        raise _Refused(f"key {key!r} appears twice (first at line {seen[key]}); a sweep file gives "
                                       "each key once", key_node.start_mark)
                    seen[key] = key_node.start_mark.line + 1
                except TypeError:  # an unhashable key: SafeLoader says so
                    break
            return super().construct_mapping(node, deep=deep)

    return SweepLoader


def _check_folder(value, key: str, source: str) -> None:
    """A folder from a sweep file: relative, each part a plain name (no ``..``, nothing hidden)."""
    if not isinstance(value, str):
        raise DmcError(f"{source}: {key} must be a folder (a string), got {type(value).__name__} {value!r}")
    if Path(value).is_absolute() or value.startswith("\\") or value[1:3] in (":/", ":\\"):
        raise DmcError(f"{source}: {key} {value!r} is an absolute path; a sweep file's {key} must be a folder "
                       f"relative to the current one (give --{key} on the command line to write elsewhere)")
    for part in value.split("/"):
        if part not in ("", "."):
            check_name(part, f"{source}: {key} {value!r}: part")


def make_spec(source: str = "sweep", slice_by: dict | None = None, **kw) -> SweepSpec:
    """Validate and normalise sweep settings (from a file or flags); ``source`` names them in errors.
    Task, algorithm and profile names become folder names, so each must pass ``dmc.names.check_name``.
    ``slice_by``: ``--tasks/--algos/--seeds`` values that cut the grids to a slice (``_sliced``)."""
    if "runner" in kw:
        raise DmcError(f"{source}: key 'runner' is not accepted: a sweep's settings cannot choose the code it runs "
                       "(it would import and call any module); from Python, pass run_sweep(spec, runner=function)")
    fields = {f.name for f in dataclasses.fields(SweepSpec)}
    bad = sorted(set(kw) - fields)
    if bad:
        raise DmcError(f"{source}: unknown key(s) {', '.join(bad)}; expected {', '.join(sorted(fields))}")
    for key in ("tasks", "algos"):
        if key not in kw or kw[key] is None:
            raise DmcError(f"{source}: {key!r} is required")
    kw["tasks"] = _as_tuple(kw["tasks"], "tasks", source)
    kw["algos"] = _as_tuple(kw["algos"], "algos", source)
    for key in ("tasks", "algos"):
        for name in kw[key]:
            check_name(name, f"{source}: {key}")
    if kw.get("profile") is not None:
        check_name(kw["profile"], f"{source}: profile")
    if "seeds" in kw:
        kw["seeds"] = _seeds(kw["seeds"], source)
    if "overrides" in kw:
        kw["overrides"] = tuple(kw["overrides"] or ())
    if "data" in kw:
        kw["data"] = _data_items(kw["data"], source)
    if "also" in kw:
        kw["also"] = _also_items(kw["also"] or (), source, kw.get("seeds"))
    if slice_by:
        grids = [(kw["tasks"], kw["algos"], kw.get("seeds", DEFAULT_SEEDS)), *kw.get("also", ())]
        grids = _sliced(grids, slice_by, source)
        kw.update(zip(GRID_KEYS, grids[0]))
        kw["also"] = tuple(grids[1:])
    spec = SweepSpec(**kw)
    if spec.backend not in BACKENDS:
        raise DmcError(f"{source}: backend {spec.backend!r}; expected one of {', '.join(BACKENDS)}")
    for key in ("threads", "retries"):
        if int(getattr(spec, key)) < (1 if key == "threads" else 0):
            raise DmcError(f"{source}: {key} must be ≥ {1 if key == 'threads' else 0}")
    if spec.workers is not None and spec.workers < 1:
        raise DmcError(f"{source}: workers must be ≥ 1")
    if spec.log_every is not None and (isinstance(spec.log_every, bool) or not isinstance(spec.log_every, int)
                                       or spec.log_every < 1):
        raise DmcError(f"{source}: log_every must be a whole number of learner steps ≥ 1, got {spec.log_every!r}")
    if spec.target_dir is not None and not (isinstance(spec.target_dir, str) and Path(spec.target_dir).is_dir()):
        raise DmcError(f"{source}: target_dir {spec.target_dir!r} is not a folder (of the published OTDF target "
                       "files; fill one with dmc data fetch otdf)")
    return spec


def plan(spec: SweepSpec, runner: Callable | None = None) -> list[Job]:
    """The grid as jobs, validated up front so that a typo fails before hours of compute.
    ``runner``: a module-level function with ``pipeline.run``'s signature, run for every job instead of
    it (the tests use this to inject failures); it is sent to the workers by reference, so it must be
    importable there."""
    from dmc.experiments.algos import get_algo
    from dmc.experiments.profiles import get_run_profile, parse_run_overrides
    from dmc.experiments.tasks import parse_task

    grids = [(spec.tasks, spec.algos, spec.seeds), *spec.also]
    tasks = list(dict.fromkeys(t for g in grids for t in g[0]))  # the order of first mention
    algos = list(dict.fromkeys(a for g in grids for a in g[1]))
    seeds = list(dict.fromkeys(s for g in grids for s in g[2]))
    if runner is None:  # a custom runner may have its own tasks and algos
        for t in tasks:
            parse_task(t)
        for a in algos:
            get_algo(a)
    else:
        _check_runner(runner)
    get_run_profile(spec.profile, **parse_run_overrides(list(spec.overrides), spec.profile))
    runs_dir = str(Path(spec.out) / "runs")
    files: dict[tuple[str, str], str] = {}
    for task, role, path in spec.data:
        if task not in tasks:
            raise DmcError(f"sweep data: task {task!r} is not in the sweep's tasks ({', '.join(tasks)})")
        if not Path(path).exists():
            raise DmcError(f"sweep data: {task} {role} file {path} does not exist")
        files[task, role] = str(path)
    cells = sorted(((s, t, a) for g_tasks, g_algos, g_seeds in grids
                    for s in g_seeds for t in g_tasks for a in g_algos),
                   key=lambda c: (seeds.index(c[0]), tasks.index(c[1]), algos.index(c[2])))  # seed-major, see below
    jobs = [Job(t, a, s, spec.profile, spec.overrides, runs_dir, spec.wandb, spec.publish,
                files.get((t, "source")), files.get((t, "target")), runner, spec.target_dir, spec.log_every)
            for s, t, a in cells]
    # seed-major: every task's first seed runs before any second seed, so that under stages_per=task a
    # worker never waits on the stage lock while another worker makes the stages its seed shares
    unique: dict[str, Job] = {}
    for job in jobs:  # "tasks: a,a" or "seeds: 0,00" would run the same job twice in one folder
        unique.setdefault(check_name(job.name, "sweep run name"), job)
    if len(unique) < len(jobs):
        print(f"[sweep] {len(jobs) - len(unique)} repeated job(s) of the grid dropped (same task, algo, seed "
              "and profile)", file=sys.stderr, flush=True)
    return list(unique.values())


def execute(job: Job) -> dict:
    """Run one job in this process (a worker's body; also what Ray runs); its record also lands in
    ``<run>/result.json``, the mark of a finished run."""
    from dmc.experiments.profiles import get_run_profile, parse_run_overrides

    profile = get_run_profile(job.profile, **parse_run_overrides(list(job.overrides), job.profile))
    given = {k: v for k, v in (("source", job.source), ("target", job.target), ("target_dir", job.target_dir),
                               ("log_every", job.log_every)) if v is not None}
    runner = job.runner
    if runner is None:
        from dmc.experiments.pipeline import run as runner
    record = runner(job.task, job.algo, profile, job.seed, runs_dir=job.runs_dir, name=job.name,
                                  quiet=True, wandb=job.wandb, publish=job.publish, **given)
    if not (job.folder / "result.json").exists():
        write_text_atomic(job.folder / "result.json", json.dumps(record, indent=2, default=float))
    return record


def _check_runner(runner) -> None:
    if not callable(runner):
        raise DmcError(f"runner {runner!r}: expected a function with pipeline.run's signature")
    try:
        pickle.dumps(runner)
    except (pickle.PicklingError, AttributeError, TypeError) as e:
        raise DmcError(f"runner {runner!r}: must be a module-level function, importable in the worker "
                       f"processes ({e})") from None


def _single_thread_env(threads: int) -> None:
    """Pin JAX/XLA and BLAS to ``threads`` threads; must run before JAX initialises its backend."""
    if threads == 1:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)


def gpu_memory_share(workers: int) -> dict[str, str]:
    """Each of ``workers`` processes on one accelerator gets an equal share of its memory (JAX's
    default preallocates 75% in every process, so a second worker would fail to start). A user's own
    XLA_PYTHON_CLIENT_MEM_FRACTION or XLA_PYTHON_CLIENT_PREALLOCATE wins; CPU runs ignore both."""
    if workers <= 1 or {"XLA_PYTHON_CLIENT_MEM_FRACTION", "XLA_PYTHON_CLIENT_PREALLOCATE"} & set(os.environ):
        return {}
    return {"XLA_PYTHON_CLIENT_MEM_FRACTION": f"{0.9 / workers:.3f}"}


def slot_cores(slot: int, threads: int, cores: list[int]) -> list[int] | None:
    """The cores worker ``slot`` is pinned to (one process per core, as the benchmarks were timed),
    or None where there are fewer cores than slots need (then the OS schedules)."""
    lo = slot * threads
    return cores[lo:lo + threads] if lo + threads <= len(cores) else None


def _process_main(job: Job, threads: int, slot: int = 0, workers: int = 1) -> None:
    """Entry point of a local worker process: pinned to its slot's cores, with its share of an
    accelerator's memory; output to the run's log, a traceback to error.txt. It ends with the sweep:
    a sweep killed by any signal leaves no worker training on (the rerun resumes the run)."""
    end_with_parent()
    _single_thread_env(threads)
    os.environ.update(gpu_memory_share(workers))
    if hasattr(os, "sched_setaffinity"):
        pinned = slot_cores(slot, threads, sorted(os.sched_getaffinity(0)))
        if pinned:
            os.sched_setaffinity(0, pinned)
    job.folder.mkdir(parents=True, exist_ok=True)
    with open(job.folder / "log.txt", "a") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            execute(job)
        except BaseException:
            write_text_atomic(job.folder / "error.txt", traceback.format_exc())
            sys.stdout.flush()
            os._exit(1)
    os._exit(0)


def _failure(job: Job, code: int | None) -> str:
    err = job.folder / "error.txt"
    if err.exists():
        lines = [ln for ln in err.read_text().strip().splitlines() if ln.strip()]
        return lines[-1] if lines else "failed"
    return f"worker exited with code {code}"


def _append(path: Path, record: dict) -> None:
    """One JSON line, flushed and fsynced: a kill can tear only the line being written."""
    torn = False
    if path.exists() and path.stat().st_size > 0:
        with open(path, "rb") as f:
            f.seek(-1, os.SEEK_END)
            torn = f.read(1) != b"\n"
    with naming(path), open(path, "a") as f:  # a full disk names the file
        f.write(("\n" if torn else "") + json.dumps(record, default=float) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _local(jobs: list[Job], spec: SweepSpec, on_done) -> None:
    ctx = mp.get_context("spawn")
    workers = spec.workers or max(1, _cores() // spec.threads)
    queue = [(job, 0) for job in jobs]  # (job, attempts so far)
    running: list[tuple[mp.Process, Job, int, int]] = []  # (process, job, attempts, slot)
    try:
        _schedule(ctx, queue, running, workers, spec, on_done)
    finally:  # Ctrl-C or an error here: stop the workers; their runs resume on the next sweep
        for proc, *_ in running:
            proc.terminate()
            proc.join()


def _schedule(ctx, queue, running, workers, spec, on_done) -> None:
    while queue or running:
        while queue and len(running) < workers:
            job, tries = queue.pop(0)
            (job.folder / "error.txt").unlink(missing_ok=True)
            slot = min(set(range(workers)) - {r[3] for r in running})  # a free slot: its cores are idle
            proc = ctx.Process(target=_process_main, args=(job, spec.threads, slot, workers), name=job.name)
            proc.start()
            running.append((proc, job, tries + 1, slot))
        time.sleep(0.2)
        for item in list(running):
            proc, job, tries, _ = item
            if proc.is_alive():
                continue
            proc.join()
            running.remove(item)
            ok = proc.exitcode == 0 and (job.folder / "result.json").exists()
            if ok:
                on_done(job, json.loads((job.folder / "result.json").read_text()), None, tries)
            elif tries <= spec.retries:
                queue.insert(0, (job, tries))
            else:
                on_done(job, None, _failure(job, proc.exitcode), tries)


def _ray(jobs: list[Job], spec: SweepSpec, on_done) -> None:
    try:
        import ray
    except ImportError:
        raise DmcError("--backend ray needs Ray: pip install 'dmc[ray]'") from None
    if not ray.is_initialized():
        init = {"address": spec.address} if spec.address else {"num_cpus": spec.workers or _cores()}
        ray.init(ignore_reinit_error=True, log_to_driver=False, include_dashboard=False, **init)

    threads = spec.threads

    @ray.remote(num_cpus=threads, max_retries=0)
    def remote(job: Job) -> dict:
        _single_thread_env(threads)
        return execute(job)

    pending = {remote.remote(job): (job, 1) for job in jobs}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        job, tries = pending.pop(ready[0])
        try:
            on_done(job, ray.get(ready[0]), None, tries)
        except Exception as e:  # a failed task: its exception, re-raised by ray.get
            if tries <= spec.retries:
                pending[remote.remote(job)] = (job, tries + 1)
            else:
                cause = getattr(e, "cause", None) or e
                on_done(job, None, f"{type(cause).__name__}: {cause}".splitlines()[0], tries)


def run_sweep(spec: SweepSpec, quiet: bool = False, runner: Callable | None = None) -> dict:
    """Run every job of ``spec`` that has not finished; return a summary of the sweep.
    ``runner``: run instead of ``pipeline.run`` for every job (see ``plan``); Python only.

    Summary: ``total``, ``skipped`` (finished before), ``finished``, ``failed`` (list of
    {name, error, attempts}), ``results`` (the JSONL path), ``seconds``. Refused while another
    sweep holds the same ``out``.
    """
    jobs = plan(spec, runner)
    out = Path(spec.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as held:  # two sweeps on one folder would log a run twice, or as failed
        try:
            held.enter_context(folder_lock(out, wait=False))
        except FolderBusy as e:
            raise DmcError(f"--out {out}: another dmc sweep is running on this folder ({e.holder}); wait for "
                           "it to finish or give another --out") from None
        return _run_locked(spec, jobs, out, quiet)


def _run_locked(spec: SweepSpec, jobs: list[Job], out: Path, quiet: bool) -> dict:
    from tqdm import tqdm

    write_text_atomic(out / "sweep.json", json.dumps(dataclasses.asdict(spec), indent=2))
    results = out / "results.jsonl"
    logged = _logged_names(results)
    todo, skipped = [], 0
    for job in jobs:
        res = job.folder / "result.json"
        published = None if res.exists() else job.published_record()
        if res.exists() or published is not None:
            skipped += 1
            if job.name not in logged:  # finished (here or where it was published), not yet logged here
                _append(results, {**(published or json.loads(res.read_text())), "run": job.name})
        else:
            todo.append(job)
    failed: list[dict] = []
    finished = 0
    bar = tqdm(total=len(jobs), initial=skipped, disable=quiet, desc="sweep", unit="run")
    t0 = time.time()

    def on_done(job: Job, record: dict | None, error: str | None, tries: int) -> None:
        nonlocal finished
        if record is not None:
            finished += 1
            _append(results, {**record, "run": job.name, "attempts": tries})
            ns = record["normalized_score"]
            if not quiet:
                bar.write(f"[sweep] {job.name}: last {ns['last']:.1f}, best {ns['best']:.1f}")
        else:
            failed.append({"name": job.name, "error": error, "attempts": tries})
            _append(results, {"status": "failed", "run": job.name, "task": job.task, "algo": job.algo,
                              "seed": job.seed, "profile": job.profile, "error": error, "attempts": tries})
            if not quiet:
                bar.write(f"[sweep] {job.name} FAILED after {tries} attempt(s): {error}")
        bar.update(1)

    if todo:
        (_local if spec.backend == "local" else _ray)(todo, spec, on_done)
    bar.close()
    return {"total": len(jobs), "skipped": skipped, "finished": finished, "failed": failed,
            "results": str(results), "seconds": time.time() - t0}


def _logged_names(path: Path) -> set[str]:
    names = set()
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # a torn last line
                continue
            if rec.get("status") != "failed" and "run" in rec:
                names.add(rec["run"])
    return names
