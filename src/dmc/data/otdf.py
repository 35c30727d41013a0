"""The 24 published OTDF target files (Lyu et al., ICLR 2025): the target data of the paper's 72 tasks.

One file per robot x shift x target quality, from the ``datasets/`` folder of the public repository
``dmksjfl/OTDF`` at commit ``41e2e62``; each is pinned here by its sha256. The repository has no
licence, so the files are not bundled: ``fetch`` copies them from a folder or downloads them.

Where a task's file is looked for (the first that is set; one folder, never a search):
  1. ``target_dir`` (``--target-dir``)
  2. ``$DMC_TARGET_DIR``
  3. ``$DMC_HOME/targets/otdf``
The file's sha256 is checked every time it is resolved. Hashing is not cached: all 24 files
(19 MB) hash in about 0.05 s, one file in a few milliseconds, so a sidecar would only add a way to
be stale.
"""

from __future__ import annotations

import fnmatch
import hashlib
import os
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from dmc.data.qualities import QUALITIES, TARGET_SHORT
from dmc.errors import DmcError
from dmc.paths import atomic_path, dmc_home, file_sha256

REPO = "dmksjfl/OTDF"
COMMIT = "41e2e626844bd6b65e2316a418ce4d6df4bbe775"
URL = f"https://github.com/{REPO}/raw/{COMMIT}/datasets/{{name}}"  # GitHub's raw path, pinned to the commit
ENV_VAR = "DMC_TARGET_DIR"
FETCH_HINT = "dmc data fetch otdf --from DIR (a folder holding the files) or dmc data fetch otdf (download)"

ROBOTS = ("hopper", "walker2d", "halfcheetah", "ant")
SHIFT_PART = {"gravity": "gravity_0.5", "kinematic": "kinematic"}
QUALITY_PART = {"medium": "medium", "medium-expert": "medium_expert", "expert": "expert"}
QUALITY_SHORT = {q: QUALITIES[q] for q in TARGET_SHORT}

# sha256 of each published file (shared/data/otdf/README.md; checked against the files with sha256sum).
SHA256 = {
    "ant_gravity_0.5_expert.hdf5": "6edcb14395e03334038232454e7f89067e5d85d9f665f2cd907e790b3e0c0cda",
    "ant_gravity_0.5_medium.hdf5": "4bf33524bfd0771589475bf6fba09f68a79d6a3ce572599f3f31ac9b58692dbd",
    "ant_gravity_0.5_medium_expert.hdf5": "ffb334b4814048ed2ddd80d4063b4bc837d0114a6d4cdb2cb0709b18fd516f91",
    "ant_kinematic_expert.hdf5": "02213b065b39870a8d7e5f55dbae031d645539c381fb6b2ff5233f2a9edac4b4",
    "ant_kinematic_medium.hdf5": "3f35217192a01095d391b7253841e866f737e52dc0b75a7f51e60b7defb01169",
    "ant_kinematic_medium_expert.hdf5": "ebb1b49199bfc106539e637099ba42ef9c05c63c436b1d5c38139fdf2969587a",
    "halfcheetah_gravity_0.5_expert.hdf5": "f75125ed80852a6855a4316b3ba4b1762c4bac2575fb8f058c02138f65649bde",
    "halfcheetah_gravity_0.5_medium.hdf5": "e78575924145cd27532a1add69dcd6da3861a5fb958182fc46fd8884097b464d",
    "halfcheetah_gravity_0.5_medium_expert.hdf5": "239bc9c9d2f8248bb45fdc1634e8a263fd71fc1f2a9141c604e2e1fdd6f0071a",
    "halfcheetah_kinematic_expert.hdf5": "06dbcf21937b1a7a5a57b0e21be36437dc336a62ee31b75824da9752a67323c3",
    "halfcheetah_kinematic_medium.hdf5": "c12a9b355541709ce1e6138e30b124bcb635b628273b57872916183de1712b22",
    "halfcheetah_kinematic_medium_expert.hdf5": "b4c8f6001d1c7bcb6e3930e9365414713ff838423527e2037fd83ec7cb8348af",
    "hopper_gravity_0.5_expert.hdf5": "0fe41f8cfe9364e8d61ebbcd54714ce6dce85b41ff69e7018c6a6c7fb2c544b6",
    "hopper_gravity_0.5_medium.hdf5": "827ad7f2a64801d797a7b0b4920fd856ce1071ba00fbed5e09a55f2819f263a7",
    "hopper_gravity_0.5_medium_expert.hdf5": "05c760ed47b3f015b6d7c6d094d22b1c69202992e9707f74858d8e489ea2e8ac",
    "hopper_kinematic_expert.hdf5": "07717b41f8e64d06dc890021b12b3196121ad98780bd3ce793b2e79b28eeaa7d",
    "hopper_kinematic_medium.hdf5": "9852f7a254595a804be1486d22d1428aee082826d1875726cfafde996b86551a",
    "hopper_kinematic_medium_expert.hdf5": "c225011c78e268e427a4229c86141a86deef456e8f18ecde04c4c4b48aec58d2",
    "walker2d_gravity_0.5_expert.hdf5": "3524350db887e4b1362d1e64b3f1fa7a7b3ead098c2d1cbde7300481e7a23fb3",
    "walker2d_gravity_0.5_medium.hdf5": "46be0e8f4fac6c4634da2b32c2dcdb57afb57f0d488104ce3bf4610980948dd0",
    "walker2d_gravity_0.5_medium_expert.hdf5": "569fb555c35297edfb6ff19a0bcaffb44fb80589c4bc1bf7c88567183eca374d",
    "walker2d_kinematic_expert.hdf5": "71b0f787bd48cc699552fc7f121f6f33ab58e6e5e905578e0f0a8fed84042fc6",
    "walker2d_kinematic_medium.hdf5": "dd03cd6418d139f440c51461165c18cb81f7d726c48c1dce12ab04bf463554be",
    "walker2d_kinematic_medium_expert.hdf5": "34821cb72e53c2173ad7a53c583b7696386fb0cdfd8477a5802a4e1d030d1092",
}


@dataclass(frozen=True)
class PublishedFile:
    robot: str
    shift: str
    quality: str  # long form: medium, medium-expert, expert
    name: str
    sha256: str

    @property
    def url(self) -> str:
        return URL.format(name=self.name)


def _file_name(robot: str, shift: str, quality: str) -> str:
    return f"{robot}_{SHIFT_PART[shift]}_{QUALITY_PART[quality]}.hdf5"


# (robot, shift, target quality) -> the published file
PUBLISHED: dict[tuple[str, str, str], PublishedFile] = {
    (r, s, q): PublishedFile(r, s, q, _file_name(r, s, q), SHA256[_file_name(r, s, q)])
    for r in ROBOTS for s in SHIFT_PART for q in QUALITY_PART
}
BY_NAME: dict[str, PublishedFile] = {f.name: f for f in PUBLISHED.values()}
assert set(BY_NAME) == set(SHA256), "the table's file names and the sha256 list disagree"


def _key(task) -> tuple[str, str, str]:
    """(robot, shift, target quality) of a ``Task`` (anything with robot/shift/target_quality), a task
    name, or a (robot, shift, target quality) tuple."""
    if isinstance(task, tuple):
        robot, shift, quality = task
    elif isinstance(task, str):
        parts = task.split("-")
        if len(parts) != 4:
            raise DmcError(f"task {task!r}: expected <robot>-<shift>-<source quality>-<target quality>, "
                           "e.g. hopper-gravity-m-me")
        robot, shift, _, tq = parts
        quality = QUALITY_SHORT.get(tq, tq)
    else:
        robot, shift, quality = task.robot, task.shift, task.target_quality
    if (robot, shift, quality) not in PUBLISHED:
        name = task if isinstance(task, str) else getattr(task, "name", "-".join(map(str, (robot, shift, quality))))
        raise DmcError(f"task {name!r}: no published OTDF target file for robot {robot!r}, shift {shift!r}, "
                       f"target quality {quality!r}; published: robots {', '.join(ROBOTS)}, shifts "
                       f"{', '.join(SHIFT_PART)}, qualities {', '.join(QUALITY_SHORT)} "
                       f"({', '.join(QUALITY_PART)})")
    return robot, shift, quality


def published_file(task) -> PublishedFile:
    """The table entry of a task's target file (``task``: a ``Task`` or a name like hopper-gravity-m-me)."""
    return PUBLISHED[_key(task)]


def target_file_for(task) -> str:
    """The published target file name of ``task``, e.g. ``hopper_gravity_0.5_medium.hdf5``."""
    return published_file(task).name


def target_folder(target_dir: "str | os.PathLike | None" = None) -> tuple[Path, str]:
    """The folder published target files are looked for in, and where that choice came from."""
    if target_dir is not None:
        return Path(target_dir), "--target-dir"
    if os.environ.get(ENV_VAR):
        return Path(os.environ[ENV_VAR]), f"${ENV_VAR}"
    return dmc_home() / "targets" / "otdf", "$DMC_HOME/targets/otdf, the default"


def _fetch_command(name: str, origin: str, folder: Path) -> str:
    to = f" --to {folder}" if origin == "--target-dir" else ""
    return (f"dmc data fetch otdf --only {name}{to} --from DIR (a folder holding it) or "
            f"dmc data fetch otdf --only {name}{to} (download from github.com/{REPO} at commit {COMMIT[:7]})")


def find_published(task, target_dir: "str | os.PathLike | None" = None) -> Path | None:
    """The task's published target file if it is in the target folder with the right sha256; None if it
    is absent; a ``DmcError`` naming the file, the folder and the fetch command if its sha256 differs."""
    entry = published_file(task)
    folder, origin = target_folder(target_dir)
    path = folder / entry.name
    if not path.is_file():
        return None
    digest = file_sha256(path)
    if digest != entry.sha256:
        raise DmcError(f"published target file {entry.name} in {folder} (from {origin}) has sha256 {digest[:16]}..., "
                       f"not the published {entry.sha256[:16]}...: it is damaged or another file; replace it "
                       f"with {_fetch_command(entry.name, origin, folder)}")
    return path


def missing_error(task, target_dir: "str | os.PathLike | None" = None) -> DmcError:
    """The error for a task whose published target file is not in the target folder."""
    entry = published_file(task)
    folder, origin = target_folder(target_dir)
    return DmcError(f"published target file {entry.name} not found in {folder} (from {origin}; the folder is "
                    f"--target-dir, else ${ENV_VAR}, else $DMC_HOME/targets/otdf); get it with "
                    f"{_fetch_command(entry.name, origin, folder)}")


def published_target(task, target_dir: "str | os.PathLike | None" = None) -> Path:
    """The path of ``task``'s published target file, checked against its sha256.

    Looks in ``target_dir``, else ``$DMC_TARGET_DIR``, else ``$DMC_HOME/targets/otdf``. A missing or
    mismatched file is one ``DmcError`` naming the file, the folder and how to get it."""
    path = find_published(task, target_dir)
    if path is None:
        raise missing_error(task, target_dir)
    return path


def target_status(task, target_dir: "str | os.PathLike | None" = None) -> str:
    """``"ok"`` (present, right sha256), ``"missing"`` or ``"mismatch"``."""
    try:
        return "missing" if find_published(task, target_dir) is None else "ok"
    except DmcError:
        return "mismatch"


# --- fetch ---------------------------------------------------------------------------------------

_urlopen = urllib.request.urlopen  # tests replace this with an opener serving local files
CHUNK = 1 << 16


def _copy_checked(read, dest: Path, want: str) -> str:
    """Stream ``read(n)`` into ``dest`` atomically; return the sha256. A mismatch writes nothing."""
    h = hashlib.sha256()
    with atomic_path(dest) as tmp:
        with open(tmp, "wb") as out:
            while block := read(CHUNK):
                h.update(block)
                out.write(block)
        digest = h.hexdigest()
        if digest != want:
            raise _Mismatch(digest)
    return digest


class _Mismatch(Exception):
    def __init__(self, digest: str):
        super().__init__(digest)
        self.digest = digest


def fetch(source: "str | os.PathLike | None" = None, only: str | None = None,
          dest: "str | os.PathLike | None" = None, progress: bool = True, timeout: float = 60.0) -> dict:
    """Copy the published files from the folder ``source``, or download them (``source`` None) from
    the OTDF repository pinned to commit ``COMMIT``, into ``dest`` (default: ``$DMC_TARGET_DIR`` or
    ``$DMC_HOME/targets/otdf``). ``only``: a glob on the file name, e.g. ``'hopper_*'``.

    Each file's sha256 is checked before it is renamed into place (an atomic write): a mismatched file
    is refused and nothing is written; a file already in ``dest`` with the right sha256 is skipped, a
    damaged one is replaced. Returns a summary ``{"dest", "source", "written", "skipped", "refused",
    "missing", "failed"}`` (lists of file names; refused/missing/failed map names to reasons); raises a
    ``DmcError`` naming every file that could not be had, after the others are written."""
    from tqdm import tqdm

    folder = Path(dest) if dest is not None else target_folder()[0]
    if folder.exists() and not folder.is_dir():
        raise DmcError(f"--to {folder}: is a file, not a folder")
    names = sorted(BY_NAME)
    if only:
        names = [n for n in names if fnmatch.fnmatch(n, only)]
        if not names:
            raise DmcError(f"--only {only!r}: matches none of the {len(BY_NAME)} published files "
                           f"(names like hopper_gravity_0.5_medium.hdf5, walker2d_kinematic_expert.hdf5)")
    if source is not None:
        src = Path(source)
        if not src.is_dir():
            raise DmcError(f"--from {src}: not a folder")
        if src.resolve() == folder.resolve():
            raise DmcError(f"--from {src} and --to {folder} are the same folder")
    summary = {"dest": str(folder), "source": str(source) if source is not None else f"github.com/{REPO}@{COMMIT}",
               "written": [], "skipped": [], "refused": {}, "missing": {}, "failed": {}}
    folder.mkdir(parents=True, exist_ok=True)
    bar = tqdm(names, desc="otdf", unit="file", disable=not progress)
    for name in bar:
        bar.set_postfix_str(name, refresh=False)
        entry = BY_NAME[name]
        out = folder / name
        if out.is_file() and file_sha256(out) == entry.sha256:
            summary["skipped"].append(name)
            continue
        try:
            if source is not None:
                path = Path(source) / name
                if not path.is_file():
                    summary["missing"][name] = f"not in {source}"
                    continue
                with open(path, "rb") as f:
                    _copy_checked(f.read, out, entry.sha256)
            else:
                with _urlopen(entry.url, timeout=timeout) as resp:
                    _copy_checked(resp.read, out, entry.sha256)
        except _Mismatch as e:
            where = Path(source) / name if source is not None else entry.url
            summary["refused"][name] = (f"{where} has sha256 {e.digest[:16]}..., not the published "
                                        f"{entry.sha256[:16]}...")
            continue
        except OSError as e:  # urllib.error.URLError is an OSError; so are read and write errors
            summary["failed"][name] = f"{type(e).__name__}: {e}"
            continue
        summary["written"].append(name)
    bar.close()
    return summary


def fetch_problems(summary: dict) -> str | None:
    """One line naming every file ``fetch`` could not provide (refused, missing, failed), or None."""
    parts = []
    if summary["refused"]:
        parts.append("refused (sha256 mismatch, not written): " + "; ".join(
            f"{n}: {why}" for n, why in summary["refused"].items()))
    if summary["missing"]:
        parts.append(f"missing from --from {summary['source']}: {', '.join(summary['missing'])} "
                     "(use --only PATTERN to fetch fewer)")
    if summary["failed"]:
        parts.append("failed: " + "; ".join(f"{n}: {why}" for n, why in summary["failed"].items()))
    return " | ".join(parts) if parts else None
