"""Every algorithm of rlcourse, one entry each, and the lookups built on it: its config and
agent classes, its training loop, whether it learns from a dataset; environments from ids;
trained agents back from their run directories.

Classes are named as strings and imported on first use: importing torch takes seconds, and
``rlcourse --help`` or the run-directory readers do not need it.
"""

from __future__ import annotations

import copy
import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

OFF_POLICY = "rlcourse.common.runner:run_off_policy"
ON_POLICY = "rlcourse.common.onpolicy:run_on_policy"


class TrainError(ValueError):
    """Bad input to train(): unknown algorithm or env, wrong spaces, bad hyperparameters."""


@dataclass(frozen=True)
class Algorithm:
    """``module`` holds the config class ``config``, the agent class ``agent`` and ``train()``;
    ``loop`` ("module:function") is its online training loop; ``fixed`` are config values that
    this name implies (``ddqn`` is DQN with ``double=True``); ``offline``: whether it learns from a
    fixed dataset ("never", "also" or "only")."""

    module: str
    config: str
    agent: str
    loop: str = OFF_POLICY
    fixed: dict[str, Any] = field(default_factory=dict)
    offline: str = "never"


ALGORITHMS: dict[str, Algorithm] = {
    "dqn": Algorithm("rlcourse.dqn", "DQNConfig", "DQNAgent", fixed={"double": False}),
    "ddqn": Algorithm("rlcourse.dqn", "DQNConfig", "DQNAgent", fixed={"double": True}),
    "reinforce": Algorithm("rlcourse.pg", "REINFORCEConfig", "REINFORCEAgent", ON_POLICY),
    "a2c": Algorithm("rlcourse.pg", "A2CConfig", "A2CAgent", ON_POLICY),
    "ppo": Algorithm("rlcourse.ppo", "PPOConfig", "PPOAgent", ON_POLICY),
    "ddpg": Algorithm("rlcourse.ddpg", "DDPGConfig", "DDPGAgent", offline="also"),
    "td3": Algorithm("rlcourse.td3", "TD3Config", "TD3Agent", offline="also"),
    "sac": Algorithm("rlcourse.sac", "SACConfig", "SACAgent"),
    "impala": Algorithm("rlcourse.impala", "IMPALAConfig", "IMPALALearner", "rlcourse.impala:run_impala"),
    "bcq": Algorithm("rlcourse.bcq", "BCQConfig", "BCQAgent", offline="only"),
}

OFFLINE = tuple(name for name, entry in ALGORITHMS.items() if entry.offline != "never")
"""The algorithms that learn from a fixed dataset (``train(..., dataset=PATH)``)."""


def algorithm(algo: str) -> Algorithm:
    if algo not in ALGORITHMS:
        raise TrainError(f"unknown algorithm {algo!r}; choose one of: {', '.join(ALGORITHMS)}")
    return ALGORITHMS[algo]


def check_dataset_use(algo: str, dataset) -> None:
    """A TrainError unless ``algo`` can learn as asked: from ``dataset``, or online (None)."""
    offline = algorithm(algo).offline
    if dataset is not None and offline == "never":
        raise TrainError(f"{algo} does not learn from a dataset; offline training (--dataset) is available for "
                         f"{', '.join(OFFLINE)}")
    if dataset is None and offline == "only":
        raise TrainError(f"{algo} learns from a fixed dataset only: pass --dataset FILE (dataset=PATH in Python); "
                         "make one with `rlcourse dataset collect`")


def _load(module: str, name: str):
    return getattr(importlib.import_module(module), name)


def config_class(algo: str):
    entry = algorithm(algo)
    return _load(entry.module, entry.config)


def agent_class(algo: str):
    entry = algorithm(algo)
    return _load(entry.module, entry.agent)


def training_loop(algo: str):
    return _load(*algorithm(algo).loop.split(":"))


def make_env(env) -> tuple[gym.Env, gym.Env, str]:
    """``(train_env, eval_env, env_id)`` from an id or an instance."""
    import rlcourse.envs  # noqa: F401  (registers the rlcourse/ ids)

    if isinstance(env, str):
        try:
            return gym.make(env), gym.make(env), env
        except gym.error.Error as exc:
            raise TrainError(f"unknown environment {env!r}: {exc}") from None
    if not isinstance(env, gym.Env):
        raise TrainError(f"env must be a gymnasium env id or gymnasium.Env, got {type(env).__name__}")
    env_id = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    eval_env = gym.make(env.spec) if env.spec is not None else copy.deepcopy(env)
    return env, eval_env, env_id


def load_agent(path, env=None):
    """The agent of a run directory, rebuilt from config.json and its last checkpoint.

    Use it to evaluate, inspect or render a trained policy (``agent.greedy(obs)``).
    ``env`` (id or instance) supplies the spaces; default: the run's ``env_id``.
    """
    import torch

    from rlcourse.common.runs import RunDir, load_run

    path = Path(path)
    config = load_run(path)["config"]
    algo = config["algo"]
    checkpoint = path / RunDir.CHECKPOINT
    if not checkpoint.exists():
        raise TrainError(f"{path} has no checkpoint to load an agent from")
    hyperparameters = config_class(algo).from_dict(config["hyperparameters"])
    made = make_env(env if env is not None else config["env_id"])[0]
    agent = agent_class(algo)(made.observation_space, made.action_space, hyperparameters,
                              int(config["total_steps"]), int(config["seed"]))
    agent.load_state_dict(torch.load(checkpoint, weights_only=False)["agent"])
    return agent
