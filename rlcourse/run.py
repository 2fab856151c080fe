"""``rlcourse.train``: one entry point for every algorithm, from Python and the CLI.

Picks the algorithm, builds and checks the environment, seeds everything, creates (or
resumes) the run directory, and returns a :class:`Run` with the logged data.
"""

from __future__ import annotations

import contextvars
import importlib
import json
import tempfile
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from rlcourse.common.runs import RunDir, load_run
from rlcourse.common.seeding import seed_everything, set_torch_threads
from rlcourse.common.values import ValueTracker
from rlcourse.datasets import DatasetError, check_dataset_matches, load_dataset, run_offline
from rlcourse.registry import (  # noqa: F401  (TrainError, load_agent, agent_class: part of this module's API)
    ALGORITHMS,
    OFFLINE,
    TrainError,
    agent_class,
    check_dataset_use,
    config_class,
    load_agent,
    make_env,
    training_loop,
)
from rlcourse.tuned import tuned_settings
from rlcourse.video import record_policy


@dataclass
class Run:
    """A finished (or interrupted) run, read back from its directory ``path``. ``config`` is its
    config.json; ``metrics`` (one entry per finished training episode), ``eval`` (one per evaluation)
    and ``values`` (one per value measurement: ``step``, ``q_estimate``, ``mc_return``; actor-critic
    agents with ``value_every`` > 0, else empty) map each column name to a numpy array."""

    path: Path
    config: dict[str, Any]
    metrics: dict[str, np.ndarray] = field(repr=False)
    eval: dict[str, np.ndarray] = field(repr=False)
    values: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @classmethod
    def load(cls, path) -> Run:
        data = load_run(path)
        return cls(Path(path), data["config"], _columns(data["metrics"]), _columns(data["eval"]),
                   _columns(data["values"]))


def _columns(rows: list[dict[str, str]]) -> dict[str, np.ndarray]:
    out = {}
    for key in rows[0] if rows else []:
        values = [r[key] for r in rows]
        try:
            out[key] = np.array([float(v) if v != "" else np.nan for v in values])
        except ValueError:
            out[key] = np.array(values)
    return out


def make_config(algo: str, overrides=None, env_id: str | None = None):
    """The algorithm's default config, with the tuned settings for ``env_id`` when there are
    some (:mod:`rlcourse.tuned`), then ``overrides`` (``key=value`` strings or a dict)."""
    cls = config_class(algo)  # a TrainError for an unknown algorithm
    fixed = ALGORITHMS[algo].fixed
    config = cls().with_overrides(fixed)
    tuned = tuned_settings(algo, env_id)
    if tuned is not None:
        config = config.with_overrides(tuned[0])
    config = config.with_overrides(overrides)
    if any(getattr(config, k) != v for k, v in fixed.items()):
        raise TrainError(f"{algo} fixes {', '.join(f'{k}={v}' for k, v in fixed.items())}; do not override it")
    return config


# The tuned settings (rlcourse.tuned) that rlcourse.train started the current run from, if any.
_TUNED: contextvars.ContextVar[tuple[dict[str, Any], str] | None] = contextvars.ContextVar("tuned", default=None)

MIN_EVALUATIONS = 5
"""A run evaluates its greedy policy at least this many times, however short it is."""


def eval_interval(config, steps: int) -> int:
    """The run's evaluation interval: the default ``eval_every`` shortened so that a run of
    ``steps`` has MIN_EVALUATIONS points at least; an ``eval_every`` that was set is kept."""
    if config.eval_every != type(config)().eval_every:
        return int(config.eval_every)
    return max(1, min(int(config.eval_every), int(steps) // MIN_EVALUATIONS))


def describe_env(env) -> dict[str, Any]:
    """How a run's env was made, for config.json: its id, and for an env instance passed in, the
    wrappers around it (outermost first) and the keyword arguments of its spec."""
    if isinstance(env, str):
        return {"id": env}
    wrappers = []
    layer = env
    while isinstance(layer, gym.Wrapper):
        wrappers.append(type(layer).__name__)
        layer = layer.env
    spec = env.spec
    return {"id": spec.id if spec is not None else type(env.unwrapped).__name__, "wrappers": wrappers,
            "class": f"{type(env.unwrapped).__module__}.{type(env.unwrapped).__qualname__}",
            "kwargs": dict(spec.kwargs) if spec is not None else {}}


def train_agent(algo, env, steps, seed, out, config, resume, progress, agent_kwargs=None, video: bool = False,
                dataset=None, tensorboard: bool = False) -> Run:
    """Shared body of every ``train()`` (see :func:`train`), with ``algo``'s agent and training loop.

    With ``config.value_every`` > 0 the loop also measures value estimates into values.csv. A ``dataset``
    must match the env (id and spaces) and becomes the agent's buffer; the loop is then
    :func:`rlcourse.datasets.run_offline`, and config.json records the dataset (path, fingerprint,
    behaviour policy) under ``dataset``."""
    check_dataset_use(algo, dataset)
    agent_cls, loop = agent_class(algo), training_loop(algo)
    if isinstance(steps, bool) or int(steps) != steps or steps < 1:
        raise TrainError(f"steps must be a positive integer, got {steps!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise TrainError(f"seed must be a non-negative integer, got {seed!r}")
    data = None
    if dataset is not None:
        try:
            data = load_dataset(dataset)
        except DatasetError as exc:
            raise TrainError(str(exc)) from None
    train_env, eval_env, env_id = make_env(env)
    envs = [train_env, eval_env]  # all closed at the end, whatever happens
    try:
        threads = set_torch_threads(getattr(config, "torch_threads", None))
        seed_everything(seed, train_env)
        try:
            if data is not None:
                check_dataset_matches(data, train_env, env_id)
            agent = agent_cls(train_env.observation_space, train_env.action_space, config, int(steps), int(seed),
                              **(agent_kwargs or {}))
        except ValueError as exc:  # DatasetError is one
            raise TrainError(f"{algo} cannot train on {env_id}: {exc}") from None
        out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix=f"rlcourse-{algo}-"))
        eval_every = eval_interval(config, steps)
        tuned = _TUNED.get()
        run_config = {
            "algo": algo, "env_id": env_id, "env": describe_env(env), "seed": int(seed), "total_steps": int(steps),
            "hyperparameters": config.to_dict(), "torch_threads": threads, "eval_every": eval_every,
        }
        if tuned is not None:  # the tuned settings rlcourse.train started from (a --set may have replaced some)
            run_config["tuned"] = {"settings": {k: list(v) if isinstance(v, tuple) else v for k, v in tuned[0].items()},
                                   "source": tuned[1]}
        if data is not None:
            agent.load_dataset(data)
            run_config["dataset"] = data.summary(dataset)
            loop = partial(run_offline, log_every=int(config.log_every))
        _check_resumed_dataset(out, resume, run_config.get("dataset"))
        value_every = int(getattr(config, "value_every", 0))
        loop_kwargs = {}
        if value_every > 0:
            value_env = make_env(env)[1]
            envs.append(value_env)
            tracker = ValueTracker(value_env, config.value_states, config.gamma, int(seed),
                                   rollouts=config.value_rollouts)
            loop_kwargs = {"value_tracker": tracker, "value_every": value_every}
        extra_logs = {"values": ["q_estimate", "mc_return"]} if loop_kwargs else None
        run = RunDir(out, run_config, agent_cls.METRIC_COLUMNS, resume=resume, extra_logs=extra_logs,
                     check_state=agent.load_state_dict, tensorboard=tensorboard)
        import torch

        # Adam's moments decay into subnormal floats where a ReLU unit is dead; CPUs compute on them many times slower.
        flushing = torch.set_flush_denormal(True)
        try:
            loop(agent, train_env, eval_env, run, int(steps), int(seed), eval_every, config.eval_episodes,
                 config.checkpoint_every, progress=progress, desc=f"{algo} {env_id} seed {seed}", **loop_kwargs)
            if video:
                record_policy(agent.greedy, env_id if isinstance(env, str) else env, out / "video.gif",
                              seed=int(seed))
        finally:
            if flushing:
                torch.set_flush_denormal(False)
            run.close()  # whatever happened: the run directory is free again (closing twice is harmless)
    finally:
        for made in envs:
            made.close()
    return Run.load(out)


def _check_resumed_dataset(out: Path, resume: bool, dataset: dict | None) -> None:
    """A resumed run must learn from the data it started with (or, online, from none)."""
    config_path = out / "config.json"
    if not (resume and config_path.exists()):
        return
    saved = (json.loads(config_path.read_text()).get("dataset") or {}).get("sha256")
    if saved != (dataset or {}).get("sha256"):
        given = "no dataset" if dataset is None else f"the dataset {dataset.get('path')}"
        started = "without a dataset" if saved is None else f"on the dataset with sha256 {saved[:12]}…"
        raise TrainError(f"cannot resume {out}: it started {started}, and {given} differs")


def train(algo: str, env, steps: int, seed: int = 0, out=None, overrides=None, resume: bool = False,
          progress: bool = True, video: bool = False, dataset=None, tensorboard: bool = False,
          tuned: bool = True) -> Run:
    """Train ``algo`` on ``env`` for ``steps`` env steps and return the :class:`Run`.

    Args:
        algo: one of ``rlcourse.run.ALGORITHMS`` (``dqn``, ``ddqn``, ``reinforce``, ``a2c``, ...).
        env: a gymnasium env id or instance with spaces the algorithm supports.
        steps: env steps to train for; with ``dataset``, gradient updates.
        seed: seeds python, numpy, torch and the env; one seed gives identical metrics.
        out: the run directory (default: a new temporary directory).
        overrides: hyperparameters, as ``["key=value", ...]`` or a dict.
        resume: continue the interrupted run in ``out`` from its last checkpoint.
        progress: show a tqdm progress bar (terminal or notebook).
        video: at the end, render one episode of the greedy policy to ``out/video.gif``.
        dataset: a dataset file (:mod:`rlcourse.datasets`, ``rlcourse dataset collect``) to learn from
            *offline*, with no env steps for training (``env`` then only measures the policy):
            required by ``bcq``, accepted by ``ddpg`` and ``td3`` (see :data:`OFFLINE`).
        tensorboard: also write every row of metrics.csv, eval.csv and values.csv as TensorBoard scalars
            into ``out/tensorboard`` (needs the ``tensorboard`` package).
        tuned: start from the settings :mod:`rlcourse.tuned` holds for this algorithm and env
            (``overrides`` still win); config.json records them under ``tuned``.

    The greedy policy is evaluated every ``eval_every`` steps, more often in a short run unless that
    was set (:func:`eval_interval`); config.json records the interval used.
    """
    env_id = env if isinstance(env, str) else getattr(getattr(env, "spec", None), "id", None)
    config = make_config(algo, overrides, env_id if tuned else None)
    applied = tuned_settings(algo, env_id) if tuned else None
    check_dataset_use(algo, dataset)
    module = importlib.import_module(ALGORITHMS[algo].module)
    kwargs = {"dataset": dataset} if dataset is not None else {}  # only the offline algorithms take one
    token = _TUNED.set(applied)  # for train_agent's record in config.json (module.train is in between)
    try:
        return module.train(env, steps, seed=seed, out=out, config=config, resume=resume, progress=progress,
                            video=video, tensorboard=tensorboard, **kwargs)
    finally:
        _TUNED.reset(token)
