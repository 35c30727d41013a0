"""One module for every msgpack checkpoint dmc writes: the training loop's, the diffusion model's
training checkpoint and the trained model, the SAC runs' state and resume files, the CVAE prior.

A file is ``{"format": KIND, "sha256": sha256(payload), "payload": msgpack(tree)}``, written
atomically (a kill leaves the old file or the new one, never half of one). Reading checks the kind
and the hash, so a file of another kind, a truncated one or one changed in place is one
``DmcError`` that names the file, never a half-restored state. Files written before this module
(a bare tree, or the training loop's ``{"sha256", "payload"}``) still read where ``legacy`` accepts
them."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable

from flax import serialization

from dmc.errors import DmcError
from dmc.paths import atomic_path


def tree_sha256(tree) -> str:
    """The sha256 of ``tree``'s payload: what ``write`` stores as the file's "sha256", so two trees
    with equal hashes are written as the same bytes (a file can be compared without rewriting it)."""
    return hashlib.sha256(serialization.msgpack_serialize(tree)).hexdigest()


def write(path: "str | os.PathLike", tree: dict, kind: str) -> Path:
    """Write ``tree`` (msgpack-serialisable: dicts, lists, numbers, strings, bytes, arrays) as a
    checkpoint of ``kind``; returns the path."""
    payload = serialization.msgpack_serialize(tree)
    blob = {"format": kind, "sha256": hashlib.sha256(payload).hexdigest(), "payload": payload}
    with atomic_path(Path(path)) as tmp:
        Path(tmp).write_bytes(serialization.msgpack_serialize(blob))
    return Path(path)


def read(path: "str | os.PathLike", kind: str, what: str = "checkpoint",
         legacy: Callable[[dict], bool] | None = None) -> dict:
    """The tree of a checkpoint of ``kind``. ``what`` names it in errors ("diffusion model");
    ``legacy(raw)`` says whether a file without the wrapper (an older dmc's) is this kind's tree."""
    path = Path(path)
    try:
        raw = serialization.msgpack_restore(path.read_bytes())
    except FileNotFoundError:
        raise DmcError(f"{path}: no such {what}") from None
    except Exception as e:  # msgpack raises several types for a truncated or foreign file
        raise DmcError(f"{path}: not a readable {what} ({type(e).__name__}: {e})") from None
    if not isinstance(raw, dict):
        raise DmcError(f"{path}: not a dmc {what}")
    if "payload" in raw and "sha256" in raw:
        if raw.get("format", kind) != kind:
            raise DmcError(f"{path}: a {raw.get('format')!r} file, not a dmc {what} (expected {kind!r})")
        if hashlib.sha256(raw["payload"]).hexdigest() != raw["sha256"]:
            raise DmcError(f"{path}: sha256 mismatch (the file changed since it was written)")
        try:
            tree = serialization.msgpack_restore(raw["payload"])
        except Exception as e:
            raise DmcError(f"{path}: not a readable {what} ({type(e).__name__}: {e})") from None
        if not isinstance(tree, dict):
            raise DmcError(f"{path}: not a dmc {what}")
        return tree
    if legacy is not None and legacy(raw):
        return raw
    raise DmcError(f"{path}: not a dmc {what} (expected format {kind!r})")
