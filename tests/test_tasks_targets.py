"""The paper's 72 tasks and their published OTDF target files: the table, the resolver, `dmc data fetch
otdf`, `dmc tasks`, and the pipeline's choice of target file. No test uses the network."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import pytest

from dmc.cli import main
from dmc.data import otdf as pub
from dmc.domains import get_domain
from dmc.errors import DmcError
from dmc.experiments.tasks import paper_tasks, parse_task
from dmc.paths import file_sha256

ROBOTS = ("hopper", "walker2d", "halfcheetah", "ant")
COMMIT = "41e2e626844bd6b65e2316a418ce4d6df4bbe775"


def _damaged_copy(src: Path, dest_dir: Path) -> Path:
    """A copy of ``src`` in ``dest_dir`` with one byte flipped."""
    dest_dir.mkdir(parents=True, exist_ok=True)
    dest = dest_dir / src.name
    data = bytearray(src.read_bytes())
    data[len(data) // 2] ^= 0xFF
    dest.write_bytes(bytes(data))
    return dest


# --- the table and the tasks ---------------------------------------------------------------------

def test_the_table_lists_24_files_and_matches_them(otdf):
    table = list(pub.PUBLISHED.values())
    assert len(table) == 24
    assert {(e.robot, e.shift, e.quality) for e in table} == {
        (r, s, q) for r in ROBOTS for s in ("gravity", "kinematic") for q in ("medium", "medium-expert", "expert")}
    assert {p.name for p in otdf.glob("*.hdf5")} == {e.name for e in table}
    for e in table:
        assert file_sha256(otdf / e.name) == e.sha256, e.name
        assert e.url == f"https://github.com/dmksjfl/OTDF/raw/{COMMIT}/datasets/{e.name}"


def test_all_72_task_names_parse_and_map_to_their_file():
    tasks = paper_tasks()
    names = [t.name for t in tasks]
    assert len(names) == len(set(names)) == 72
    assert {t.robot for t in tasks} == set(ROBOTS)
    for t in tasks:
        assert parse_task(t.name) == t
        get_domain(t.source_domain), get_domain(t.target_domain)
        assert pub.target_file_for(t) == pub.target_file_for(t.name)
    assert len({pub.target_file_for(t) for t in tasks}) == 24
    assert pub.target_file_for("hopper-gravity-m-m") == "hopper_gravity_0.5_medium.hdf5"
    assert pub.target_file_for("halfcheetah-gravity-mr-e") == "halfcheetah_gravity_0.5_expert.hdf5"
    assert pub.target_file_for("ant-kinematic-me-m") == "ant_kinematic_medium.hdf5"
    assert pub.target_file_for("walker2d-kinematic-m-me") == "walker2d_kinematic_medium_expert.hdf5"
    with pytest.raises(DmcError, match="no published OTDF target file"):
        pub.target_file_for("hopper-gravity-m-r")


# --- the resolver --------------------------------------------------------------------------------

def test_resolver_folder_order(otdf, tmp_path, monkeypatch):
    monkeypatch.delenv("DMC_TARGET_DIR", raising=False)
    monkeypatch.setenv("DMC_HOME", str(tmp_path / "home"))
    assert pub.target_folder()[0] == tmp_path / "home" / "targets" / "otdf"
    monkeypatch.setenv("DMC_TARGET_DIR", str(otdf))
    assert pub.published_target("hopper-gravity-m-m") == otdf / "hopper_gravity_0.5_medium.hdf5"
    with pytest.raises(DmcError):  # target_dir comes first and is not searched past
        pub.published_target("hopper-gravity-m-m", tmp_path / "empty")


def test_resolver_errors_name_the_file_the_folder_and_the_fetch_command(otdf, tmp_path):
    empty = tmp_path / "empty"
    with pytest.raises(DmcError) as e:
        pub.published_target("walker2d-kinematic-m-e", empty)
    msg = str(e.value)
    assert "walker2d_kinematic_expert.hdf5" in msg and str(empty) in msg and "not found" in msg
    assert "dmc data fetch otdf --from DIR" in msg.replace(f" --only walker2d_kinematic_expert.hdf5 --to {empty}", "")
    assert "dmc data fetch otdf --only" in msg and "download" in msg

    bad = tmp_path / "bad"
    _damaged_copy(otdf / "ant_gravity_0.5_medium.hdf5", bad)
    with pytest.raises(DmcError) as e:
        pub.published_target("ant-gravity-mr-m", bad)
    msg = str(e.value)
    assert "ant_gravity_0.5_medium.hdf5" in msg and str(bad) in msg and "sha256" in msg
    assert "dmc data fetch otdf" in msg
    assert pub.target_status("ant-gravity-mr-m", bad) == "mismatch"
    assert pub.target_status("ant-gravity-mr-m", empty) == "missing"
    assert pub.target_status("ant-gravity-mr-m", otdf) == "ok"


# --- dmc data fetch otdf -------------------------------------------------------------------------

def test_fetch_from_a_folder_copies_checks_and_skips(otdf, tmp_path, capsys):
    dest = tmp_path / "targets"
    assert main(["data", "fetch", "otdf", "--from", str(otdf), "--to", str(dest), "--only", "hopper_*"]) == 0
    out = capsys.readouterr().out
    assert "copied 6, already present 0" in out
    assert sorted(p.name for p in dest.iterdir()) == sorted(n for n in pub.BY_NAME if n.startswith("hopper_"))

    assert main(["data", "fetch", "otdf", "--from", str(otdf), "--to", str(dest), "--json", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert len(summary["written"]) == 18 and len(summary["skipped"]) == 6
    assert all(n.startswith("hopper_") for n in summary["skipped"])
    for name, entry in pub.BY_NAME.items():
        assert file_sha256(dest / name) == entry.sha256
    assert not list(dest.glob(".*"))  # no temp files left behind

    # a damaged file already in the folder is replaced, not skipped
    damaged = _damaged_copy(otdf / "walker2d_gravity_0.5_expert.hdf5", tmp_path / "x")
    shutil.copyfile(damaged, dest / damaged.name)
    summary = pub.fetch(otdf, dest=dest, progress=False)
    assert summary["written"] == [damaged.name] and len(summary["skipped"]) == 23


def test_fetch_refuses_a_damaged_source_and_names_it(otdf, tmp_path, capsys):
    src = tmp_path / "src"
    _damaged_copy(otdf / "halfcheetah_kinematic_medium.hdf5", src)
    shutil.copyfile(otdf / "halfcheetah_kinematic_expert.hdf5", src / "halfcheetah_kinematic_expert.hdf5")
    dest = tmp_path / "dest"
    assert main(["data", "fetch", "otdf", "--from", str(src), "--to", str(dest), "--quiet",
                 "--only", "halfcheetah_kinematic_*"]) == 2
    err = capsys.readouterr().err
    assert "halfcheetah_kinematic_medium.hdf5" in err and "sha256" in err and "not written" in err
    assert "halfcheetah_kinematic_medium_expert.hdf5" in err  # missing from --from, also named
    assert sorted(p.name for p in dest.iterdir()) == ["halfcheetah_kinematic_expert.hdf5"]  # the good one is kept


def test_fetch_only_that_matches_nothing_is_an_error(otdf, tmp_path, capsys):
    assert main(["data", "fetch", "otdf", "--from", str(otdf), "--to", str(tmp_path), "--only", "pendulum*"]) == 2
    assert "--only 'pendulum*'" in capsys.readouterr().err


def test_fetch_download_uses_the_pinned_urls(otdf, tmp_path, monkeypatch):
    """The download path with an opener serving the local files (and one wrong file)."""
    asked = []

    class Response(io.BytesIO):
        def __exit__(self, *exc):
            self.close()

    def opener(url, timeout=None):
        asked.append(url)
        name = url.rsplit("/", 1)[1]
        body = (otdf / name).read_bytes()
        if name == "ant_kinematic_expert.hdf5":
            body = body[:-1] + bytes([body[-1] ^ 1])
        return Response(body)

    monkeypatch.setattr(pub, "_urlopen", opener)
    monkeypatch.setenv("DMC_TARGET_DIR", str(tmp_path / "env_dest"))  # the default destination
    summary = pub.fetch(only="ant_kinematic_*", progress=False)
    assert asked == [f"https://github.com/dmksjfl/OTDF/raw/{COMMIT}/datasets/{n}" for n in
                     ("ant_kinematic_expert.hdf5", "ant_kinematic_medium.hdf5", "ant_kinematic_medium_expert.hdf5")]
    assert summary["written"] == ["ant_kinematic_medium.hdf5", "ant_kinematic_medium_expert.hdf5"]
    assert list(summary["refused"]) == ["ant_kinematic_expert.hdf5"]
    assert sorted(p.name for p in (tmp_path / "env_dest").iterdir()) == summary["written"]
    assert "ant_kinematic_expert.hdf5" in pub.fetch_problems(summary)


# --- dmc tasks -----------------------------------------------------------------------------------

def test_tasks_json_with_the_target_folder(otdf, monkeypatch, capsys):
    monkeypatch.setenv("DMC_TARGET_DIR", str(otdf))
    assert main(["tasks", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 72 and len({r["task"] for r in rows}) == 72
    assert all(r["target"]["available"] and r["target"]["status"] == "ok" for r in rows)
    assert all(Path(r["target"]["path"]) == otdf / r["target"]["file"] for r in rows)
    by = {r["task"]: r for r in rows}
    from dmc.behavior.make import can_make

    # ant's policies are trained in segments (bench/train_policy.py) and may be exported here already
    assert by["ant-kinematic-me-m"]["source"] == {"domain": "ant-source", "quality": "medium-expert",
                                                  "size": 2_000_000, "available": can_make("ant-source",
                                                                                           "medium-expert")}
    assert by["hopper-gravity-mr-e"]["source"] == {"domain": "hopper-source", "quality": "medium-replay",
                                                   "size": 400_000, "available": True}
    assert by["halfcheetah-gravity-m-me"]["target"]["file"] == "halfcheetah_gravity_0.5_medium_expert.hdf5"
    # the sources the bundled behaviour policies can make: hopper and walker2d, and any robot exported since
    made = {r for r in ("halfcheetah", "ant") if can_make(f"{r}-source", "medium")}
    assert {r["robot"] for r in rows if r["source"]["available"]} == {"hopper", "walker2d", *made}


def test_tasks_without_the_target_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DMC_TARGET_DIR", raising=False)
    monkeypatch.setenv("DMC_HOME", str(tmp_path / "home"))
    assert main(["tasks", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 72
    assert not any(r["target"]["available"] for r in rows)
    assert {r["target"]["status"] for r in rows} == {"missing"}
    assert main(["tasks", "--target-dir", str(tmp_path / "none")]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:1] == ["task"] and lines[1].split()[0] == "hopper-gravity-m-m"
    assert "published target present for 0" in out and "dmc data fetch otdf" in out


# --- the pipeline's target -----------------------------------------------------------------------

class Sentinel(Exception):
    pass


def test_dmc_run_without_target_uses_the_published_file(otdf, random_policy_files, tmp_path, monkeypatch, capsys):
    from dmc.experiments import pipeline

    seen = {}

    def stop(t, a, p, seed, data, quiet):
        seen.update(data)
        raise Sentinel

    monkeypatch.setattr(pipeline, "_prepare", stop)
    src = random_policy_files / "source.hdf5"
    with pytest.raises(Sentinel):
        main(["run", "--task", "hopper-gravity-m-me", "--source", str(src), "--target-dir", str(otdf),
              "--runs", str(tmp_path / "runs"), "--quiet"])
    assert seen["tar_path"] == otdf / "hopper_gravity_0.5_medium_expert.hdf5"
    assert seen["hashes"]["target"] == pub.BY_NAME["hopper_gravity_0.5_medium_expert.hdf5"].sha256
    assert len(seen["tar"]) == 4333

    # an explicit --target still wins
    seen.clear()
    with pytest.raises(Sentinel):
        main(["run", "--task", "hopper-gravity-m-me", "--source", str(src), "--target-dir", str(otdf),
              "--target", str(random_policy_files / "target.hdf5"), "--runs", str(tmp_path / "runs2"), "--quiet"])
    assert seen["tar_path"] == random_policy_files / "target.hdf5"


def _profile():
    from dmc.experiments import get_run_profile

    return get_run_profile("cpu")


def test_load_datasets_ant_target_is_the_published_file(otdf, tmp_path):
    """Ant's 111-wide published observations load as 27 wide beside a (tiny) ant source."""
    from dmc.behavior import random_policy, rollout
    from dmc.data import write_hdf5
    from dmc.experiments.pipeline import _load_datasets

    src = tmp_path / "ant_source.hdf5"
    write_hdf5(rollout("ant-source", random_policy(8), size=100, seed=0), src)
    data = _load_datasets(parse_task("ant-kinematic-me-e"), _profile(), src, None, True, target_dir=otdf)
    assert data["tar_path"] == otdf / "ant_kinematic_expert.hdf5"
    assert data["tar"].obs_dim == 27 and len(data["tar"]) == 5000


def test_load_datasets_mismatch_is_an_error_never_a_fallback(otdf, random_policy_files, tmp_path, monkeypatch):
    from dmc.experiments import pipeline

    def no_making(*a, **k):
        raise AssertionError("a made target was used")

    monkeypatch.setattr(pipeline, "dataset_path", no_making)
    bad = tmp_path / "bad"
    _damaged_copy(otdf / "hopper_gravity_0.5_medium.hdf5", bad)
    with pytest.raises(DmcError, match="hopper_gravity_0.5_medium.hdf5.*sha256.*dmc data fetch otdf"):
        pipeline._load_datasets(parse_task("hopper-gravity-m-m"), _profile(), random_policy_files / "source.hdf5",
                                None, True, target_dir=bad)


def test_load_datasets_falls_back_to_a_made_target_with_a_note(random_policy_files, tmp_path, monkeypatch, capsys):
    from dmc.experiments import pipeline

    made = random_policy_files / "target.hdf5"
    calls = []
    monkeypatch.setattr(pipeline, "dataset_path", lambda *a: calls.append(a) or (made, file_sha256(made)))
    data = pipeline._load_datasets(parse_task("hopper-gravity-m-m"), _profile(), random_policy_files / "source.hdf5",
                                   None, True, target_dir=tmp_path / "empty")
    assert data["tar_path"] == made and calls[0][0] == "hopper-gravity" and calls[0][4] == "target"
    assert data["hashes"]["target"] == file_sha256(made)
    err = capsys.readouterr().err
    assert "no published target file hopper_gravity_0.5_medium.hdf5" in err and "dmc data fetch otdf" in err


def test_load_datasets_without_policies_or_published_file_names_the_fetch(tmp_path, monkeypatch):
    """halfcheetah has no bundled target policies: the missing published file is the error."""
    from dmc.experiments import pipeline

    monkeypatch.setattr(pipeline, "dataset_path", lambda *a: (_ for _ in ()).throw(AssertionError("made")))
    with pytest.raises(DmcError, match="halfcheetah_kinematic_medium.hdf5 not found.*dmc data fetch otdf"):
        pipeline._load_role("halfcheetah-kinematic", "medium", _profile(), None, "target", target_dir=tmp_path)
