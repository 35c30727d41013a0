import json

import mujoco
import numpy as np
import pytest

from dmc.cli import main
from dmc.domains import DOMAINS, Simulator, get_domain, make_env, normalized_score
from dmc.errors import DmcError

DIMS = {"hopper": (11, 3), "walker2d": (17, 6), "halfcheetah": (17, 6), "ant": (27, 8)}


def joint_range(model, name):
    return model.jnt_range[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]


def joint_qpos(env, name):
    m = env.unwrapped.model
    return env.unwrapped.data.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]]


def test_twelve_domains_with_their_dims():
    assert len(DOMAINS) == 12
    for d in DOMAINS.values():
        env = make_env(d)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (DIMS[d.robot.name][0],) == (d.obs_dim,)
        assert env.action_space.shape == (DIMS[d.robot.name][1],) == (d.action_dim,)
        env.close()


@pytest.mark.parametrize("robot", list(DIMS))
def test_gravity_halved_timestep_kept(robot):
    src = make_env(f"{robot}-source").unwrapped.model
    tgt = make_env(f"{robot}-gravity").unwrapped.model
    np.testing.assert_allclose(src.opt.gravity, [0, 0, -9.81])
    np.testing.assert_allclose(tgt.opt.gravity, [0, 0, -4.905])
    assert tgt.opt.timestep == src.opt.timestep


def test_kinematic_ranges_in_radians():
    m = make_env("hopper-kinematic").unwrapped.model
    np.testing.assert_allclose(joint_range(m, "thigh_joint"), np.deg2rad([-0.150, 0]), rtol=1e-6)
    np.testing.assert_allclose(joint_range(m, "foot_joint"), np.deg2rad([-18, 18]), rtol=1e-6)
    np.testing.assert_allclose(joint_range(m, "leg_joint"), np.deg2rad([-150, 0]), rtol=1e-6)  # untouched
    m = make_env("halfcheetah-kinematic").unwrapped.model
    np.testing.assert_allclose(joint_range(m, "bthigh"), [-0.0052, 0.0105], rtol=1e-6)
    m = make_env("ant-kinematic").unwrapped.model
    for j in ("hip_1", "hip_2"):
        np.testing.assert_allclose(joint_range(m, j), np.deg2rad([-0.3, 0.3]), rtol=1e-6)
    np.testing.assert_allclose(joint_range(m, "hip_3"), np.deg2rad([-30, 30]), rtol=1e-6)
    m = make_env("walker2d-kinematic").unwrapped.model
    np.testing.assert_allclose(joint_range(m, "foot_joint"), np.deg2rad([-0.45, 0.45]), rtol=1e-6)
    np.testing.assert_allclose(joint_range(m, "foot_left_joint"), np.deg2rad([-45, 45]), rtol=1e-6)


def test_walker_uses_v4_era_xml():
    m = make_env("walker2d-source").unwrapped.model
    right = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "foot_geom")
    left = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "foot_left_geom")
    assert m.geom_friction[right][0] == pytest.approx(0.9)
    assert m.geom_friction[left][0] == pytest.approx(1.9)


def _max_abs_joint_angle(domain, joint, steps=300):
    env = make_env(domain)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        worst = max(worst, abs(joint_qpos(env, joint)))
        if term or trunc:
            env.reset()
    return worst


def test_kinematic_limits_are_respected_in_motion():
    # The joints swing ~0.5 rad in the source domain; the target limits them to ~0.01 rad (MuJoCo's
    # limits are soft, HalfCheetah's very soft, so a few hundredths of overshoot remain).
    for domain, joint in [("halfcheetah", "bthigh"), ("ant", "hip_1"), ("hopper", "thigh_joint")]:
        free = _max_abs_joint_angle(f"{domain}-source", joint)
        limited = _max_abs_joint_angle(f"{domain}-kinematic", joint)
        assert free > 0.2 and limited < 0.25 * free, (domain, free, limited)


@pytest.mark.parametrize("shift", ["gravity", "kinematic"])
@pytest.mark.parametrize("robot", list(DIMS))
def test_shift_changes_the_dynamics(robot, shift):
    env = make_env(f"{robot}-source")
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(5):
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
    actions = rng.uniform(-1, 1, (8,) + env.action_space.shape)
    states = []
    for a in actions:
        states.append(obs)
        obs, _, term, _, _ = env.step(a)
        if term:
            break
    states = np.array(states)
    src = Simulator(f"{robot}-source").one_step(states, actions[: len(states)])[0]
    tgt = Simulator(f"{robot}-{shift}").one_step(states, actions[: len(states)])[0]
    assert np.abs(src - tgt).mean() > 1e-4


def test_normalized_score_uses_the_paper_table():
    assert normalized_score("hopper-gravity", 3234.3) == pytest.approx(100.0)
    assert normalized_score("hopper-gravity", -26.336) == pytest.approx(0.0)
    assert normalized_score("walker2d-kinematic", (3257.51 + 10.079) / 2) == pytest.approx(50.0)
    assert normalized_score("halfcheetah-source", 12135.0) == pytest.approx(100.0)
    np.testing.assert_allclose(normalized_score("ant-kinematic", np.array([-325.6, 5122.57])), [0, 100])


def test_unknown_domain_is_a_clear_error():
    with pytest.raises(DmcError, match="unknown domain 'hopper-moon'"):
        get_domain("hopper-moon")


def test_domains_cli_json(capsys):
    assert main(["domains", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 12
    by = {r["name"]: r for r in rows}
    for key in ("name", "robot", "shift", "obs_dim", "action_dim", "edits", "reference"):
        assert key in by["hopper-gravity"]
    assert (by["ant-kinematic"]["obs_dim"], by["ant-kinematic"]["action_dim"]) == (27, 8)
    assert by["walker2d-gravity"]["reference"] == {"random": 10.079, "expert": 5194.713}
    assert any(e.get("joint") == "bthigh" for e in by["halfcheetah-kinematic"]["edits"])
    assert by["hopper-source"]["reference"]["expert"] == 3234.3


def test_every_domain_is_a_gymnasium_id_after_import_dmc():
    import gymnasium as gym

    import dmc  # noqa: F401  (registers the ids)
    from dmc.domains import DOMAINS, make_env
    from dmc.gym_ids import DOMAIN_NAMES, gym_id

    assert DOMAIN_NAMES == tuple(DOMAINS)
    assert gym_id("hopper-gravity") == "dmc/hopper-gravity-v0"
    assert gym_id("hopper-gravity@native") == "dmc/hopper-gravity-native-v0"
    for name in ("dmc/hopper-gravity-v0", "dmc/hopper-gravity-native-v0"):
        env = gym.make(name)
        ref = make_env("hopper-gravity" if "native" not in name else "hopper-gravity@native")
        assert env.spec.max_episode_steps == 1000
        assert env.unwrapped.model.opt.gravity[2] == ref.unwrapped.model.opt.gravity[2] == -4.905
        o1, _ = env.reset(seed=3)
        o2, _ = ref.reset(seed=3)
        np.testing.assert_array_equal(o1, o2)
        a = np.full(env.action_space.shape, 0.3, np.float32)
        np.testing.assert_array_equal(env.step(a)[0], ref.step(a)[0])
