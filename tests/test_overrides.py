"""``--set``: one parser for every override; learner knobs reach the learner and the record."""

import json

import pytest

from dmc.cli import main
from dmc.errors import DmcError
from dmc.experiments import get_run_profile, run
from dmc.experiments.profiles import learner_knobs, parse_run_overrides
from dmc.overrides import parse_value

from test_pipeline import TINY, files  # noqa: F401  (the module's datasets fixture)


@pytest.mark.parametrize("val, default, ann, want", [
    ("1e6", 5, "int", 1_000_000), ("0.25", 1.0, "float", 0.25), ("off", True, "bool", False),
    ("YES", False, "bool", True), ("64,64", (256, 256), "tuple[int, ...]", (64, 64)),
    ("none", 5, "int | None", None), ("none", "x", "str", "none"), ("bf16", "f32", "str", "bf16"),
])
def test_values_take_their_fields_type(val, default, ann, want):
    assert parse_value("k=" + val, "k", val, default, ann) == want


@pytest.mark.parametrize("val, default, ann", [("maybe", True, "bool"), ("1.5", 5, "int"), ("x", 1.0, "float"),
                                               ("8,a", (1,), "tuple[int, ...]"), ("none", 5, "int")])
def test_a_value_of_the_wrong_type_names_the_key(val, default, ann):
    with pytest.raises(DmcError, match=f"--set 'k={val}'.*for k"):
        parse_value(f"k={val}", "k", val, default, ann)


def test_learner_knobs_parse_into_the_profile_and_rename_it():
    o = parse_run_overrides(["learner.expectile=0.8", "learner.beta=6", "learner.batch_target=64"], "cpu")
    p = get_run_profile("cpu", **o)
    assert p.learner_overrides == {"expectile": 0.8, "beta": 6.0, "batch_target": 64}
    assert p.learner_knobs() == {"expectile": 0.8, "beta": 6.0}
    assert p.batch_sizes() == {"batch_source": 128, "batch_target": 64}
    assert p.name.startswith("cpu+") and p.budgets()["learner_overrides"]["expectile"] == 0.8
    assert {"expectile", "beta", "lr", "polyak", "adv_clip", "batch_source", "value_weight"} <= set(learner_knobs())


@pytest.mark.parametrize("item, message", [
    ("learner.expectle=0.8", r"unknown key 'expectle'; did you mean expectile\?"),
    ("learner.steps=5", "set by the profile field iql_steps"),
    ("learner.cvae_lambda=1", "set by the profile field prior_lambda"),
    ("learner.expectile=1.5", r"expectile: expected a value in \(0, 1\)"),
    ("learner.batch_source=0", "batch_source: expected an integer >= 1"),
    ("learner.expectile", "expected learner.expectile=VALUE"),
    ("prior_lamda=1", r"unknown key 'prior_lamda'; did you mean prior_lambda"),
    ("diffusion.widht=8", r"'diffusion.widht=8'.*did you mean width"),
])
def test_bad_overrides_are_one_error_naming_the_key(item, message):
    with pytest.raises(DmcError, match=message):
        parse_run_overrides([item], "cpu")


def test_a_wrong_learner_key_exits_2_naming_it(capsys):
    rc = main(["run", "--task", "hopper-gravity-m-m", "--algo", "iql", "--profile", "demo",
               "--set", "learner.expectle=0.8"])
    err = capsys.readouterr().err
    assert rc == 2 and "expectle" in err and "expectile" in err and len(err.strip().splitlines()) == 1


def test_a_learner_knob_reaches_the_learner_and_the_record(files, tmp_path, monkeypatch):  # noqa: F811
    import dataclasses

    import dmc.agents.learners as learners
    import dmc.experiments.pipeline as pipeline

    seen = {}
    real_update, real_train = learners.LEARNERS["iql"].update, pipeline.train_offline

    def spy_update(cfg, *a, **kw):
        seen["cfg"] = cfg
        return real_update(cfg, *a, **kw)

    def spy_train(*a, **kw):
        seen["train"] = a[7]  # train_offline(state, update, source, scores, target, domain, treatment, cfg, ...)
        return real_train(*a, **kw)

    monkeypatch.setitem(learners.LEARNERS, "iql", dataclasses.replace(learners.LEARNERS["iql"], update=spy_update))
    monkeypatch.setattr(pipeline, "train_offline", spy_train)
    src, tar = files
    p = get_run_profile("demo", **{**TINY, "iql_steps": 100, "eval_every": 100, "eval_episodes": 1},
                        **parse_run_overrides(["learner.expectile=0.8", "learner.batch_source=32"]))
    rec = run("hopper-gravity-m-m", "iql", p, 0, source=src, target=tar, runs_dir=tmp_path, quiet=True)
    assert seen["cfg"].expectile == 0.8 and seen["cfg"].beta == 3.0  # the rest stay the defaults
    assert seen["train"].batch_source == 32 and seen["train"].batch_target == 128
    assert rec["budgets"]["learner_overrides"] == {"expectile": 0.8, "batch_source": 32}
    # the record stores the learner's whole resolved config, the defaults too
    cfg = rec["learner_config"]
    assert cfg["class"] == "IQLConfig" and cfg["expectile"] == 0.8 and cfg["beta"] == 3.0 and cfg["steps"] == 100
    assert list(cfg["hidden"]) == list(TINY["hidden"]) and cfg["actor_loss"] == "gaussian"
    manifest = json.loads(next(tmp_path.glob("*/run.json")).read_text())
    assert "0.8" in json.dumps(manifest)


def test_a_knob_the_learner_lacks_is_refused_not_ignored():
    import jax

    from dmc.agents.learners import make_learner

    with pytest.raises(DmcError, match="the bosa learner .BOSAConfig. has no field 'expectile'"):
        make_learner("bosa", jax.random.PRNGKey(0), 11, 3, knobs={"expectile": 0.8})
    with pytest.raises(DmcError, match="the iql learner .IQLConfig. has no field 'value_weight'"):
        make_learner("iql", jax.random.PRNGKey(0), 11, 3, knobs={"value_weight": 0.2})


def test_set_reaches_srpos_discriminator_config(random_policy_files, tmp_path):
    from dmc.agents.learners import learner_config
    from dmc.experiments import run

    o = parse_run_overrides(["learner.srpo_coef=0.3", "learner.srpo_ratio=0.25"])
    assert o["learner_overrides"] == {"srpo_coef": 0.3, "srpo_ratio": 0.25}
    with pytest.raises(DmcError, match="srpo_coef"):  # an IQL learner has no discriminator
        learner_config("iql", knobs={"srpo_coef": 0.3})
    with pytest.raises(DmcError, match="srpo_coeff"):
        parse_run_overrides(["learner.srpo_coeff=0.3"])
    p = get_run_profile("demo", **{**TINY, **o})
    rec = run("hopper-gravity-m-m", "srpo", p, seed=0, source=random_policy_files / "source.hdf5",
              target=random_policy_files / "target.hdf5", runs_dir=tmp_path, quiet=True)
    assert rec["learner_config"]["srpo"]["coef"] == 0.3 and rec["learner_config"]["srpo"]["ratio"] == 0.25
    assert rec["learner_config"]["class"] == "IQLConfig"
