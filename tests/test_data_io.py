import h5py
import numpy as np
import pytest

from dmc.behavior import random_policy, rollout
from dmc.data import (
    DatasetError, Transitions, concatenate, load, read_hdf5, recover_timeouts, summarize, write_hdf5,
    write_npz,
)
from helpers import tiny


def assert_same(a: Transitions, b: Transitions):
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, getattr(b, k), err_msg=k)


def test_hdf5_round_trip_with_qpos_and_metadata(tmp_path):
    data = rollout("hopper-source", random_policy(3), episodes=2, seed=3)
    path = write_hdf5(data, tmp_path / "d.hdf5", metadata={"policy": "random", "seed": 3})
    back = load(path, domain="hopper-source")
    assert_same(data, back)
    assert back.qpos.shape == (len(data), 6) and back.qvel.shape == (len(data), 6)
    assert back.metadata["policy"] == "random" and back.metadata["seed"] == 3
    with h5py.File(path) as f:  # D4RL key names and dtypes
        assert set(f) >= {"observations", "actions", "rewards", "next_observations", "terminals", "timeouts", "infos"}
        assert f["terminals"].dtype == bool


def test_npz_round_trip_without_pickle(tmp_path):
    data = tiny(30)
    path = write_npz(data, tmp_path / "d.npz")
    with np.load(path, allow_pickle=False) as z:
        assert "observations" in z.files
    assert_same(data, load(path))


def test_rewards_column_and_bool_terminals_are_normalised():
    t = tiny(10, rewards=np.ones((10, 1)), terminals=np.zeros(10, dtype=bool))
    assert t.rewards.shape == (10,) and t.terminals.dtype == np.float32


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path):
    path = tmp_path / "d.hdf5"
    write_hdf5(tiny(10), path)
    before = path.read_bytes()

    with pytest.raises(TypeError):  # fails half-way: the arrays are written, the metadata cannot be
        write_hdf5(tiny(12), path, metadata={"unstorable": object()})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["d.hdf5"]  # no temp file left behind


def test_recover_timeouts_from_broken_state_chains():
    obs = np.arange(10, dtype=np.float32)[:, None].repeat(2, 1)
    nxt = obs + 1
    nxt[3] = 99  # an episode ends after row 3 without a terminal
    term = np.zeros(10)
    term[6] = 1
    nxt[6] = -5
    t = recover_timeouts(obs, nxt, term)
    assert list(np.flatnonzero(t)) == [3]  # row 6 is a terminal; the last row is left open


def test_recover_timeouts_splits_unbroken_runs_at_the_time_limit():
    obs = np.arange(25, dtype=np.float32)[:, None]
    t = recover_timeouts(obs, obs + 1, np.zeros(25), max_episode_steps=10)
    assert list(np.flatnonzero(t)) == [9, 19]


def test_episode_returns_and_summary():
    t = tiny(10, rewards=np.arange(10.0), terminals=np.eye(10)[9], timeouts=np.eye(10)[3])
    np.testing.assert_allclose(t.episode_returns(), [0 + 1 + 2 + 3, sum(range(4, 10))])
    s = summarize(t)
    assert s["n"] == 10 and s["episodes"] == 2 and s["partial_episodes"] == 0
    assert s["returns"]["max"] == sum(range(4, 10))


def test_summary_leaves_out_a_final_episode_cut_by_the_file_end():
    t = tiny(10, rewards=np.ones(10), terminals=np.zeros(10), timeouts=np.eye(10)[5])
    s = summarize(t)
    assert s["episodes"] == 1 and s["partial_episodes"] == 1 and s["returns"]["mean"] == 6


def test_concatenate_and_select():
    a, b = tiny(5, seed=1), tiny(7, seed=2)
    c = concatenate([a, b])
    assert len(c) == 12
    np.testing.assert_array_equal(c.select(slice(5, None)).observations, b.observations)


def _write_raw(path, **arrays):
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f.create_dataset(k, data=v)


def test_ant_111_wide_observations_are_cut_to_27_only_when_contacts_are_zero(tmp_path):
    n = 8
    rng = np.random.default_rng(0)
    obs = np.zeros((n, 111), np.float32)
    obs[:, :27] = rng.normal(size=(n, 27))
    nxt = np.zeros_like(obs)
    nxt[:, :27] = rng.normal(size=(n, 27))
    common = dict(actions=np.zeros((n, 8)), rewards=np.zeros((n, 1)), terminals=np.zeros(n))
    _write_raw(tmp_path / "ok.hdf5", observations=obs, next_observations=nxt, **common)
    d = load(tmp_path / "ok.hdf5", domain="ant-gravity")
    assert d.obs_dim == 27
    np.testing.assert_array_equal(d.observations, obs[:, :27])
    obs[5, 40] = 0.1
    _write_raw(tmp_path / "bad.hdf5", observations=obs, next_observations=nxt, **common)
    with pytest.raises(DatasetError, match=r"bad.hdf5.*'observations'.*row 5.*contact forces"):
        load(tmp_path / "bad.hdf5", domain="ant-gravity")


def test_otdf_files_read_like_the_paper_table(otdf):
    # The paper's "trajectory returns of the target datasets": hopper gravity medium 1784.88 / 2885.13 / 2367.66.
    d = load(otdf / "hopper_gravity_0.5_medium.hdf5", domain="hopper-gravity")
    s = summarize(d)
    assert s["n"] == 5000 and s["obs_dim"] == 11 and s["action_dim"] == 3
    assert s["returns"]["min"] == pytest.approx(1784.88, abs=0.01)
    assert s["returns"]["max"] == pytest.approx(2885.13, abs=0.01)
    assert s["returns"]["mean"] == pytest.approx(2367.66, abs=0.01)
    assert d.metadata["format"] == "otdf"
    e = summarize(load(otdf / "hopper_gravity_0.5_expert.hdf5"))
    assert e["returns"]["mean"] == pytest.approx(4051.07, abs=0.01)
    ant = load(otdf / "ant_gravity_0.5_medium_expert.hdf5", domain="ant-gravity")
    assert ant.obs_dim == 27 and len(ant) == 3151
    assert summarize(ant)["returns"]["mean"] == pytest.approx(2131.79, abs=0.01)
    me = load(otdf / "hopper_gravity_0.5_medium_expert.hdf5")  # 1-D rewards, bool terminals
    assert me.rewards.shape == (4333,) and set(np.unique(me.terminals)) <= {0.0, 1.0}


def _random_minari_dataset(dataset_id: str, episodes: int, max_steps: int):
    """A small Hopper-v5 dataset of random actions, made with Minari's own collector in its root."""
    minari = pytest.importorskip("minari", reason="the minari extra is not installed")
    import gymnasium as gym

    env = minari.DataCollector(gym.make("Hopper-v5", max_episode_steps=max_steps))
    for ep in range(episodes):
        env.reset(seed=ep)
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            done = term or trunc
    return env.create_dataset(dataset_id=dataset_id, algorithm_name="random")


def test_minari_dataset_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ds = _random_minari_dataset("dmc/hopper-test-v0", episodes=2, max_steps=30)
    folder = tmp_path / "dmc" / "hopper-test-v0"
    d = load(folder, domain="hopper-source")
    eps = list(ds.iterate_episodes())
    assert len(d) == sum(len(e.actions) for e in eps)
    np.testing.assert_allclose(d.observations[: len(eps[0].actions)], eps[0].observations[:-1], rtol=1e-6)
    assert d.episode_ends().sum() == 2


def test_rollout_chains_states_within_episodes():
    d = rollout("halfcheetah-gravity", random_policy(6), size=150, seed=0, max_episode_steps=50)
    ends = d.episode_ends()
    np.testing.assert_array_equal(d.next_observations[:-1][~ends[:-1]], d.observations[1:][~ends[:-1]])
    assert not np.allclose(d.observations, d.next_observations)
    assert list(np.flatnonzero(d.timeouts)) == [49, 99, 149]
    assert d.episode_lengths().tolist() == [50, 50, 50]


def test_minari_id_loads_through_minaris_api_and_is_pinned_by_hash(tmp_path, monkeypatch):
    """``minari:ID`` finds the dataset in Minari's own root; the run manifest pins the folder by sha256,
    and a dataset Minari does not have is one error that says how to get it (dmc never downloads)."""
    from dmc.data.load import dataset_location, dataset_sha256
    from dmc.errors import DmcError
    from dmc.experiments.pipeline import _load_role
    from dmc.experiments.profiles import get_run_profile

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    _random_minari_dataset("mujoco/hopper/tiny-v0", episodes=3, max_steps=20)
    folder = dataset_location("minari:mujoco/hopper/tiny-v0")
    assert folder.is_dir() and (tmp_path / "root") in folder.parents
    by_id = load("minari:mujoco/hopper/tiny-v0", domain="hopper-source")
    by_folder = load(folder, domain="hopper-source")
    np.testing.assert_array_equal(by_id.observations, by_folder.observations)
    data, path, digest = _load_role("hopper-source", "medium", get_run_profile("demo"), "minari:mujoco/hopper/tiny-v0",
                                    "source")
    assert len(data) == len(by_id) and path == folder and digest == dataset_sha256(folder)
    assert len(digest) == 64
    some_file = next(f for f in sorted(folder.rglob("*")) if f.is_file())
    some_file.write_bytes(some_file.read_bytes() + b" ")
    assert dataset_sha256(folder) != digest
    with pytest.raises(DatasetError, match=r"mujoco/hopper/absent-v0.*minari download mujoco/hopper/absent-v0"):
        load("minari:mujoco/hopper/absent-v0")
    with pytest.raises(DatasetError, match="expected minari:ID"):
        load("minari:")
    with pytest.raises(DmcError, match="observation width 11, expected 17"):
        load("minari:mujoco/hopper/tiny-v0", domain="walker2d-source")


def test_data_check_on_a_source_domain_gives_an_absolute_verdict(tmp_path, capsys):
    import json

    from dmc.behavior.make import make_dataset
    from dmc.cli import main

    path, _ = make_dataset("hopper-source", "medium", size=300, seed=0, out=tmp_path / "src.hdf5")
    assert main(["data", "check", str(path), "--domain", "hopper-source"]) == 0
    out = capsys.readouterr().out
    assert "matches hopper-source" in out and "NOT" not in out
    assert main(["data", "check", str(path), "--domain", "hopper-source", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["ok"] and res["target_error"] < 1e-5
    other, _ = make_dataset("hopper-gravity", "medium", size=300, seed=0, out=tmp_path / "grav.hdf5")
    assert main(["data", "check", str(other), "--domain", "hopper-source", "--json"]) == 0
    assert not json.loads(capsys.readouterr().out)["ok"]  # half-gravity rows do not replay in the source
