"""Never a silently wrong result: the data side (output formats, count flags, cut episodes, huge
declared files, data checked against the task)."""

import time
import zipfile

import h5py
import numpy as np
import pytest

from dmc.cli import main
from dmc.data import check_for_domain, load, summarize, write_hdf5
from dmc.errors import DmcError
from helpers import tiny


def _one_line_error(capsys, command="data"):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"dmc {command}: error:"), err
    return err


# -- (3) data make writes the format its --out names -------------------------------------------------

def test_data_make_out_npz_writes_npz_that_load_reads_back(tmp_path, capsys):
    out = tmp_path / "x.npz"
    assert main(["data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "60",
                 "--out", str(out)]) == 0
    assert zipfile.is_zipfile(out) and not h5py.is_hdf5(out)
    data = load(out, domain="hopper-source")
    assert len(data) == 60 and data.qpos is not None
    assert data.metadata["domain"] == "hopper-source" and data.metadata["policy"] == "random"


def test_data_make_out_h5_writes_hdf5(tmp_path):
    out = tmp_path / "x.h5"
    assert main(["data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "30",
                 "--out", str(out)]) == 0
    assert h5py.is_hdf5(out) and len(load(out)) == 30


@pytest.mark.parametrize("name", ["x.txt", "x", "x.hdf"])
def test_data_make_refuses_other_extensions(tmp_path, capsys, name):
    out = tmp_path / name
    rc = main(["data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "30", "--out", str(out)])
    err = _one_line_error(capsys)
    assert rc == 2 and "--out" in err and ".hdf5" in err and ".npz" in err
    assert not out.exists()


def test_data_make_refuses_an_existing_folder(tmp_path, capsys):
    folder = tmp_path / "made.hdf5"
    folder.mkdir()
    rc = main(["data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "30", "--out", str(folder)])
    err = _one_line_error(capsys)
    assert rc == 2 and "--out" in err and "folder" in err
    assert folder.is_dir() and not any(folder.iterdir())


# -- (4) counts, sizes, budgets <= 0 and negative seeds are refused at parse time -------------------

BAD_FLAGS = [
    (["data", "check", "{f}", "--domain", "hopper-source", "--sample", "0"], "--sample", "1"),
    (["data", "check", "{f}", "--domain", "hopper-source", "--sample", "-3"], "--sample", "1"),
    (["data", "check", "{f}", "--domain", "hopper-source", "--seed", "-1"], "--seed", "0"),
    (["data", "make", "--domain", "hopper-source", "--quality", "r", "--seed", "-1", "--out", "{o}"], "--seed", "0"),
    (["data", "make", "--domain", "hopper-source", "--quality", "r", "--size", "0", "--out", "{o}"], "--size", "1"),
    (["data", "make", "--domain", "hopper-source", "--quality", "r", "--episodes", "-2", "--out", "{o}"],
     "--episodes", "1"),
    (["diffuse", "--source", "{f}", "--scores", "{f}", "--samples", "-4"], "--samples", "1"),
    (["diffuse", "--source", "{f}", "--scores", "{f}", "--train-steps", "0"], "--train-steps", "1"),
    (["diffuse", "--source", "{f}", "--scores", "{f}", "--seed", "-2"], "--seed", "0"),
    (["gap", "--source", "{f}", "--target", "{f}", "--k", "0"], "--k", "1"),
    (["gap", "--source", "{f}", "--target", "{f}", "--nlist", "0"], "--nlist", "1"),
    (["gap", "--source", "{f}", "--target", "{f}", "--nprobe", "-1"], "--nprobe", "1"),
    (["gap", "--source", "{f}", "--target", "{f}", "--oracle-sample", "0"], "--oracle-sample", "1"),
    (["gap", "--source", "{f}", "--target", "{f}", "--seed", "-5"], "--seed", "0"),
]


@pytest.fixture
def small_file(tmp_path):
    return write_hdf5(tiny(40), tmp_path / "small.hdf5")


@pytest.mark.parametrize("argv, flag, minimum", BAD_FLAGS, ids=[" ".join(a[:2]) + " " + f for a, f, _ in BAD_FLAGS])
def test_counts_and_seeds_are_refused_at_parse_time(small_file, tmp_path, capsys, argv, flag, minimum):
    out = tmp_path / "out.hdf5"
    argv = [a.format(f=small_file, o=out) for a in argv]
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: expected an integer >= {minimum}, got '{argv[argv.index(flag) + 1]}'" in err
    assert not out.exists()


def test_fidelity_refuses_sample_zero(small_file):
    """The API refuses it too (the CLI printed NaN, and bare NaN in --json)."""
    from dmc.data import fidelity

    with pytest.raises(DmcError, match="sample 0"):
        fidelity(load(small_file), "hopper-source", sample=0)


def test_make_dataset_refuses_a_negative_seed(tmp_path):
    from dmc.behavior.make import make_dataset

    with pytest.raises(DmcError, match="seed -1"):
        make_dataset("hopper-source", "random", size=10, seed=-1, out=tmp_path / "x.hdf5")


# -- (5) episodes cut off by the end of a --size collection are not glued together ------------------

def _check_episodes(data, max_len):
    ends = np.flatnonzero(data.episode_ends())
    lengths = data.episode_lengths()
    assert lengths.sum() == len(data) and lengths.max() <= max_len
    starts = np.concatenate([[0], ends[:-1] + 1])
    for s, e in zip(starts, ends):  # every piece is one chain of consecutive states
        np.testing.assert_array_equal(data.next_observations[s:e], data.observations[s + 1:e + 1])
    assert np.all(data.terminals[data.timeouts > 0] == 0)


def test_data_make_size_marks_every_cut_piece_as_a_timeout(tmp_path, capsys):
    out = tmp_path / "hc.hdf5"
    # random HalfCheetah never terminates: 8 parallel envs, 300 steps -> 8 unfinished pieces of 37-38 rows
    assert main(["data", "make", "--domain", "halfcheetah-source", "--quality", "random", "--size", "300",
                 "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    data = load(out, domain="halfcheetah-source")
    s = summarize(data)
    assert len(data) == 300 and s["episodes"] == 8 and s["partial_episodes"] == 0
    assert sorted(data.episode_lengths().tolist()) == [37] * 4 + [38] * 4
    assert data.timeouts.sum() == 8
    _check_episodes(data, 1000)


def test_rollout_parallel_envs_keep_pieces_contiguous_and_within_the_time_limit():
    from dmc.behavior.rollout import random_policy, rollout

    data = rollout("halfcheetah-gravity", random_policy(6), size=130, seed=2, max_episode_steps=50, num_envs=4)
    assert len(data) == 130
    assert data.episode_lengths().tolist() == [33, 33, 32, 32]
    _check_episodes(data, 50)
    # with episodes that end before the cut: 3 x 50 complete per env, then the cut pieces
    data = rollout("halfcheetah-gravity", random_policy(6), size=430, seed=2, max_episode_steps=50, num_envs=3)
    assert len(data) == 430 and data.timeouts.sum() == 6 + 3
    _check_episodes(data, 50)


def test_medium_expert_size_parts_are_not_glued(tmp_path):
    """Two rollouts concatenated: the medium part's cut pieces must not run into the expert part."""
    from dmc.behavior.make import make_dataset

    path, s = make_dataset("hopper-source", "medium-expert", size=240, seed=0, out=tmp_path / "me.hdf5")
    data = load(path)
    assert s["n"] == 240 and s["partial_episodes"] == 0
    _check_episodes(data, 1000)
    assert data.episode_ends()[119]  # the medium part (the first 120 rows) ends an episode


def test_an_old_style_file_without_cut_marks_still_loads(tmp_path):
    """Files made before the change: a glued, unmarked tail; the format is unchanged, so they load."""
    d = tiny(60)
    old = d.replace(timeouts=np.eye(60)[19], terminals=np.zeros(60))
    path = tmp_path / "old.hdf5"
    with h5py.File(path, "w") as f:
        for key, arr in old.arrays().items():
            f.create_dataset(key, data=arr.astype(bool) if key in ("terminals", "timeouts") else arr)
        f.create_group("metadata").create_dataset("domain", data="hopper-source")
    s = summarize(load(path, domain="hopper-source"))
    assert s["n"] == 60 and s["episodes"] == 1 and s["partial_episodes"] == 1


def test_default_cache_name_is_versioned_so_old_made_files_are_not_reused(tmp_path, monkeypatch):
    from dmc.behavior.make import default_path

    monkeypatch.setenv("DMC_HOME", str(tmp_path))
    name = default_path("hopper-source", "medium", 0, None, None).name
    assert name != "hopper-source-medium-n1000000-s0.hdf5" and name.endswith("-v3.hdf5")


# -- (9) a file that declares more rows than memory can hold is refused before reading --------------

def test_hdf5_declaring_a_billion_rows_is_refused_quickly(tmp_path, monkeypatch):
    import dmc.data.hdf5 as hdf5

    path = tmp_path / "huge.hdf5"
    n = 10**9
    with h5py.File(path, "w") as f:
        for key, width in (("observations", 11), ("actions", 3), ("next_observations", 11)):
            ds = f.create_dataset(key, shape=(n, width), dtype="f4", chunks=(4096, width), compression="gzip")
            ds[:10] = 0.5  # only a small part written
        for key in ("rewards", "terminals", "timeouts"):
            f.create_dataset(key, shape=(n,), dtype="f4", chunks=(65536,), compression="gzip")
    assert path.stat().st_size < 1_000_000
    monkeypatch.setattr(hdf5, "available_memory", lambda: 2 * 2**30, raising=False)
    t0 = time.time()
    with pytest.raises(DmcError) as e:
        load(path)
    assert time.time() - t0 < 5
    msg = str(e.value)
    assert str(path) in msg and "'observations'" in msg and "(1000000000, 11)" in msg
    assert "40.98 GiB" in msg and "2.00 GiB" in msg


def test_hdf5_keys_that_fit_alone_but_not_together_are_refused(tmp_path, monkeypatch):
    import dmc.data.hdf5 as hdf5

    path = write_hdf5(tiny(1000), tmp_path / "d.hdf5")  # observations 44 kB, actions 12 kB, ...
    monkeypatch.setattr(hdf5, "available_memory", lambda: 50_000)
    with pytest.raises(DmcError, match="'actions'.*with the keys before it"):
        load(path)
    monkeypatch.setattr(hdf5, "available_memory", lambda: 10**9)
    assert len(load(path)) == 1000


def test_available_memory_is_positive():
    from dmc.data.hdf5 import available_memory

    assert available_memory() > 2**20


# -- (10) the data is checked against the task before running -------------------------------------

def test_check_for_domain_refuses_another_robots_widths():
    walker = tiny(50, obs_dim=17, action_dim=6).replace(origin="w.hdf5")
    with pytest.raises(DmcError, match=r"w\.hdf5.*observation width 17 and action width 6.*hopper-gravity has 11 and 3"):
        check_for_domain(walker, None, "hopper-gravity", "target")


def test_check_for_domain_warns_about_actions_outside_the_bounds():
    d = tiny(50)
    acts = d.actions.copy()
    acts[[3, 7, 9]] = [[1.5, 0, 0], [0, -2.25, 0], [0, 0, 1.00005]]  # the last one is within the tolerance
    warnings = check_for_domain(d.replace(actions=acts), "a.hdf5", "hopper-gravity", "target")
    assert len(warnings) == 1
    assert "a.hdf5" in warnings[0] and "2 of 50" in warnings[0] and "2.25" in warnings[0]
    assert check_for_domain(d, "a.hdf5", "hopper-gravity", "target") == []


def test_check_for_domain_rows_refused_below_the_minimum_warned_below_a_batch():
    from dmc.data.validate import MIN_ROWS

    with pytest.raises(DmcError, match="1 row; expected at least"):
        check_for_domain(tiny(1), "one.hdf5", "hopper-gravity", "target")
    with pytest.raises(DmcError, match=f"{MIN_ROWS - 1} rows"):
        check_for_domain(tiny(MIN_ROWS - 1), "few.hdf5", "hopper-gravity", "target")
    warnings = check_for_domain(tiny(40), "t.hdf5", "hopper-gravity", "target", batch_size=256)
    assert len(warnings) == 1 and "fewer than one batch of 256" in warnings[0]
    assert check_for_domain(tiny(300), "t.hdf5", "hopper-gravity", "target", batch_size=256) == []


@pytest.mark.parametrize("made_in, expected, role, match", [
    ("hopper-source", "hopper-gravity", "target", "swapped"),
    ("hopper-kinematic", "hopper-source", "source", "swapped"),
    ("walker2d-source", "halfcheetah-source", "source", "another robot"),  # same widths, other robot
    ("hopper-kinematic", "hopper-gravity", "target", "another shift"),
])
def test_check_for_domain_reads_the_files_metadata_domain(tmp_path, made_in, expected, role, match):
    from dmc.domains import get_domain

    d = get_domain(expected)
    path = write_hdf5(tiny(40, obs_dim=d.obs_dim, action_dim=d.action_dim), tmp_path / "d.hdf5",
                      metadata={"domain": made_in})
    data = load(path)
    with pytest.raises(DmcError, match=match) as e:
        check_for_domain(data, path, expected, role)
    assert str(path) in str(e.value) and made_in in str(e.value)
    assert check_for_domain(data, path, made_in, role) == []


def test_check_for_domain_on_made_files_in_both_formats(tmp_path):
    from dmc.behavior.make import make_dataset

    for name in ("src.hdf5", "src.npz"):
        path, _ = make_dataset("hopper-source", "random", size=40, seed=0, out=tmp_path / name)
        data = load(path, domain="hopper-gravity")  # the widths alone cannot tell
        with pytest.raises(DmcError, match="swapped"):
            check_for_domain(data, path, "hopper-gravity", "target")
        assert check_for_domain(data, path, "hopper-source", "source") == []


def test_gap_refuses_two_robots_named_by_their_metadata(tmp_path, capsys):
    walker = write_hdf5(tiny(60, obs_dim=17, action_dim=6, seed=1), tmp_path / "walker.hdf5",
                        metadata={"domain": "walker2d-source"})
    cheetah = write_hdf5(tiny(60, obs_dim=17, action_dim=6, seed=2), tmp_path / "cheetah.hdf5",
                         metadata={"domain": "halfcheetah-gravity"})
    rc = main(["gap", "--source", str(walker), "--target", str(cheetah), "--out", str(tmp_path / "s.npz"),
               "--no-figures", "--quiet"])
    err = _one_line_error(capsys, "gap")
    assert rc == 2 and "two robots" in err and "walker2d-source" in err and "halfcheetah-gravity" in err
    assert not (tmp_path / "s.npz").exists()
