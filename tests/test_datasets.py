"""Datasets for offline RL: collection (behaviour policies, noise, episode ends), the file
format and its provenance, the offline buffer, and the `rlcourse dataset` command."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from _envs import Bandit2D

import rlcourse
from rlcourse.cli import main
from rlcourse.common.continuous import ActionScaler
from rlcourse.common.replay import DatasetBuffer
from rlcourse.datasets import (
    ARRAYS,
    Dataset,
    DatasetError,
    collect_dataset,
    load_dataset,
    save_dataset,
)


class Counter(gym.Env):
    """obs = [steps since reset]; terminates when the action exceeds 0.8 (under uniformly random
    actions one step in ten), so with a time limit of 4 both kinds of episode end occur."""

    observation_space = gym.spaces.Box(0.0, 100.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        self.t += 1
        return np.array([float(self.t)], np.float32), 1.0, bool(action[0] > 0.8), False, {}


def counter_env():
    return gym.wrappers.TimeLimit(Counter(), 4)


def test_episode_ends_are_stored_as_the_replay_buffer_stores_them():
    data = collect_dataset("random", counter_env(), 400, seed=3)
    ends = data.terminated | data.truncated
    assert data.terminated.any() and data.truncated.any() and (data.truncated & ~data.terminated).any()
    # truncation at the time limit keeps the real final observation, not the reset one
    assert np.all(data.next_obs[data.truncated] == 4.0)
    assert np.all(data.actions[data.terminated, 0] > 0.8)
    assert np.all(data.next_obs[:, 0] == data.obs[:, 0] + 1)  # s' is always the step's own successor
    # no transition crosses a reset: after an end the next one starts a fresh episode
    assert np.all(data.obs[1:][ends[:-1], 0] == 0.0)
    inside = ~ends[:-1]
    assert np.array_equal(data.next_obs[:-1][inside], data.obs[1:][inside])
    assert data.metadata["episodes"] == int(ends.sum()) == len(data.metadata["episode_returns"])
    lengths = np.diff(np.concatenate([[-1], np.flatnonzero(ends)]))
    assert np.allclose(data.metadata["episode_returns"], lengths)  # reward 1 per step


def test_save_load_round_trip_with_provenance(tmp_path):
    data = collect_dataset("random", "Pendulum-v1", 250, noise=0.3, random_prob=0.25, seed=7)
    path = save_dataset(data, tmp_path / "sub" / "pendulum.npz")
    assert path.name == "pendulum.npz" and path.exists()
    loaded = load_dataset(path)
    for name in ARRAYS:
        assert np.array_equal(getattr(loaded, name), getattr(data, name)), name
        assert getattr(loaded, name).dtype == getattr(data, name).dtype
    assert loaded.obs.dtype == np.float32 and loaded.terminated.dtype == bool
    meta = loaded.metadata
    assert meta == data.metadata == json.loads((tmp_path / "sub" / "pendulum.npz.json").read_text())
    assert meta["env_id"] == "Pendulum-v1" and meta["steps"] == 250 and meta["seed"] == 7
    assert meta["behaviour"]["policy"] == "random"
    assert (meta["behaviour"]["noise"], meta["behaviour"]["random_prob"]) == (0.3, 0.25)
    assert meta["action_space"]["low"] == [-2.0] and meta["observation_space"]["shape"] == [3]
    assert {"torch", "numpy", "gymnasium", "rlcourse", "python"} <= set(meta["versions"])
    assert meta["episodes"] == 1 and meta["episode_returns"][0] < 0  # one 200-step episode and a partial one
    assert loaded.fingerprint() == data.fingerprint()
    with pytest.raises(DatasetError, match="already exists"):
        save_dataset(data, path)


def test_same_seed_same_dataset():
    a = collect_dataset("random", "Pendulum-v1", 300, noise=0.1, seed=2)
    b = collect_dataset("random", "Pendulum-v1", 300, noise=0.1, seed=2)
    c = collect_dataset("random", "Pendulum-v1", 300, noise=0.1, seed=3)
    assert a.fingerprint() == b.fingerprint() != c.fingerprint()


def test_noise_and_random_actions_in_normalised_units():
    env = gym.wrappers.TimeLimit(Bandit2D(), 1)
    scaler = ActionScaler(env.action_space, "test")
    centre = np.array([0.0, 5.0], np.float32)  # normalised (0, 0); bounds [−2, 2] × [0, 10]

    def normalised(data):
        return scaler.from_env(data.actions)

    noisy = normalised(collect_dataset(lambda obs: centre, env, 3000, noise=0.2, seed=0))
    assert np.allclose(noisy.mean(0), 0.0, atol=0.02) and np.allclose(noisy.std(0), 0.2, atol=0.015)
    uniform = normalised(collect_dataset(lambda obs: centre, env, 3000, noise=0.2, random_prob=1.0, seed=0))
    assert np.allclose(uniform.std(0), 1 / np.sqrt(3), atol=0.03) and uniform.min() < -0.98 < 0.98 < uniform.max()
    mixed = normalised(collect_dataset(lambda obs: centre, env, 3000, random_prob=0.3, seed=0))
    assert abs(np.mean(np.all(mixed == 0.0, axis=1)) - 0.7) < 0.03  # the rest: the policy's own action
    clipped = normalised(collect_dataset(lambda obs: np.array([2.0, 10.0], np.float32), env, 500, noise=0.5))
    assert clipped.max() <= 1.0 and np.mean(clipped == 1.0) > 0.4  # noisy actions stay in the box


def test_a_run_directory_as_behaviour_policy(tmp_path):
    from rlcourse.run import load_agent

    run_dir = tmp_path / "td3"
    rlcourse.train("td3", "Pendulum-v1", 250, seed=1, out=run_dir, progress=False,
                   overrides={"hidden": (16, 16), "batch_size": 16, "learning_starts": 100, "eval_every": 250})
    data = collect_dataset(run_dir, "Pendulum-v1", 40, seed=4)
    agent = load_agent(run_dir)
    expected = np.stack([agent.greedy(o) for o in data.obs])
    assert np.allclose(data.actions, expected, atol=1e-6)  # σ = 0, p = 0: the greedy policy exactly
    b = data.metadata["behaviour"]
    assert b["policy"] == "run" and b["algo"] == "td3" and b["run_seed"] == 1 and b["run_total_steps"] == 250
    assert b["run_dir"] == str(run_dir.resolve()) and b["run_finished"] is True
    with pytest.raises(DatasetError, match="does not fit"):
        collect_dataset(run_dir, "MountainCarContinuous-v0", 10)


def test_dataset_buffer_samples_only_the_data_and_checkpoints_no_data():
    data = collect_dataset("random", counter_env(), 50, seed=0)
    scaler = ActionScaler(counter_env().action_space, "test")
    buffer = DatasetBuffer(data, scaler, np.random.default_rng(0))
    assert len(buffer) == 50
    batch = buffer.sample(500)
    rows = {tuple(r) for r in np.concatenate([data.obs, data.actions, data.next_obs], 1)}
    assert {tuple(r) for r in np.concatenate([batch.obs, batch.actions, batch.next_obs], 1)} <= rows
    state = buffer.state_dict()
    assert set(state) == {"offline", "size", "sha256", "rng"}
    again = DatasetBuffer(data, scaler, np.random.default_rng(99))
    again.load_state_dict(state)
    assert np.array_equal(again.sample(8).obs, buffer.sample(8).obs)
    with pytest.raises(RuntimeError, match="dataset only"):
        buffer.add(data.obs[0], data.actions[0], 0.0, data.obs[0], False, False)


def test_bad_files_and_arguments(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="cannot read"):
        load_dataset(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", obs=np.zeros((2, 1)))
    with pytest.raises(DatasetError, match="not an rlcourse dataset"):
        load_dataset(tmp_path / "other.npz")
    with pytest.raises(DatasetError, match="no dataset file"):
        load_dataset(tmp_path / "missing.npz")
    with pytest.raises(DatasetError, match="differ in length"):
        Dataset(np.zeros((2, 1)), np.zeros((3, 1)), np.zeros(2), np.zeros((2, 1)), np.zeros(2), np.zeros(2))
    with pytest.raises(DatasetError, match="continuous-action agents"):
        collect_dataset("random", "CartPole-v1", 10)


# --- the command line ----------------------------------------------------------------------


def test_cli_collect_and_info(tmp_path, capsys):
    out = tmp_path / "d.npz"
    args = ["dataset", "collect", "--policy", "random", "--env", "Pendulum-v1", "--steps", "300", "--noise", "0.2",
            "--random-prob", "0.1", "--seed", "5", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "300 transitions on Pendulum-v1" in printed and "σ = 0.2" in printed
    data = load_dataset(out)
    assert data.metadata["seed"] == 5 and data.metadata["behaviour"]["random_prob"] == 0.1
    assert main(["dataset", "info", str(out)]) == 0
    assert "1 complete episodes" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args, message",
    [
        (["--policy", "random", "--steps", "10"], "missing --env"),
        (["--policy", "no/such/run", "--steps", "10"], "--policy must be a run directory"),
        (["--policy", "no/such/run", "--env", "Pendulum-v1", "--steps", "10"], "--policy must be a run directory"),
        (["--policy", "random", "--env", "Pendulum-v1"], "missing --steps"),
        (["--policy", "random", "--env", "Pendulum-v1", "--steps", "10", "--noise", "-0.1"], "noise (σ) must be"),
        (["--policy", "random", "--env", "Pendulum-v1", "--steps", "10", "--random-prob", "1.5"],
         "random_prob must be in [0, 1]"),
        (["--policy", "random", "--env", "NoSuchEnv-v0", "--steps", "10"], "unknown environment"),
        (["--policy", "random", "--env", "CartPole-v1", "--steps", "10"], "continuous-action agents"),
        (["--policy", "random", "--env", "Pendulum-v1", "--steps", "10", "--out", "EXISTS"], "already exists"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(args, message, tmp_path, capsys):
    existing = tmp_path / "exists.npz"
    existing.write_bytes(b"")
    args = [str(existing) if a == "EXISTS" else a for a in args]
    if "--out" not in args and "missing --steps" not in message:
        args = [*args, "--out", str(tmp_path / "new.npz")]
    assert main(["dataset", "collect", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "new.npz").exists()
