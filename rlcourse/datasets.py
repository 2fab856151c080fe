"""Fixed datasets of transitions for batch (offline) RL: collect, save, load, learn from.

Batch RL learns from a buffer gathered once by some *behaviour policy*, with no further
interaction (Fujimoto, Meger & Precup 2019, "Off-Policy Deep Reinforcement Learning without
Exploration", ICML): :func:`collect_dataset` makes one, :func:`run_offline` (the loop of
``rlcourse train ALGO --dataset FILE``) learns from it. Transitions are stored as the replay buffer
stores them (:mod:`rlcourse.common.replay`): ``terminated`` apart from ``truncated`` (a target
bootstraps through a truncation, never through a termination), the real final observation of a
truncated episode as ``next_obs``, and no transition across a reset. The last transition may end
mid-episode (neither flag set); its ``next_obs`` is still real.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "rlcourse-dataset"
FORMAT_VERSION = 1
ARRAYS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")
_FLAGS = ("terminated", "truncated")  # the boolean arrays; the others are float32
MONITOR_SEED_TAG = 4_000_037  # seeds of the monitoring episodes: SeedSequence((tag, seed, row))


class DatasetError(ValueError):
    """A dataset that cannot be made, read or used as asked (the message says why)."""


# --- the dataset ---------------------------------------------------------------------------


@dataclass
class Dataset:
    """Transitions (s, a, r, s′, terminated, truncated) with leading dimension N, and their
    provenance ``metadata`` (a JSON-able dict; see the module docstring)."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ARRAYS:
            setattr(self, name, np.asarray(getattr(self, name), dtype=bool if name in _FLAGS else np.float32))
        if len(self.obs) == 0:
            raise DatasetError("a dataset needs at least one transition")
        lengths = {name: len(getattr(self, name)) for name in ARRAYS}
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"dataset arrays differ in length: {lengths}")
        if self.obs.shape != self.next_obs.shape or self.obs.ndim != 2 or self.actions.ndim != 2:
            raise DatasetError(f"expected obs and next_obs [N, obs_dim] and actions [N, act_dim], got "
                               f"{self.obs.shape}, {self.next_obs.shape} and {self.actions.shape}")
        if self.rewards.ndim != 1 or self.terminated.ndim != 1 or self.truncated.ndim != 1:
            raise DatasetError("expected rewards, terminated and truncated of shape [N]")

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def env_id(self) -> str | None:
        return self.metadata.get("env_id")

    def fingerprint(self) -> str:
        """SHA-256 of the transitions (not the metadata): identifies the data a run learnt from."""
        digest = hashlib.sha256()
        for name in ARRAYS:
            array = np.ascontiguousarray(getattr(self, name))
            digest.update(f"{name}{array.dtype.str}{array.shape}".encode())
            digest.update(array.tobytes())
        return digest.hexdigest()

    def summary(self, path=None) -> dict[str, Any]:
        """What a run's config.json records of the dataset it learnt from."""
        meta = self.metadata
        out = {"transitions": len(self), "sha256": self.fingerprint(), "env_id": self.env_id,
               "behaviour": meta.get("behaviour"), "seed": meta.get("seed"),
               "episodes": meta.get("episodes"), "episode_return_mean": meta.get("episode_return_mean")}
        return out if path is None else {"path": str(Path(path).resolve()), **out}


def _space_description(space) -> dict[str, Any]:
    out = {"type": type(space).__name__, "shape": list(getattr(space, "shape", ()) or ())}
    if hasattr(space, "dtype") and space.dtype is not None:
        out["dtype"] = str(space.dtype)
    if type(space).__name__ == "Box" and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)):
        out["low"] = [float(x) for x in np.ravel(space.low)]
        out["high"] = [float(x) for x in np.ravel(space.high)]
    return out


def save_dataset(dataset: Dataset, path, overwrite: bool = False) -> Path:
    """Write ``dataset`` to ``path`` atomically (it appears complete or not at all; an existing file
    is an error unless ``overwrite``): one ``.npz`` (numpy's zip of arrays, read without pickle, name
    kept as given) of :data:`ARRAYS` (actions in env units) and ``metadata``, the provenance as JSON,
    in the spirit of a run's config.json. ``path.json`` holds a copy to read; the ``.npz`` is complete."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise DatasetError(f"{path} already exists; choose another --out or delete it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:  # a file object: numpy would append ".npz" to a bare name
        np.savez(f, metadata=np.array(json.dumps(dataset.metadata, sort_keys=True)),
                 **{name: getattr(dataset, name) for name in ARRAYS})
    os.replace(tmp, path)
    path.with_name(path.name + ".json").write_text(json.dumps(dataset.metadata, indent=2, sort_keys=True) + "\n")
    return path


def load_dataset(path) -> Dataset:
    """Read a file written by :func:`save_dataset` (or ``rlcourse dataset collect``)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"no dataset file {path}; make one with `rlcourse dataset collect`")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [name for name in (*ARRAYS, "metadata") if name not in data.files]
            if not missing:
                arrays = {name: data[name] for name in ARRAYS}
                metadata = json.loads(str(data["metadata"]))
    except (OSError, ValueError, EOFError) as exc:
        raise DatasetError(f"cannot read the dataset {path}: {exc}") from None
    if missing:
        raise DatasetError(f"{path} is not an rlcourse dataset (missing {', '.join(missing)})")
    if metadata.get("format") != FORMAT or metadata.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{path}: unknown dataset format {metadata.get('format')!r} version "
                           f"{metadata.get('format_version')!r} (expected {FORMAT!r} version {FORMAT_VERSION})")
    return Dataset(**arrays, metadata=metadata)


def check_dataset_matches(dataset: Dataset, env, env_id: str) -> None:
    """A :class:`DatasetError` unless ``dataset`` was collected on ``env_id`` with ``env``'s
    observation shape and action box (shape and bounds)."""
    if dataset.env_id != env_id:
        raise DatasetError(f"the dataset was collected on {dataset.env_id!r}, not {env_id!r}; "
                           f"train on {dataset.env_id!r} or collect a dataset on {env_id!r}")
    obs_shape = tuple(env.observation_space.shape or ())
    if (len(dataset.obs[0]),) != obs_shape:
        raise DatasetError(f"the dataset's observations have shape ({len(dataset.obs[0])},) but {env_id}'s "
                           f"observation space has shape {obs_shape}")
    space = env.action_space
    saved = dataset.metadata.get("action_space", {})
    if type(space).__name__ != "Box" or (dataset.actions.shape[1],) != tuple(space.shape):
        raise DatasetError(f"the dataset's actions have shape ({dataset.actions.shape[1]},) but {env_id}'s "
                           f"action space is {space}")
    if "low" in saved and not (np.allclose(saved["low"], np.ravel(space.low))
                               and np.allclose(saved["high"], np.ravel(space.high))):
        raise DatasetError(f"the dataset's action bounds [{saved['low']}, {saved['high']}] differ from "
                           f"{env_id}'s [{np.ravel(space.low).tolist()}, {np.ravel(space.high).tolist()}]")


# --- collection ------------------------------------------------------------------------------


def _behaviour(policy, env) -> tuple[Callable[[np.ndarray], np.ndarray] | None, dict[str, Any]]:
    """``(greedy policy obs → env action, or None for "random"; its provenance)``."""
    if isinstance(policy, str) and policy == "random":
        return None, {"policy": "random"}
    if callable(policy) and not isinstance(policy, (str, os.PathLike)):
        name = getattr(policy, "__qualname__", None) or type(policy).__name__
        return policy, {"policy": f"callable {name}"}
    from rlcourse.common.runs import RunDirError, load_run
    from rlcourse.registry import TrainError, load_agent

    path = Path(policy)
    if not (path / "config.json").is_file():
        raise DatasetError(f"--policy must be a run directory (with config.json) or 'random', got {str(policy)!r}")
    try:
        config = load_run(path)["config"]
        agent = load_agent(path, env=env)
    except (RunDirError, TrainError) as exc:
        raise DatasetError(f"cannot load the policy of {path}: {exc}") from None
    except ValueError as exc:  # the agent refuses this env's spaces (e.g. a dqn run on a Box env)
        raise DatasetError(f"the policy of {path} ({config.get('algo')} on {config.get('env_id')!r}) cannot act "
                           f"here: {exc}") from None
    except RuntimeError as exc:  # torch: the checkpoint's network shapes do not fit env's spaces
        raise DatasetError(f"the policy of {path} (trained on {config.get('env_id')!r}) does not fit this env's "
                           f"spaces: {str(exc).splitlines()[0]}") from None
    if not hasattr(agent, "scaler"):
        raise DatasetError(f"{path} holds a {config.get('algo')} agent; datasets need a continuous-action agent "
                           "(ddpg, td3, sac, bcq)")
    summary = config.get("summary") or {}
    return agent.greedy, {"policy": "run", "run_dir": str(path.resolve()), "algo": config.get("algo"),
                          "run_env_id": config.get("env_id"), "run_seed": config.get("seed"),
                          "run_total_steps": config.get("total_steps"), "run_finished": bool(config.get("finished")),
                          "run_mean_recent_return": summary.get("mean_recent_return")}


def collect_dataset(policy, env, steps: int, noise: float = 0.0, random_prob: float = 0.0, seed: int = 0,
                    out=None, progress: bool = False) -> Dataset:
    """Step ``env`` (an id or instance with a bounded ``Box`` action space) ``steps`` times with a
    behaviour ``policy`` and return the transitions, also saved to ``out`` (a new ``.npz``) if given.

    ``policy``: a continuous-action agent's run directory (its greedy policy, rebuilt by
    :func:`rlcourse.registry.load_agent`), ``"random"`` (uniform over the action box) or a callable
    obs → env action. ``noise``: σ of the Gaussian noise on each behaviour action, in normalised
    units (a fraction of each dimension's half-range, as every noise scale of the continuous agents),
    clipped to the bounds. ``random_prob``: the probability p of a uniformly random action instead
    (1: the random policy); σ > 0 with p > 0 is the paper's "imperfect demonstrations" mixture. One
    ``seed`` (the env's first reset and the noise) gives one dataset.
    """
    from rlcourse.common.continuous import ActionScaler
    from rlcourse.common.runs import provenance
    from rlcourse.common.session import progress_bar
    from rlcourse.registry import TrainError, make_env

    for name, value, least, kind in (("steps", steps, 1, "a positive"), ("seed", seed, 0, "a non-negative")):
        if isinstance(value, bool) or int(value) != value or value < least:
            raise DatasetError(f"{name} must be {kind} integer, got {value!r}")
    if not (math.isfinite(noise) and noise >= 0):
        raise DatasetError(f"noise (σ) must be a finite number >= 0, got {noise!r}")
    if not 0.0 <= random_prob <= 1.0:
        raise DatasetError(f"random_prob must be in [0, 1], got {random_prob!r}")
    if out is not None and Path(out).exists():
        raise DatasetError(f"{out} already exists; choose another --out or delete it")
    try:
        env, _, env_id = make_env(env)
    except TrainError as exc:
        raise DatasetError(str(exc)) from None
    try:
        try:
            scaler = ActionScaler(env.action_space, "a dataset")
        except ValueError as exc:
            raise DatasetError(f"{str(exc).split('; for discrete')[0]} (datasets are for the continuous-action "
                               "agents: bcq, ddpg, td3)") from None
        greedy, behaviour = _behaviour(policy, env)
        rng = np.random.default_rng(seed)
        obs_dim = int(np.prod(env.observation_space.shape))
        steps = int(steps)
        widths = {"obs": (obs_dim,), "next_obs": (obs_dim,), "actions": (scaler.dim,)}
        arrays = {name: np.zeros((steps, *widths.get(name, ())), bool if name in _FLAGS else np.float32)
                  for name in ARRAYS}
        returns: list[float] = []
        obs, _ = env.reset(seed=int(seed))
        ep_return = 0.0
        bar = progress_bar(steps, 0, progress, f"collect {env_id}")
        for t in range(steps):
            # One draw of each kind per step, whichever is used, so that σ and p change the
            # actions but not the stream of random numbers behind them.
            explore, uniform, gauss = rng.random(), rng.uniform(-1.0, 1.0, scaler.dim), rng.standard_normal(scaler.dim)
            if greedy is None or explore < random_prob:
                normalised = uniform
            else:
                normalised = np.clip(scaler.from_env(greedy(obs)) + noise * gauss, -1.0, 1.0)
            action = scaler.to_env(normalised)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            # In the order of ARRAYS; next_obs is the real final observation on truncation.
            transition = (np.ravel(obs), action, reward, np.ravel(next_obs), terminated, truncated)
            for name, value in zip(ARRAYS, transition, strict=True):
                arrays[name][t] = value
            ep_return += float(reward)
            if terminated or truncated:
                returns.append(ep_return)
                obs, _ = env.reset()
                ep_return = 0.0
            else:
                obs = next_obs
            if (t + 1) % 1000 == 0 or t + 1 == steps:
                bar.update(t + 1 - bar.n)
        bar.close()
    finally:
        env.close()
    metadata = {"format": FORMAT, "format_version": FORMAT_VERSION, "env_id": env_id,
                "observation_space": _space_description(env.observation_space),
                "action_space": _space_description(env.action_space),
                "behaviour": {**behaviour, "noise": float(noise), "random_prob": float(random_prob),
                              "noise_units": "fraction of each action dimension's half-range"},
                "steps": steps, "seed": int(seed), "episodes": len(returns), "episode_returns": returns,
                "episode_return_mean": float(np.mean(returns)) if returns else None, **provenance()}
    dataset = Dataset(**arrays, metadata=metadata)
    if out is not None:
        save_dataset(dataset, out)
    return dataset


# --- learning from a dataset -----------------------------------------------------------------


def monitor_seed(seed: int, row: int) -> int:
    """The reset seed of the monitoring episode of metrics row ``row`` (apart from eval seeds)."""
    return int(np.random.SeedSequence((MONITOR_SEED_TAG, int(seed), int(row))).generate_state(1)[0])


def _monitoring_episode(agent, env, seed: int, row: int) -> tuple[float, int]:
    obs, _ = env.reset(seed=monitor_seed(seed, row))
    total, length, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(agent.monitor_act(obs))
        agent.monitor_reward(reward)
        total += float(reward)
        length += 1
        done = terminated or truncated
    return total, length


def run_offline(agent, env, eval_env, run, total_steps: int, seed: int, eval_every: int, eval_episodes: int,
                checkpoint_every: int, progress: bool = True, desc: str = "train", value_tracker=None,
                value_every: int = 0, log_every: int = 1000) -> dict[str, Any]:
    """Train ``agent`` (holding its dataset: :meth:`load_dataset`) for ``total_steps`` gradient
    updates, logging into ``run``; the env only measures the policy. This replaces
    :func:`rlcourse.common.runner.run_off_policy`, and its run directory differs in two ways: every
    ``step`` column counts updates, and a metrics row (every ``log_every`` updates and after the
    last) is one *monitoring episode* of the greedy policy, not a training episode (a fresh start
    state per row, :func:`monitor_seed`; never learnt from), with the losses averaged since the
    last row, so compare reads the same columns. Resumable exactly. The agent interface is that of
    :class:`rlcourse.common.continuous.ActorCriticAgent` (``gradient_step``, ``monitor_act`` ...).
    """
    from rlcourse.common.session import Session

    with Session(agent, run, eval_env, total_steps, seed, eval_every, eval_episodes, checkpoint_every, progress,
                 desc, unit="update", value_tracker=value_tracker, value_every=value_every,
                 refresh_every=100) as session:
        while session.step < total_steps:
            agent.gradient_step()
            session.step += 1
            if session.step % log_every == 0 or session.step == total_steps:
                session.log_episode(*_monitoring_episode(agent, env, seed, session.episode), **agent.end_episode())
            if session.tick(session.step - 1):
                break
    return session.finish(updates=session.step, offline=True)


def describe(dataset: Dataset, path=None) -> str:
    """A few lines about a dataset, for ``rlcourse dataset info``."""
    meta = dataset.metadata
    b = meta.get("behaviour") or {}
    policy = b.get("run_dir") or b.get("policy")
    if b.get("algo"):
        policy = f"{policy} ({b['algo']}, seed {b.get('run_seed')}, {b.get('run_total_steps')} steps)"
    mean = meta.get("episode_return_mean")
    return "\n".join([
        f"{path if path is not None else 'dataset'}: {len(dataset):,} transitions on {dataset.env_id}",
        f"  behaviour: {policy}; noise σ = {b.get('noise')}, random-action probability {b.get('random_prob')}",
        f"  seed {meta.get('seed')}; {meta.get('episodes')} complete episodes, mean return "
        f"{'—' if mean is None else f'{mean:.2f}'}",
        f"  terminated {int(dataset.terminated.sum())}, truncated {int(dataset.truncated.sum())}; "
        f"sha256 {dataset.fingerprint()[:16]}…; created {meta.get('created')}",
    ])
