"""Every bad input raises DatasetError naming the file, the key and the row; the CLI exits 2 on one line."""

import h5py
import numpy as np
import pytest

from dmc.cli import main
from dmc.data import DatasetError, load, write_hdf5
from helpers import tiny


def _write(path, **arrays):
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f.create_dataset(k, data=v)
    return path


def _good(n=10, obs_dim=11, action_dim=3):
    d = tiny(n, obs_dim, action_dim)
    return dict(d.arrays())


def test_missing_key(tmp_path):
    arrays = _good()
    del arrays["actions"]
    p = _write(tmp_path / "m.hdf5", **arrays)
    with pytest.raises(DatasetError, match=r"m\.hdf5.*key 'actions'.*missing"):
        load(p)


def test_mismatched_lengths(tmp_path):
    arrays = _good()
    arrays["rewards"] = arrays["rewards"][:7]
    p = _write(tmp_path / "len.hdf5", **arrays)
    with pytest.raises(DatasetError, match=r"len\.hdf5.*key 'rewards'.*row 7.*7 rows but observations has 10"):
        load(p)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite(tmp_path, bad):
    arrays = _good()
    arrays["next_observations"][4, 2] = bad
    p = _write(tmp_path / "nan.hdf5", **arrays)
    with pytest.raises(DatasetError, match=r"nan\.hdf5.*key 'next_observations'.*row 4.*non-finite"):
        load(p)


def test_wrong_widths_for_the_domain(tmp_path):
    p = write_hdf5(tiny(10, obs_dim=11, action_dim=3), tmp_path / "w.hdf5")
    with pytest.raises(DatasetError, match=r"w\.hdf5.*key 'observations'.*width 11, expected 17 for domain walker2d-source"):
        load(p, domain="walker2d-source")
    p = write_hdf5(tiny(10, obs_dim=11, action_dim=4), tmp_path / "a.hdf5")
    with pytest.raises(DatasetError, match=r"key 'actions'.*action width 4, expected 3"):
        load(p, domain="hopper-gravity")


def test_terminals_must_be_binary(tmp_path):
    arrays = _good()
    arrays["terminals"][3] = 0.5
    p = _write(tmp_path / "t.hdf5", **arrays)
    with pytest.raises(DatasetError, match=r"key 'terminals'.*row 3.*expected 0 or 1"):
        load(p)


def test_empty_file(tmp_path):
    p = tmp_path / "empty.hdf5"
    p.write_bytes(b"")
    with pytest.raises(DatasetError, match=r"empty\.hdf5.*empty"):
        load(p)


def test_empty_dataset(tmp_path):
    arrays = {k: v[:0] for k, v in _good().items()}
    p = _write(tmp_path / "zero.hdf5", **arrays)
    with pytest.raises(DatasetError, match=r"zero\.hdf5.*the dataset is empty"):
        load(p)


def test_truncated_file(tmp_path):
    p = write_hdf5(tiny(2000), tmp_path / "full.hdf5")
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(DatasetError, match=r"cut\.hdf5.*(truncated|corrupt)"):
        load(cut)
    npz = tmp_path / "cut.npz"
    npz.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(DatasetError, match=r"cut\.npz.*not a readable \.npz"):
        load(npz)


def test_folder_and_missing_path(tmp_path):
    with pytest.raises(DatasetError, match=r"is a folder"):
        load(tmp_path)
    with pytest.raises(DatasetError, match=r"no such file"):
        load(tmp_path / "nope.hdf5")


def test_pickled_npz_is_refused(tmp_path):
    p = tmp_path / "obj.npz"
    arrays = _good()
    arrays["observations"] = np.array([object()] * 10, dtype=object)
    np.savez(p, **arrays)
    with pytest.raises(DatasetError, match=r"obj\.npz.*without pickle"):
        load(p)


def test_cli_prints_one_line_and_exits_2(tmp_path, capsys):
    arrays = _good()
    arrays["rewards"][2] = np.nan
    p = _write(tmp_path / "bad.hdf5", **arrays)
    assert main(["data", "info", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "bad.hdf5" in err and "'rewards'" in err and "row 2" in err
    assert main(["data", "check", str(tmp_path), "--domain", "hopper-gravity"]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["data", "check", str(p), "--domain", "hopper-moon"]) == 2
    assert "unknown domain" in capsys.readouterr().err
