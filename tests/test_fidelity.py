import json

import pytest

from dmc.behavior import random_policy, rollout
from dmc.cli import main
from dmc.data import fidelity

FIXTURES = [
    ("hopper_gravity_0.5_medium.hdf5", "hopper-gravity"),
    ("hopper_gravity_0.5_medium_expert.hdf5", "hopper-gravity"),
    ("hopper_gravity_0.5_expert.hdf5", "hopper-gravity"),
    ("halfcheetah_kinematic_medium.hdf5", "halfcheetah-kinematic"),
    ("ant_gravity_0.5_medium_expert.hdf5", "ant-gravity"),
]


@pytest.mark.parametrize("name,domain", FIXTURES)
def test_published_target_data_matches_our_shifted_domain(otdf, name, domain, capsys):
    assert main(["data", "check", str(otdf / name), "--domain", domain, "--sample", "1500", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["n"] == 1500
    assert res["target_error"] < 0.5 * res["source_error"], res


def test_published_hopper_gravity_error_is_what_we_measured(otdf):
    from dmc.data import load

    res = fidelity(load(otdf / "hopper_gravity_0.5_medium.hdf5"), "hopper-gravity", sample=None)
    assert res["n"] == 5000
    assert res["target_error"] < 1e-6  # float32 rounding: the data's own physics (mujoco210)
    assert res["source_error"] == pytest.approx(3.6e-3, rel=0.1)
    native = fidelity(load(otdf / "hopper_gravity_0.5_medium.hdf5"), "hopper-gravity@native", sample=None)
    assert native["target_error"] == pytest.approx(5.4e-4, rel=0.15)  # the installed MuJoCo's physics


@pytest.mark.parametrize("name,domain", [("walker2d_gravity_0.5_medium.hdf5", "walker2d-gravity"),
                                         ("halfcheetah_gravity_0.5_medium.hdf5", "halfcheetah-gravity"),
                                         ("ant_kinematic_medium.hdf5", "ant-kinematic")])
def test_mujoco210_physics_reproduces_the_published_dynamics(otdf, name, domain):
    """The published data came from MuJoCo 2.1.0: with its capsule inertia and contact margins the
    one-step error is float32 rounding; with the installed MuJoCo's it is 1e-3..1e-2 (walker2d and
    halfcheetah gravity were barely closer to their target domain than to the source before)."""
    from dmc.data import load

    data = load(otdf / name)
    legacy = fidelity(data, domain, sample=300)
    native = fidelity(data, f"{domain}@native", sample=300)
    assert legacy["target_error"] < 2e-5 and legacy["ratio"] < 0.01, legacy
    assert native["target_error"] > 100 * legacy["target_error"], native


def test_own_rollouts_are_exact_under_their_domain_and_not_under_the_source():
    data = rollout("walker2d-kinematic", random_policy(6), size=300, seed=0)
    res = fidelity(data, "walker2d-kinematic")
    assert res["target_error"] < 1e-5
    assert res["source_error"] > 100 * res["target_error"]
    # Without qpos/qvel the state comes from the observation (x free): still far closer than the source.
    res = fidelity(data.replace(qpos=None, qvel=None), "walker2d-kinematic")
    assert res["target_error"] < 0.5 * res["source_error"]
