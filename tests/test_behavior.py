"""SAC behaviour-policy training, export to bundled safetensors, and D4RL-style dataset making."""

import json
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from dmc.behavior import policies
from dmc.behavior.make import make_dataset
from dmc.behavior.policies import export_policies, load_policy, pick_checkpoints
from dmc.behavior.sac import SACConfig, train_sac
from dmc.errors import DmcError

TINY = SACConfig(hidden=32, batch=64, warmup=300, chunk=200, total_steps=1200, eval_every=400, eval_episodes=2)


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sac") / "hopper-source"
    train_sac("hopper-source", out, SACConfig(**{**TINY.__dict__, "total_steps": 800}), quiet=True)
    train_sac("hopper-source", out, TINY, quiet=True)  # resumes at step 800 and continues to 1200
    return out


def test_sac_resumes_and_logs_a_curve(sac_run):
    rows = [json.loads(x) for x in (sac_run / "curve.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [400, 800, 1200]
    assert len(list((sac_run / "snapshots").glob("*.msgpack"))) == 3
    assert all(np.isfinite(r["critic_loss"]) for r in rows[1:])


def test_pick_checkpoints_prefers_the_medium_band():
    curve = [{"step": s, "return_mean": r, "return_std": 1.0}
             for s, r in [(1, 10), (2, 500), (3, 1200), (4, 2000), (5, 3000), (6, 2900)]]
    p = pick_checkpoints(curve, replay_count=3)
    assert p["expert"]["step"] == 5 and p["medium"]["step"] == 3 and p["medium_in_band"]
    assert [r["step"] for r in p["replay"]] == [1, 2, 3]


def test_pick_checkpoints_takes_d4rls_medium_level_where_given():
    """Ant's expert is 4,200 where D4RL's medium is 3,000: 40% of the expert (1,680) is no medium."""
    curve = [{"step": s, "return_mean": r, "return_std": 1.0}
             for s, r in [(1, 500), (2, 1700), (3, 2500), (4, 2950), (5, 3600), (6, 4200), (7, 3100)]]
    rel = pick_checkpoints(curve)
    assert rel["medium"]["step"] == 2 and rel["medium_rule"] == "40% of the expert"
    p = pick_checkpoints(curve, replay_count=10, medium_return=3000.0)
    assert p["medium"]["step"] == 4 and p["medium_in_band"] and p["medium_target"] == 3000.0
    assert [r["step"] for r in p["replay"]] == [1, 2, 3, 4]  # the sequence ends at the medium
    assert pick_checkpoints(curve, medium_return=9000.0)["medium"]["step"] == 6  # never above the expert
    assert not pick_checkpoints(curve[:2], medium_return=3000.0)["medium_in_band"]


@pytest.fixture()
def weights(sac_run, tmp_path, monkeypatch):
    monkeypatch.setattr(policies, "WEIGHTS", tmp_path / "weights")
    # these weights are this process's: roll out here, not in a reference-kernel child (which loads the bundled ones)
    monkeypatch.setenv("DMC_DATASET_KERNELS", "native")
    for domain in ("hopper-source", "hopper-gravity"):
        export_policies(sac_run, domain, dest=tmp_path / "weights" / domain)
    return tmp_path / "weights"


def test_export_writes_safetensors_and_a_card(weights):
    card = json.loads((weights / "hopper-source" / "card.json").read_text())
    assert card["seed"] == 0 and card["training_steps"] == 1200 and card["network"]["hidden"] == 32
    assert {"expert", "medium", "replay_00"} <= set(card["checkpoints"])
    for ck in card["checkpoints"].values():
        assert {"step", "return_mean", "return_std"} <= set(ck)
    assert not list((weights / "hopper-gravity").glob("replay_*"))  # replay sequences: source only
    actor = load_policy("hopper-source", "expert")
    a = actor(np.zeros((4, 11), np.float32), np.random.default_rng(0))
    assert a.shape == (4, 3) and np.all(np.abs(a) <= 1)
    with pytest.raises(DmcError, match="no bundled 'expert' policy for ant-kinematic"):
        load_policy("ant-kinematic", "expert")


@pytest.mark.parametrize("quality", ["random", "medium", "expert", "medium-expert", "medium-replay"])
def test_make_every_source_quality(weights, tmp_path, quality):
    path, s = make_dataset("hopper-source", quality, size=300, seed=1, out=tmp_path / f"{quality}.hdf5")
    assert s["n"] == 300 and s["obs_dim"] == 11 and s["action_dim"] == 3
    with h5py.File(path) as f:
        assert f["observations"].shape == (300, 11) and f["infos/qpos"].shape == (300, 6)
        assert f["metadata/quality"][()].decode() == quality
        assert f["metadata/domain"][()].decode() == "hopper-source"
        assert f["metadata/seed"][()] == 1
        policy = f["metadata/policy"][()].decode()
    assert ("random" if quality == "random" else "hopper-source/") in policy


def test_target_medium_expert_is_two_medium_and_three_expert_episodes(weights, tmp_path):
    path, s = make_dataset("hopper-gravity", "medium-expert", seed=0, out=tmp_path / "me.hdf5")
    assert s["episodes"] + s["partial_episodes"] == 5
    with h5py.File(path) as f:
        assert f["metadata/policy"][()].decode() == "hopper-gravity/medium,hopper-gravity/expert"


def test_same_seed_same_bytes(weights, tmp_path):
    a, _ = make_dataset("hopper-source", "medium", size=200, seed=3, out=tmp_path / "a.hdf5")
    b, _ = make_dataset("hopper-source", "medium", size=200, seed=3, out=tmp_path / "b.hdf5")
    c, _ = make_dataset("hopper-source", "medium", size=200, seed=4, out=tmp_path / "c.hdf5")
    assert a.read_bytes() == b.read_bytes() != c.read_bytes()


def test_a_progress_bar_shows_each_policy_and_changes_no_byte(weights, tmp_path, capfd):
    # the bar goes to stderr (from the child on the reference kernels, where there is one)
    a, _ = make_dataset("hopper-source", "medium-expert", size=200, seed=3, out=tmp_path / "a.hdf5")
    assert "hopper-source medium" not in capfd.readouterr().err
    b, _ = make_dataset("hopper-source", "medium-expert", size=200, seed=3, out=tmp_path / "b.hdf5", progress=True)
    err = capfd.readouterr().err
    assert "hopper-source medium: 100%" in err and "hopper-source expert: 100%" in err and "100/100" in err
    assert a.read_bytes() == b.read_bytes()


def test_default_path_names_the_resolved_amount(tmp_path, monkeypatch):
    """The CLI (which resolves the D4RL size) and the pipeline (which passes None) share a cache file."""
    from dmc.behavior.make import default_path

    monkeypatch.setenv("DMC_HOME", str(tmp_path))
    assert default_path("hopper-source", "medium", 0, None, None).name == "hopper-source-medium-n1000000-s0-v3.hdf5"
    assert default_path("hopper-source", "medium-replay", 1, None, None).name == "hopper-source-medium-replay-n400000-s1-v3.hdf5"
    assert default_path("hopper-gravity", "expert", 0, None, None).name == "hopper-gravity-expert-ep5-s0-v3.hdf5"
    assert default_path("hopper-gravity", "expert", 0, None, 2).name == "hopper-gravity-expert-ep2-s0-v3.hdf5"
    with pytest.raises(DmcError, match="not both"):
        default_path("hopper-source", "medium", 0, 10, 2)


def test_every_bundled_card_matches_its_weights():
    from dmc.behavior.policies import WEIGHTS, read_card
    from dmc.domains import get_domain

    domains = sorted(p.name for p in WEIGHTS.iterdir() if (p / "card.json").exists())
    assert {"hopper-source", "hopper-gravity", "walker2d-source", "walker2d-kinematic"} <= set(domains)
    for name in domains:
        d, card = get_domain(name), read_card(name)
        assert card["domain"] == name
        assert set(card["checkpoints"]) == {p.stem for p in (WEIGHTS / name).glob("*.safetensors")}, name
        assert card["checkpoints"]["expert"]["return_mean"] >= card["checkpoints"]["medium"]["return_mean"]
        for which in card["checkpoints"]:
            a = load_policy(name, which)(np.zeros((2, d.obs_dim), np.float32), np.random.default_rng(0))
            assert a.shape == (2, d.action_dim), (name, which)


def test_a_kept_run_restores_on_a_machine_that_lost_the_run_folder(sac_run, tmp_path):
    """The committed part (curve, snapshots, weights without optimiser or buffer) is enough to go on:
    the restored actor is the kept one, SAC refills its buffer before updating, and export works."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from train_policy import keep_run, restore_run  # the git-archiving of a policy run lives with its script

    keep = tmp_path / "keep"
    assert keep_run(sac_run, keep, every=800, dense_until=400) == 1200
    kept = sorted(p.stem for p in (keep / "snapshots").glob("*.safetensors"))
    assert kept == ["step_00000400", "step_00000800"]  # 1200 is neither dense nor a multiple of 800
    picked = tmp_path / "picked"
    keep_run(sac_run, picked, every=800, dense_until=0, picks={1200})  # a current pick survives too
    assert sorted(p.stem for p in (picked / "snapshots").glob("*.safetensors")) == ["step_00000800", "step_00001200"]
    fresh = tmp_path / "fresh"
    resume = restore_run(keep, fresh)
    assert resume == str(keep / "resume.msgpack")
    assert restore_run(keep, sac_run) is None  # a run folder with its own state is left alone
    from dmc import checkpoint

    blob = checkpoint.read(sac_run / "state.msgpack", "dmc-sac-state/1")
    small = checkpoint.read(keep / "resume.msgpack", "dmc-sac-resume/1")
    np.testing.assert_array_equal(small["actor"]["params"]["Dense_0"]["kernel"],
                                  blob["state"]["actor"]["params"]["params"]["Dense_0"]["kernel"])
    cfg = SACConfig(**{**TINY.__dict__, "total_steps": 2000})
    train_sac("hopper-source", fresh, cfg, quiet=True, resume_from=resume, refill=600)
    rows = [json.loads(x) for x in (fresh / "curve.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [400, 800, 1200, 1600, 2000]
    resumed = [json.loads(x) for x in (fresh / "resumed.jsonl").read_text().splitlines()]
    assert resumed == [{"step": 1200, "from": resume, "refill": 600}]
    assert "critic_loss" not in rows[3] and np.isfinite(rows[4]["critic_loss"])  # refilling, then learning
    card = json.loads((export_policies(fresh, "hopper-source", dest=tmp_path / "w") / "card.json").read_text())
    assert card["training_steps"] == 2000
    assert all(ck["step"] != 1200 for ck in card["checkpoints"].values())  # its snapshot was not kept


def test_repick_medium_takes_d4rls_level_among_kept_checkpoints_and_bumps_the_revision(tmp_path):
    """The re-pick copies the chosen checkpoint's weights into medium, keeps the old pick on the card,
    and a revision > 1 renames the cache file of every dataset rolled out with those policies."""
    from safetensors.numpy import load_file, save_file

    from dmc.behavior.policies import repick_medium

    rows = {"replay_00": (1000, 300.0), "replay_01": (2000, 2900.0), "replay_02": (3000, 1300.0),
            "medium": (3000, 1300.0), "expert": (4000, 3300.0)}
    for i, name in enumerate(rows):
        save_file({"Dense_0.kernel": np.full((2, 2), float(i), np.float32)}, str(tmp_path / f"{name}.safetensors"))
    card = {"domain": "walker2d-source", "medium_rule": "40% of the expert",
            "checkpoints": {n: {"step": s, "return_mean": r, "return_std": 1.0} for n, (s, r) in rows.items()}}
    (tmp_path / "card.json").write_text(json.dumps(card))
    out = repick_medium("walker2d-source", 3000.0, dest=tmp_path)
    assert out["checkpoints"]["medium"]["step"] == 2000 and out["revision"] == 2 and out["medium_in_band"]
    assert out["medium_before"] == {"step": 3000, "return_mean": 1300.0, "return_std": 1.0, "rule": "40% of the expert"}
    assert load_file(str(tmp_path / "medium.safetensors"))["Dense_0.kernel"][0, 0] == 1.0  # replay_01's weights
    assert json.loads((tmp_path / "card.json").read_text())["revision"] == 2
    assert repick_medium("walker2d-source", 3000.0, dest=tmp_path)["revision"] == 3
    card = json.loads((tmp_path / "card.json").read_text())
    (tmp_path / "card.json").write_text(json.dumps({**card, "replay_revision": 3}))  # as walker2d's card has
    again = repick_medium("walker2d-source", 3000.0, dest=tmp_path)
    assert again["revision"] == 4 and again["replay_revision"] == 4  # a new medium-replay name too


def test_a_repicked_domain_gets_new_cache_names_and_the_others_keep_theirs(tmp_path, monkeypatch):
    from dmc.behavior.make import default_path
    from dmc.behavior.policies import policy_revision

    monkeypatch.setenv("DMC_HOME", str(tmp_path))
    assert policy_revision("walker2d-source") >= 2 and policy_revision("hopper-source") == 1
    rev = policy_revision("walker2d-source")
    assert default_path("walker2d-source", "medium", 0, None, None).name == f"walker2d-source-medium-n1000000-s0-v3-r{rev}.hdf5"
    assert default_path("walker2d-source", "random", 0, None, None).name == "walker2d-source-random-n1000000-s0-v3.hdf5"
    assert default_path("hopper-source", "medium", 0, None, None).name == "hopper-source-medium-n1000000-s0-v3.hdf5"


def test_a_medium_replay_sequence_stops_at_the_medium_and_a_trimmed_one_gets_its_own_cache_name(tmp_path, monkeypatch):
    """D4RL's medium-replay is the buffer of a run trained up to the medium level: no bundled replay
    checkpoint after the medium's step is rolled out (walker2d's re-picked medium, 320k, comes before
    replay_09 at 360k). Trimming the sequence renames walker2d's medium-replay cache files only."""
    from dmc.behavior.make import default_path, policies_needed
    from dmc.behavior.policies import read_card, replay_sequence

    for domain in ("hopper-source", "walker2d-source", "halfcheetah-source", "ant-source"):
        card = read_card(domain)["checkpoints"]
        seq = replay_sequence(domain)
        assert seq and all(card[n]["step"] <= card["medium"]["step"] for n in seq), domain
        kept_after = [n for n in card if n.startswith("replay_") and n not in seq]
        assert all(card[n]["step"] > card["medium"]["step"] for n in kept_after), domain
    assert replay_sequence("walker2d-source")[-1] == "replay_08" and "replay_09" not in policies_needed(
        "walker2d-source", "medium-replay")
    assert len(replay_sequence("hopper-source")) == len([n for n in read_card("hopper-source")["checkpoints"]
                                                         if n.startswith("replay_")])
    monkeypatch.setenv("DMC_HOME", str(tmp_path))
    assert default_path("walker2d-source", "medium-replay", 0, None, None).name.endswith("-r3.hdf5")
    assert default_path("walker2d-source", "medium", 0, None, None).name.endswith("-r2.hdf5")  # same weights, same file
    assert default_path("hopper-source", "medium-replay", 0, None, None).name.endswith("-v3.hdf5")
