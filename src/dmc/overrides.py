"""``--set KEY=VALUE``: the one value parser and the one unknown-key error that every override goes
through (run profiles, their ``diffusion.`` and ``learner.`` sections, diffusion profiles, sweeps and
their YAML ``set:``), so a knob is spelled, typed and refused the same way everywhere."""

from __future__ import annotations

import difflib
import typing

from dmc.errors import DmcError

TRUE, FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def unknown_key(item: str, key: str, valid, what: str = "FIELD") -> DmcError:
    """The error for a key that is not a field: names it, its nearest valid neighbours and all of them."""
    valid = sorted(valid)
    near = difflib.get_close_matches(key, valid, n=3, cutoff=0.6)
    hint = f"; did you mean {' or '.join(near)}?" if near else ""
    return DmcError(f"--set {item!r}: unknown key {key!r}{hint} (expected {what}=VALUE with {what} one of "
                    f"{', '.join(valid)})")


def parse_value(item: str, key: str, val: str, default, annotation=None):
    """``val`` as the type of the field (its annotation where given, else its default's type):
    bool accepts 1/0/true/false/yes/no/on/off; int accepts ``1e6``; tuples of ints are comma
    separated (``256,256``); ``none`` is None where the field may be None."""
    typ = _base_type(annotation, default)
    text = val.strip()
    try:
        if text.lower() == "none" and _optional(annotation, default):
            return None
        if typ is bool:
            if text.lower() not in TRUE + FALSE:
                raise ValueError(text)
            return text.lower() in TRUE
        if typ is int:
            f = float(text)
            if f != int(f):
                raise ValueError(text)
            return int(f)
        if typ is float:
            return float(text)
        if typ is tuple:  # layer widths: whole numbers only (256.9 is a typo, not 256)
            parts = [float(v) for v in text.split(",")]
            if any(p != int(p) for p in parts):
                raise ValueError(text)
            return tuple(int(p) for p in parts)
        return typ(text)
    except ValueError:
        name = "comma-separated ints" if typ is tuple else typ.__name__
        raise DmcError(f"--set {item!r}: {val!r} is not a valid {name} for {key}") from None


def split_item(item: str) -> tuple[str, str, bool]:
    key, sep, val = str(item).partition("=")
    return key.strip().replace("-", "_"), val, bool(sep)


def _optional(annotation, default) -> bool:
    if default is None:
        return True
    return annotation is not None and type(None) in typing.get_args(_resolve(annotation))


_NAMES = {"int": int, "float": float, "str": str, "bool": bool, "dict": dict, "None": type(None)}


def _resolve(annotation):
    """A field's type. Callers pass the resolved type (``field_types``); a string annotation (what
    ``from __future__ import annotations`` leaves in ``dataclasses.fields``) is parsed, never
    evaluated: builtin names, ``tuple[...]`` and unions of them with ``|``; anything else is None."""
    if not isinstance(annotation, str):
        return annotation
    parts = []
    for part in annotation.split("|"):
        part = part.strip()
        typ = tuple if part == "tuple" or part.startswith("tuple[") else _NAMES.get(part)
        if typ is None:
            return None
        parts.append(typ)
    return parts[0] if len(parts) == 1 else typing.Union[tuple(parts)]


def field_types(cls) -> dict:
    """The resolved annotations of dataclass ``cls``'s fields (``typing.get_type_hints``, no eval of ours)."""
    return typing.get_type_hints(cls)


def _base_type(annotation, default):
    ann = _resolve(annotation)
    if ann is not None:
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        origin = typing.get_origin(ann)
        if origin is tuple or ann is tuple:
            return tuple
        if args and origin is not tuple:
            ann = args[0]
            if typing.get_origin(ann) is tuple:
                return tuple
        if ann in (bool, int, float, str):
            return ann
    if default is None:
        return int
    return type(default) if not isinstance(default, tuple) else tuple
