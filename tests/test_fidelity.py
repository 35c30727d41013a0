import json

import pytest

from dmc.benchmark import random_policy, rollout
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
    assert res["target_error"] == pytest.approx(5.3e-4, rel=0.1)
    assert res["source_error"] == pytest.approx(4.1e-3, rel=0.1)


def test_own_rollouts_are_exact_under_their_domain_and_not_under_the_source():
    data = rollout("walker2d-kinematic", random_policy(6), size=300, seed=0)
    res = fidelity(data, "walker2d-kinematic")
    assert res["target_error"] < 1e-5
    assert res["source_error"] > 100 * res["target_error"]
    # Without qpos/qvel the state comes from the observation (x free): still far closer than the source.
    res = fidelity(data.replace(qpos=None, qvel=None), "walker2d-kinematic")
    assert res["target_error"] < 0.5 * res["source_error"]
