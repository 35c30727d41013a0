"""Where reusable artifacts live, and how files are written without ever leaving half a file."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
import socket
import stat
import tempfile
import time
from pathlib import Path

from dmc.errors import DmcError


def dmc_home() -> Path:
    """The cache root: ``$DMC_HOME``, default ``~/.cache/dmc``, as an absolute path.

    Why absolute and checked: an empty ``DMC_HOME`` is the current folder (files land there) and a relative
    one reaches Gymnasium as a relative XML path, which it looks up in its own assets; a regular file there
    would fail at the first write, deep in a stage."""
    value = os.environ.get("DMC_HOME")
    if value is None:
        return Path.home() / ".cache" / "dmc"
    if not value.strip():
        raise DmcError("DMC_HOME is set but empty: unset it (the default is ~/.cache/dmc) or set it to a folder")
    home = Path(value).expanduser().absolute()
    if home.exists() and not home.is_dir():
        raise DmcError(f"DMC_HOME={home} exists and is not a folder; set DMC_HOME to a folder")
    return home


def _put_name(e: OSError, path, also=lambda filename: False) -> None:
    """Name ``path`` on an ``OSError`` of the system that names no file (or one ``also`` says to replace):
    h5py, ``np.save``, ``f.write``, ``fsync`` and TensorBoardX's event writer raise ENOSPC without one."""
    if e.errno is not None and e.strerror and (e.filename is None or also(str(e.filename))):
        e.filename = str(path)


@contextlib.contextmanager
def naming(path: "str | os.PathLike"):
    """An ``OSError`` raised inside that names no file (a write or an fsync on a full disk, TensorBoardX's
    event writer) names ``path``: the one-line error the CLI prints then says where."""
    try:
        yield
    except OSError as e:
        _put_name(e, path)
        raise


@contextlib.contextmanager
def atomic_path(path: "str | os.PathLike"):
    """Yield a temp path in the same folder; on success fsync it and rename it over ``path``.

    On any error the temp file is removed and an existing ``path`` is left untouched; an ``OSError`` (a full
    disk, a read-only folder) names ``path``, not the hidden temp file. The temp files of earlier writes of
    ``path`` whose writer is dead are removed first (``_remove_dead_temps``)."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_dead_temps(path)
        fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path.name), suffix=TMP_SUFFIX, dir=path.parent)
        os.close(fd)
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; the file gets what open() would give it
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        if isinstance(e, OSError):  # named by path, not by the hidden temp file
            _put_name(e, path, also=lambda filename: _is_temp_of(Path(filename).name, path.name))
        raise


TMP_SUFFIX = ".tmp"
NAME_MAX = 255  # bytes in one file name (Linux, macOS)
_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:6]
_NAME_ROOM = NAME_MAX - len("..-.") - 6 - 7 - 8 - len(TMP_SUFFIX)  # ".NAME.HOST-PID." + mkstemp's 8 letters
STALE_AGE = 3600.0  # seconds: a temp file of an older dmc (no pid in its name) untouched this long is a dead one's
_OWNER = re.compile(r"(?:([0-9a-f]{6})-(\d+)\.)?[a-z0-9_]{8}")


def _temp_part(name: str) -> str:
    """``name`` as it appears in its temp files' names: cut, with a hash of the whole, where the temp name
    would pass ``NAME_MAX`` bytes (a 245-character run name's record, ``NAME.json``, would)."""
    raw = name.encode()
    if len(raw) <= _NAME_ROOM:
        return name
    return raw[:_NAME_ROOM - 9].decode(errors="ignore") + "~" + hashlib.sha256(raw).hexdigest()[:8]


def _temp_prefix(name: str) -> str:
    """``.NAME.HOST-PID.``: the temp file says whose it is, so a later write can tell a dead writer's."""
    return f".{_temp_part(name)}.{_HOST}-{os.getpid()}."


def _is_temp_of(entry: str, name: str) -> "re.Match | None":
    head = f".{_temp_part(name)}."
    if not (entry.startswith(head) and entry.endswith(TMP_SUFFIX)):
        return None
    return _OWNER.fullmatch(entry[len(head):-len(TMP_SUFFIX)])


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _remove_dead_temps(path: Path) -> None:
    """Delete the temp files a killed write of ``path`` left (``.NAME.HOST-PID.XXXXXXXX.tmp``), never a live one's.

    Why by owner: two processes may write the same file at once (two runs making one dataset), so only a
    temp file of this machine whose process is gone, or an older dmc's (no owner in its name) untouched for
    ``STALE_AGE``, is removed; another machine's (a shared folder) is left to it."""
    with os.scandir(path.parent) as entries:
        for entry in entries:
            m = _is_temp_of(entry.name, path.name)
            if m is None or not entry.is_file(follow_symlinks=False):
                continue
            host, pid = m.groups()
            if (host is None and time.time() - entry.stat().st_mtime > STALE_AGE) or \
                    (host == _HOST and not _alive(int(pid))):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(entry.path)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def remove_stale_temps(folder: "str | os.PathLike") -> list[Path]:
    """Delete the hidden ``.NAME.*.tmp`` files an atomic write killed with -9 leaves behind.

    Call it only while holding the folder's lock (``folder_lock``): a live writer's temp file looks the same."""
    removed = []
    folder = Path(folder)
    if folder.is_dir():
        for f in folder.glob(f".*{TMP_SUFFIX}"):
            with contextlib.suppress(FileNotFoundError):
                f.unlink()
                removed.append(f)
    return removed


class FolderBusy(Exception):
    """Another process holds the folder's lock (``folder_lock(..., wait=False)``)."""

    def __init__(self, folder: Path, holder: str):
        super().__init__(f"{folder} is in use by another process ({holder})")
        self.folder, self.holder = folder, holder


@contextlib.contextmanager
def folder_lock(folder: "str | os.PathLike", wait: bool = True, poll: float = 0.5):
    """Hold an exclusive ``flock`` on ``folder/.lock`` (created if missing) for the ``with`` block.

    ``wait``: block until the other holder is done; else raise ``FolderBusy`` at once. The kernel drops
    the lock when its process dies, so a killed run never leaves a folder locked."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lock = folder / ".lock"
    with open(lock, "a+") as f:
        while True:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if not wait:
                    f.seek(0)
                    raise FolderBusy(folder, f.read().strip() or "pid unknown") from None
                time.sleep(poll)
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}")
        f.flush()
        try:
            yield folder
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def write_npy_atomic(path: "str | os.PathLike", array) -> None:
    """``np.save`` through ``atomic_path``: never half an .npy file under ``path``."""
    import numpy as np

    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, array)  # a file object: np.save(path) would append ".npy" to the temp name


def write_text_atomic(path: "str | os.PathLike", text: str) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


def file_sha256(path: "str | os.PathLike", chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


# ---- bounded reads and outputs that never replace inputs -------------------------------------------

RECORD_LIMIT = 50 * 2**20  # one JSON file a report or an eval reads (a run record is ~10 KB)


class NotReadable(DmcError):
    """``read_bounded`` refused a file; ``reason`` says why without the path (for a report's skip list)."""

    def __init__(self, path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = path, reason


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "an unknown kind of file"


def read_bounded(path: "str | os.PathLike", limit: int = RECORD_LIMIT) -> bytes:
    """The bytes of ``path`` if it is a regular file (a symlink to one is fine) of at most ``limit`` bytes,
    else ``NotReadable``. Why: a FIFO blocks its reader forever and ``/dev/zero`` never ends, so a report
    or an eval pointed at one would hang or eat the memory; the file is opened non-blocking and checked
    before anything is read."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO with no writer must not block the open
    except OSError as e:
        raise NotReadable(path, f"cannot read ({e.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NotReadable(path, f"{_file_kind(st.st_mode)}, not a regular file: not read")
        if st.st_size > limit:
            raise NotReadable(path, f"{st.st_size} bytes, over the limit of {limit} bytes: not read")
        with os.fdopen(os.dup(fd), "rb") as f:
            data = f.read(limit + 1)
        if len(data) > limit:  # it grew while being read
            raise NotReadable(path, f"over the limit of {limit} bytes: not read")
        return data
    finally:
        os.close(fd)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)  # hard links and symlinks too
    except OSError:  # one of them does not exist (yet): compare where they would be
        return a.resolve() == b.resolve()


def check_output(path: "str | os.PathLike", inputs, flag: str = "--out", force: bool = False,
                 kind: "tuple[str, object] | None" = None) -> Path:
    """``path`` as an output of a command that reads ``inputs`` ({"--source": path, ...}, or (name, path)
    pairs), or a DmcError.

    Why: a slip of the keyboard (``--out`` naming the source) must never replace the data a command reads,
    nor a file some other tool made. An output that is one of the inputs (``os.path.samefile``, or the same
    resolved path) is always refused; an existing file that is not a regular file is refused; and with
    ``kind = (description, is_ours)``, an existing file for which ``is_ours(path)`` is false (not a file of
    the kind this command makes) is refused unless ``force``."""
    out = Path(path)
    for name, value in (inputs.items() if isinstance(inputs, dict) else inputs):
        if value is not None and _same_file(out, Path(value)):
            raise DmcError(f"{flag} {path} is the same file as {name} {value}: an output never replaces an input; "
                           f"give another {flag}")
    if not out.exists():
        return out
    if not out.is_file():  # a folder, a FIFO, a device
        raise DmcError(f"{flag} {path}: exists and is {_file_kind(os.stat(out).st_mode)}; expected a file name")
    if kind is not None and not force and not kind[1](out):
        raise DmcError(f"{flag} {path}: exists and is not {kind[0]}, so it would be replaced; give --force to "
                       f"replace it, or another {flag}")
    return out
