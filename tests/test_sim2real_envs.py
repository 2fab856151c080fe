"""Sim-to-real support: envs with settable physics, domain randomisation, the "real robot", and
`rlcourse train --randomize` / `rlcourse evaluate --across`."""

import csv
import json
import math
import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from gymnasium.utils.env_checker import check_env

import rlcourse  # noqa: F401  (registers the envs)
from rlcourse.cli import main
from rlcourse.envs import CartPoleRealEnv, CartPoleVariableEnv, DomainRandomization, PendulumVariableEnv, parse_ranges
from rlcourse.envs.real_robot import REAL_CARTPOLE
from rlcourse.evaluate import evaluate_across, parse_grid

PARENTS = {"rlcourse/CartPoleVariable-v0": "CartPole-v1", "rlcourse/PendulumVariable-v0": "Pendulum-v1",
           "rlcourse/CartPoleReal-v0": "CartPole-v1"}


def _checker_warnings(env) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return sorted(str(w.message) for w in caught)


@pytest.mark.parametrize("env_id", PARENTS)
def test_the_envs_pass_the_gymnasium_checker_as_their_parents_do(env_id):
    # CartPole-v1 and Pendulum-v1 draw the checker's warnings about their spaces; nothing more is allowed.
    assert _checker_warnings(gym.make(env_id).unwrapped) == _checker_warnings(gym.make(PARENTS[env_id]).unwrapped)


def test_time_limits_are_those_of_the_gymnasium_tasks():
    assert gym.spec("rlcourse/CartPoleVariable-v0").max_episode_steps == 500
    assert gym.spec("rlcourse/CartPoleReal-v0").max_episode_steps == 500
    assert gym.spec("rlcourse/PendulumVariable-v0").max_episode_steps == 200


def test_the_randomising_env_passes_the_checker_too():
    env = DomainRandomization(CartPoleVariableEnv(), {"masspole": (0.05, 1.0), "length": (0.25, 1.0, "log")})
    _checker_warnings(env)  # it raises for a failed check, reset(seed) determinism included: the draws are seeded


def test_defaults_are_exactly_cartpole_v1():
    ours, theirs = gym.make("rlcourse/CartPoleVariable-v0"), gym.make("CartPole-v1")
    a, _ = ours.reset(seed=3)
    b, _ = theirs.reset(seed=3)
    for action in [1, 1, 0, 1, 0, 0, 1] * 5:
        np.testing.assert_array_equal(a, b)
        a, _, terminated, *_ = ours.step(action)
        b, *_ = theirs.step(action)
        if terminated:
            break


def test_derived_quantities_are_those_of_a_gymnasium_cartpole_with_the_same_parameters():
    params = {"masscart": 2.0, "masspole": 0.5, "length": 0.8, "force_mag": 6.0, "gravity": 9.81}
    reference = CartPoleEnv()  # fresh, set by hand: derived quantities by hand from their definitions
    for name, value in params.items():
        setattr(reference, name, value)
    reference.total_mass = 2.0 + 0.5
    reference.polemass_length = 0.5 * 0.8
    for env in (CartPoleVariableEnv(**params), _set(CartPoleVariableEnv(), params)):
        assert env.total_mass == pytest.approx(2.5) and env.polemass_length == pytest.approx(0.4)
        env.reset(seed=0)
        reference.reset(seed=0)
        for action in (1, 0, 0, 1):
            np.testing.assert_array_equal(env.step(action)[0], reference.step(action)[0])
    env = CartPoleVariableEnv(**params)
    env.set_parameters(masspole=0.2)  # one parameter changed: both derived quantities follow
    assert (env.total_mass, env.polemass_length) == (pytest.approx(2.2), pytest.approx(0.16))


def _set(env, params):
    env.set_parameters(**params)
    return env


def test_one_cartpole_step_with_changed_physics_is_the_euler_update_by_hand():
    mc, mp, half, force, g, tau = 1.7, 0.6, 0.35, 7.0, 9.8, 0.02
    env = CartPoleVariableEnv()
    env.reset(seed=0)
    env.set_parameters(masscart=mc, masspole=mp, length=half, force_mag=force)
    x, x_dot, th, th_dot = 0.1, -0.2, 0.05, 0.3
    env.state = np.array([x, x_dot, th, th_dot])
    obs, *_ = env.step(0)  # push left: F = -7
    total = mc + mp
    temp = (-force + mp * half * th_dot**2 * math.sin(th)) / total
    th_acc = (g * math.sin(th) - math.cos(th) * temp) / (half * (4 / 3 - mp * math.cos(th) ** 2 / total))
    x_acc = temp - mp * half * th_acc * math.cos(th) / total
    expected = [x + tau * x_dot, x_dot + tau * x_acc, th + tau * th_dot, th_dot + tau * th_acc]
    np.testing.assert_allclose(obs, expected, rtol=1e-6)


def test_one_pendulum_step_with_changed_physics_and_a_weaker_motor():
    env = PendulumVariableEnv(m=0.5, l=0.7, g=9.0, max_torque=2.0)
    assert env.action_space.high[0] == pytest.approx(2.0)
    env.reset(seed=0)
    env.set_parameters(max_torque=1.5)  # the motor saturates below the action space's bound
    assert env.action_space.high[0] == pytest.approx(2.0)
    env.state = np.array([0.4, -1.0])
    obs, reward, *_ = env.step(np.array([2.0], dtype=np.float32))
    u, dt = 1.5, 0.05
    th_dot = -1.0 + (3 * 9.0 / (2 * 0.7) * math.sin(0.4) + 3 / (0.5 * 0.7**2) * u) * dt
    th = 0.4 + th_dot * dt
    np.testing.assert_allclose(obs, [math.cos(th), math.sin(th), th_dot], rtol=1e-6)
    assert reward == pytest.approx(-(0.4**2 + 0.1 * 1.0 + 0.001 * u**2))


def test_parameters_are_checked_and_reported_at_reset():
    env = CartPoleVariableEnv()
    with pytest.raises(ValueError, match="unknown physical parameter 'maspole'.*masscart, masspole"):
        env.set_parameters(maspole=0.2)
    with pytest.raises(ValueError, match="length must be a positive"):
        env.set_parameters(masspole=0.3, length=-1)
    assert env.masspole == 0.1  # a refused call changes nothing
    _, info = env.reset(seed=0, options={"parameters": {"masspole": 0.4}})
    assert info["parameters"]["masspole"] == 0.4 and env.polemass_length == pytest.approx(0.2)
    assert set(PendulumVariableEnv().reset(seed=0)[1]["parameters"]) == {"m", "l", "g", "max_torque"}


def _draws(env, seed, n):
    first = env.reset(seed=seed)[1]["parameters"]
    return [first] + [env.reset()[1]["parameters"] for _ in range(n - 1)]


def test_randomisation_draws_at_every_reset_within_range_and_reproducibly():
    ranges = {"masspole": (0.05, 1.0), "force_mag": (5.0, 15.0, "log")}
    env = DomainRandomization(gym.make("rlcourse/CartPoleVariable-v0"), ranges)
    draws = _draws(env, 7, 50)
    masses = [d["masspole"] for d in draws]
    assert len(set(masses)) == 50  # a new draw per reset, not one for the whole run
    assert all(0.05 <= m <= 1.0 for m in masses) and all(5.0 <= d["force_mag"] <= 15.0 for d in draws)
    assert {d["length"] for d in draws} == {0.5}  # not randomised: as constructed
    # the draw is what the physics uses, derived quantities included
    assert env.unwrapped.polemass_length == pytest.approx(draws[-1]["masspole"] * 0.5)
    again = DomainRandomization(gym.make("rlcourse/CartPoleVariable-v0"), ranges)
    assert _draws(again, 7, 50) == draws  # same seed, same sequence
    assert _draws(again, 8, 50) != draws
    # seeding the draws does not change the initial states (their own stream)
    plain = gym.make("rlcourse/CartPoleVariable-v0")
    np.testing.assert_array_equal(env.reset(seed=11)[0], plain.reset(seed=11)[0])


def test_log_uniform_draws_are_uniform_in_log():
    env = DomainRandomization(CartPoleVariableEnv(), {"masspole": "0.01:1.0:log", "length": (0.01, 1.0)})
    draws = _draws(env, 0, 2000)
    log_mass = np.log10([d["masspole"] for d in draws])  # uniform on [-2, 0]
    assert abs(np.mean(log_mass < -1) - 0.5) < 0.05 and abs(np.mean(log_mass) + 1) < 0.05
    lengths = np.array([d["length"] for d in draws])  # uniform: half the draws above 0.505, few below 0.1
    assert abs(np.mean(lengths < 0.1) - 0.09) < 0.03


@pytest.mark.parametrize("ranges, message", [
    ({"maspole": (0.1, 1.0)}, "unknown physical parameter 'maspole'.*randomise some of masscart"),
    ({"masspole": (1.0, 0.1)}, "empty: low 1 > high 0.1; swap them"),
    ({"masspole": (-0.1, 1.0)}, "must lie above 0"),
    ({"masspole": (0.1, 1.0, "loguniform")}, "unknown scale 'loguniform'.*'uniform' or 'log'"),
    ("masspole=0.1-1.0", "malformed range masspole=0.1-1.0: write NAME=LOW:HIGH"),
    ("masspole=a:b", "LOW and HIGH must be numbers"),
    ({}, "no parameter ranges given"),
])
def test_bad_ranges_are_a_value_error_that_names_the_fix(ranges, message):
    with pytest.raises(ValueError, match=message):
        DomainRandomization(CartPoleVariableEnv(), ranges)


def test_randomisation_needs_an_env_with_physics():
    with pytest.raises(ValueError, match="needs an env with physical parameters.*CartPoleEnv has none"):
        DomainRandomization(gym.make("CartPole-v1"), {"masspole": (0.1, 1.0)})


def test_randomize_keyword_is_part_of_the_spec_and_rebuilds_alike():
    env = gym.make("rlcourse/CartPoleVariable-v0", randomize={"masspole": [0.05, 1.0]})
    assert env.spec.kwargs["randomize"] == {"masspole": [0.05, 1.0]}
    copy = gym.make(env.spec)  # how rlcourse makes the evaluation env and the vector copies
    assert _draws(copy, 3, 5) == _draws(env, 3, 5)
    assert parse_ranges("masspole=0.05:1.0, length=0.2:2:log")["length"].as_list() == [0.2, 2.0, "log"]


def test_the_real_robot_hides_its_parameters():
    env = gym.make("rlcourse/CartPoleReal-v0")
    _, info = env.reset(seed=0)
    assert info == {}
    for name in ("masspole", "masscart", "length", "force_mag", "total_mass", "polemass_length", "parameters"):
        assert not hasattr(env.unwrapped, name)
    assert not hasattr(env.unwrapped, "set_parameters")


def test_the_real_robot_applies_each_action_one_step_late():
    left, right = CartPoleRealEnv(), CartPoleRealEnv()
    left.reset(seed=5)
    right.reset(seed=5)
    left.step(0)
    right.step(1)  # commanded differently, applied alike: the first step pushes with no force
    np.testing.assert_array_equal(left.state, right.state)
    left.step(1)
    right.step(1)  # now each applies its first command
    p = REAL_CARTPOLE  # near upright, dẍ/dF = (1 + μ / (4/3 − μ)) / M with μ = m_pole / M (friction aside)
    total, ratio = p.masscart + p.masspole, p.masspole / (p.masscart + p.masspole)
    expected = 2 * p.force_mag * 0.02 * (1 + ratio / (4 / 3 - ratio)) / total
    assert right.state[1] - left.state[1] == pytest.approx(expected, rel=0.02)


def test_the_real_robot_without_its_imperfections_is_the_simulator():
    ideal = replace(REAL_CARTPOLE, cart_friction=0.0, pole_friction=0.0, observation_noise=(0, 0, 0, 0),
                    delay_steps=0)
    robot = CartPoleRealEnv(physics=ideal)
    sim = CartPoleVariableEnv(masscart=ideal.masscart, masspole=ideal.masspole, length=ideal.length,
                              force_mag=ideal.force_mag, gravity=ideal.gravity)
    a, _ = robot.reset(seed=2)
    b, _ = sim.reset(seed=2)
    for action in [1, 0, 0, 1, 1, 0] * 4:
        np.testing.assert_allclose(a, b, atol=1e-6)
        a, *_ = robot.step(action)
        b, *_ = sim.step(action)


def test_the_real_robot_has_friction_and_noise_reproducibly():
    robot = CartPoleRealEnv()
    obs, _ = robot.reset(seed=1)
    assert not np.allclose(obs, robot.state)  # the sensors are noisy
    robot.state = np.array([0.0, 0.5, 0.0, 0.0])  # upright, coasting right, no force (the delay)
    robot.step(1)
    p = REAL_CARTPOLE
    total = p.masscart + p.masspole
    th_acc = p.cart_friction * p.gravity / (p.length * (4 / 3 - p.masspole / total * (1 - p.cart_friction)))
    x_acc = -p.cart_friction * p.gravity - p.masspole * p.length * th_acc / total  # Florian (2007) at θ = θ̇ = 0
    np.testing.assert_allclose(robot.state, [0.01, 0.5 + 0.02 * x_acc, 0.0, 0.02 * th_acc], rtol=1e-9)
    runs = []
    for _ in range(2):
        robot.reset(seed=4)
        runs.append([robot.step(i % 2)[0] for i in range(20)])
    np.testing.assert_array_equal(runs[0], runs[1])


def test_parse_grid_spellings_and_errors():
    grid = parse_grid(["masspole=0.05:1.0:3", "length=0.1:1:3:log", "force_mag=5,10"])
    np.testing.assert_allclose(grid["masspole"], [0.05, 0.525, 1.0])
    np.testing.assert_allclose(grid["length"], [0.1, math.sqrt(0.1), 1.0])
    np.testing.assert_allclose(grid["force_mag"], [5, 10])
    for bad in ("masspole=0.05-1.0", "masspole", "masspole=1:0.1:3", "masspole=0.1:1:x", "masspole=0:1:3:log"):
        with pytest.raises(ValueError, match="grid"):
            parse_grid(bad)


def test_evaluate_across_from_python_with_a_callable_policy():
    def push_towards_the_lean(obs):
        return int(obs[2] + 0.5 * obs[3] > 0)

    result = evaluate_across(push_towards_the_lean, {"length": [0.5, 0.05]}, "CartPole-v1", n_episodes=2)
    assert result.env_id == "rlcourse/CartPoleVariable-v0" and result.nominal["length"] == 0.5
    rows = result.rows()
    assert [r["length"] for r in rows] == [0.5, 0.05] and rows[0]["mean_return"] > rows[1]["mean_return"]
    with pytest.raises(ValueError, match="unknown physical parameter 'mass' of rlcourse/PendulumVariable-v0"):
        evaluate_across(push_towards_the_lean, {"mass": [1.0]}, "Pendulum-v1")
    with pytest.raises(ValueError, match="no physical parameters to vary"):
        evaluate_across(push_towards_the_lean, {"masspole": [1.0]}, "rlcourse/CartPoleReal-v0")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim2real") / "run"
    args = ["train", "dqn", "--env", "rlcourse/CartPoleVariable-v0", "--steps", "200", "--out", str(out),
            "--no-progress", "--set", "learning_starts=50", "--set", "eval_episodes=1",
            "--randomize", "masspole=0.05:1.0", "--set", "randomize=length=0.25:1.0:log"]
    assert main(args) == 0
    return out


def test_train_records_the_randomisation_and_reruns_it_from_the_record(tiny_run, tmp_path, capsys):
    config = json.loads((tiny_run / "config.json").read_text())
    assert config["env_id"] == "rlcourse/CartPoleVariable-v0" and "randomize" not in config["hyperparameters"]
    assert config["env"]["kwargs"]["randomize"] == {"masspole": [0.05, 1.0, "uniform"], "length": [0.25, 1.0, "log"]}
    again = tmp_path / "again"
    assert main(["train", "--config", str(tiny_run / "config.json"), "--out", str(again), "--no-progress"]) == 0
    assert json.loads((again / "config.json").read_text())["env"]["kwargs"] == config["env"]["kwargs"]
    capsys.readouterr()
    assert main(["train", "dqn", "--env", "rlcourse/CartPoleVariable-v0", "--steps", "400", "--out", str(again),
                 "--resume", "--no-progress"]) == 2
    assert "pass the same --randomize" in capsys.readouterr().err


def test_evaluate_across_writes_the_table_and_the_plot(tiny_run, capsys):
    args = ["evaluate", str(tiny_run), "--across", "masspole=0.05:1.0:3", "--episodes", "2", "--no-progress"]
    assert main(args) == 0
    with (tiny_run / "across_masspole.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["masspole", "mean_return", "ci_low", "ci_high", "min_return", "max_return", "episodes"]
    assert [float(r["masspole"]) for r in rows] == pytest.approx([0.05, 0.525, 1.0])
    assert all(float(r["ci_low"]) <= float(r["mean_return"]) <= float(r["ci_high"]) and r["episodes"] == "2"
               for r in rows)
    assert (tiny_run / "across_masspole.png").stat().st_size > 1000
    assert "across_masspole.csv" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--across", "maspole=0.05:1.0:8"], "unknown physical parameter 'maspole' of rlcourse/CartPoleVariable-v0"),
    (["--across", "masspole=0.05-1.0"], "malformed grid 'masspole=0.05-1.0': write NAME=LOW:HIGH:N"),
    (["--across", "masspole=0:1.0:3"], "masspole must be a positive"),
    (["--across", "masspole=0.1:1.0:3", "--video"], "--video shows one env"),
    (["--across", "masspole=0.1:1.0:3", "--env", "rlcourse/CartPoleReal-v0"], "no physical parameters to vary"),
])
def test_evaluate_across_bad_input_is_one_line_and_exit_2(tiny_run, args, message, capsys):
    assert main(["evaluate", str(tiny_run), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "Traceback" not in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("args, message", [
    (["--env", "rlcourse/CartPoleVariable-v0", "--randomize", "maspole=0.1:1"], "unknown physical parameter 'maspole'"),
    (["--env", "rlcourse/CartPoleVariable-v0", "--randomize", "masspole=1:0.1"], "swap them"),
    (["--env", "CartPole-v1", "--randomize", "masspole=0.1:1"], "needs an env with physical parameters"),
])
def test_train_randomize_bad_input_is_one_line_and_exit_2(args, message, tmp_path, capsys):
    assert main(["train", "dqn", "--steps", "10", "--out", str(tmp_path / "run"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "Traceback" not in err and len(err.splitlines()) == 1
