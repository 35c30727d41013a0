"""Where reusable artifacts live, and how files are written without ever leaving half a file."""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: "str | os.PathLike", text: str) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


def file_sha256(path: "str | os.PathLike", chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
