"""The one error type users see. The CLI prints it on one line and exits 2."""

import os


class DmcError(Exception):
    """A user-facing error: bad input, a missing file, an unknown name."""


def os_error_line(e: OSError) -> str:
    """An ``OSError`` on one line: the path and the cause (``/data/runs: Read-only file system``). Files
    written through ``dmc.paths.atomic_path`` are never half written, so the path is all a user needs."""
    cause = os.strerror(e.errno) if isinstance(e.errno, int) else (str(e).splitlines() or [type(e).__name__])[0]
    where = e.filename if e.filename is None or e.filename2 is None else f"{e.filename} -> {e.filename2}"
    return f"{where}: {cause}" if where is not None else cause
