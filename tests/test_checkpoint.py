"""dmc.checkpoint: one format for every msgpack checkpoint; damage and foreign files are one clear
error naming the file; the files older dmc versions wrote still read."""

import hashlib

import numpy as np
import pytest
from flax import serialization

from dmc import checkpoint
from dmc.errors import DmcError

TREE = {"step": 3, "w": np.arange(6, dtype=np.float32).reshape(2, 3), "meta": "x"}


def test_round_trip_and_the_kind_is_checked(tmp_path):
    path = checkpoint.write(tmp_path / "a.msgpack", TREE, "dmc-test/1")
    back = checkpoint.read(path, "dmc-test/1")
    assert back["step"] == 3 and back["meta"] == "x"
    np.testing.assert_array_equal(back["w"], TREE["w"])
    with pytest.raises(DmcError, match=r"a\.msgpack: a 'dmc-test/1' file, not a dmc diffusion model"):
        checkpoint.read(path, "dmc-other/1", "diffusion model")


@pytest.mark.parametrize("damage, message", [
    (lambda b: b[:-3] + bytes([b[-3] ^ 1]) + b[-2:], "sha256 mismatch"),  # one byte of the payload (the last item)
    (lambda b: b[: len(b) // 2], "not a readable checkpoint"),  # truncated
    (lambda b: b"", "not a readable checkpoint"),
])
def test_damage_is_one_error_naming_the_file(tmp_path, damage, message):
    path = checkpoint.write(tmp_path / "a.msgpack", TREE, "dmc-test/1")
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(DmcError, match=f"a.msgpack: {message}"):
        checkpoint.read(path, "dmc-test/1")


def test_files_of_older_dmc_versions_read_where_legacy_accepts_them(tmp_path):
    bare = tmp_path / "bare.msgpack"  # e.g. a CVAE prior written with serialization.to_bytes
    bare.write_bytes(serialization.msgpack_serialize({"params": {"w": np.ones(2)}}))
    assert "params" in checkpoint.read(bare, "dmc-cvae/1", legacy=lambda r: "params" in r)
    with pytest.raises(DmcError, match="not a dmc checkpoint .expected format 'dmc-cvae/1'"):
        checkpoint.read(bare, "dmc-cvae/1")  # without legacy a bare tree is refused
    # the training loop's own earlier wrapper: a hash, no format
    payload = serialization.msgpack_serialize({"state": {}, "curve": "[]"})
    old = tmp_path / "old.msgpack"
    old.write_bytes(serialization.msgpack_serialize({"sha256": hashlib.sha256(payload).hexdigest(),
                                                     "payload": payload}))
    assert checkpoint.read(old, "dmc-train-checkpoint/1")["curve"] == "[]"
    with pytest.raises(DmcError, match="no such checkpoint"):
        checkpoint.read(tmp_path / "missing.msgpack", "dmc-test/1")


def test_every_writer_uses_it():
    """The five places that keep msgpack state write through dmc.checkpoint (no private format)."""
    import inspect
    from importlib import import_module

    for name in ("dmc.behavior.sac", "dmc.diffusion.generate", "dmc.diffusion.train", "dmc.experiments.pipeline",
                 "dmc.train.checkpoint"):
        module = import_module(name)
        src = inspect.getsource(module)
        assert "checkpoint.write(" in src and "msgpack_serialize" not in src, name
