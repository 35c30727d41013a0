"""Made datasets written as Minari datasets read back bit-identical (through ``dmc.data.load`` and
``minari.load_dataset``), with the domain's physics in the metadata; a source of other physics warns."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("minari")

from dmc.data import DatasetError, check_for_domain, load  # noqa: E402
from dmc.data.minari_io import write_minari  # noqa: E402

ARRAYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts", "qpos", "qvel")


@pytest.fixture(autouse=True)
def minari_root(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def made(tmp_path, domain="hopper-gravity", size=None, episodes=2):
    from dmc.behavior.make import make_dataset

    path, _ = make_dataset(domain, "medium", size=size, episodes=None if size else episodes, seed=0,
                           out=tmp_path / f"{domain}.hdf5")
    return path


def test_make_out_minari_reads_back_bit_identical(tmp_path, minari_root):
    import minari

    from dmc.cli import main

    assert main(["data", "make", "--domain", "hopper-gravity", "--quality", "medium", "--size", "700",
                 "--out", "minari:dmc/hopper-gravity/medium-v0"]) == 0
    from dmc.behavior.make import default_path

    original = load(default_path("hopper-gravity", "medium", 0, 700, None))
    back = load("minari:dmc/hopper-gravity/medium-v0", domain="hopper-gravity")
    for key in ARRAYS:
        a, b = getattr(original, key), getattr(back, key)
        assert a.dtype == b.dtype and np.array_equal(a, b), key
    assert back.metadata["domain"] == "hopper-gravity" and back.metadata["physics"] == "mujoco210"

    ds = minari.load_dataset("dmc/hopper-gravity/medium-v0")  # Minari's own reader: the same rows
    episodes = list(ds.iterate_episodes())
    assert sum(len(ep.actions) for ep in episodes) == len(original) == ds.total_steps
    assert np.array_equal(np.concatenate([ep.observations[:-1] for ep in episodes]), original.observations)
    assert np.array_equal(np.concatenate([ep.rewards for ep in episodes]), original.rewards)
    assert ds.spec.env_spec.id == "dmc/hopper-gravity-v0"
    meta = ds.storage.metadata
    assert meta["dmc_physics"] == "mujoco210" and json.loads(meta["dmc_metadata"])["domain"] == "hopper-gravity"


def test_export_refuses_an_existing_id_without_force(tmp_path, capsys):
    from dmc.cli import main

    path = made(tmp_path)
    assert main(["data", "export", str(path), "--minari", "dmc/hopper-gravity/t-v0"]) == 0
    assert "2 episodes" in capsys.readouterr().out
    assert main(["data", "export", str(path), "--minari", "dmc/hopper-gravity/t-v0"]) == 2
    assert "--force replaces it" in capsys.readouterr().err
    assert main(["data", "export", str(path), "--minari", "dmc/hopper-gravity/t-v0", "--force"]) == 0


def test_a_broken_episode_sequence_is_refused_naming_the_row(tmp_path):
    data = load(made(tmp_path))
    nxt = data.next_observations.copy()
    nxt[3] += 1.0
    with pytest.raises(DatasetError, match="row 3"):
        write_minari(data.replace(next_observations=nxt), "dmc/x/broken-v0")


def test_data_without_a_domain_needs_one(tmp_path):
    data = load(made(tmp_path))
    with pytest.raises(DatasetError, match="--domain"):
        write_minari(data.replace(metadata={}), "dmc/x/nodomain-v0")


def test_a_source_of_other_physics_warns(tmp_path):
    """A dataset in native physics (as Minari's stock Hopper-v5 datasets are) given to the default,
    mujoco210, domain: a warning naming both physics and the domain that matches."""
    data = load(made(tmp_path, "hopper-source"))
    write_minari(data, "dmc/hopper-source/native-v0", domain="hopper-source@native")
    back = load("minari:dmc/hopper-source/native-v0")
    assert back.metadata["physics"] == "native"
    warnings = check_for_domain(back, None, "hopper-source", "source")
    assert any("native physics" in w and "mujoco210" in w and "hopper-source@native" in w for w in warnings)
    assert not any("physics" in w for w in check_for_domain(back, None, "hopper-source@native", "source"))


def test_a_stock_gymnasium_env_reads_as_native_physics(tmp_path):
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    data = load(made(tmp_path, "hopper-source"))
    ep = EpisodeBuffer(observations=np.concatenate([data.observations[:5], data.next_observations[4:5]]),
                       actions=data.actions[:5], rewards=data.rewards[:5], terminations=np.zeros(5, bool),
                       truncations=np.eye(5, dtype=bool)[-1])
    minari.create_dataset_from_buffers("stock/hopper/x-v0", [ep], env=gym.spec("Hopper-v5"), data_format="hdf5",
                                       observation_space=gym.spaces.Box(-np.inf, np.inf, (11,), np.float32))
    back = load("minari:stock/hopper/x-v0")
    assert back.metadata["physics"] == "native" and "domain" not in back.metadata
