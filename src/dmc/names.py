"""Names that become file or folder names (run names, task names in a sweep, profile names).

A name given by a user or read from a config file is joined onto a folder (``runs/<name>/``,
``<publish>/<profile>/<name>.json``), so it must stay one plain path component: no separators, no
``..``, not hidden, not absolute. ``check_name`` is the one place that rule lives.
"""

from __future__ import annotations

import re

from dmc.errors import DmcError

ALLOWED = "letters, digits and - _ . + = (not starting with '.')"
_OK = re.compile(r"[A-Za-z0-9._+=-]+")


def _reason(value: str) -> str | None:
    if value == "":
        return "it is empty"
    if "\0" in value:
        return "it contains a NUL character"
    if value.startswith(("/", "\\")) or re.match(r"[A-Za-z]:[\\/]", value):
        return "it is an absolute path"
    if "/" in value or "\\" in value:
        return "it contains a path separator ('/' or '\\')"
    if ".." in value:
        return "it contains '..'"
    if value.startswith("."):
        return "it starts with '.' (a hidden name)"
    bad = sorted(set(_OK.sub("", value)))
    if bad:
        return "it contains " + ", ".join(repr(c) for c in bad)
    return None


def name_problem(value) -> str | None:
    """Why ``value`` is not a valid name (None: it is), without repeating the value: a report lists the
    reason beside a record whose value is markup it must not render."""
    return "it is not a string" if not isinstance(value, str) else _reason(value)


def check_name(value: str, what: str) -> str:
    """``value`` if it is safe as a single file or folder name, else a DmcError naming ``what`` and the value.

    Allowed: ASCII letters, digits, ``-``, ``_``, ``.``, ``+``, ``=``. Rejected: empty, ``/``, ``\\``,
    NUL, ``..``, a leading ``.``, an absolute path, anything else. ``what`` says where the name came
    from, e.g. ``"--name"`` or ``"sweep.yaml: tasks"``.
    """
    if not isinstance(value, str):
        raise DmcError(f"{what} {value!r}: expected a name (a string), got {type(value).__name__}")
    reason = _reason(value)
    if reason is not None:
        raise DmcError(f"{what} {value!r} is not a valid name: {reason}; a name may use {ALLOWED}")
    return value
