"""Where reusable artifacts live, and how files are written without ever leaving half a file."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import tempfile
import time
from pathlib import Path


def dmc_home() -> Path:
    """The cache root: ``$DMC_HOME``, default ``~/.cache/dmc``."""
    return Path(os.environ.get("DMC_HOME", Path.home() / ".cache" / "dmc"))


@contextlib.contextmanager
def atomic_path(path: "str | os.PathLike"):
    """Yield a temp path in the same folder; on success fsync it and rename it over ``path``.

    On any error the temp file is removed and an existing ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; the file gets what open() would give it
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


TMP_SUFFIX = ".tmp"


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
