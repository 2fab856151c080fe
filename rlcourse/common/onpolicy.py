"""The training loop shared by on-policy agents (REINFORCE, A2C and PPO).

The loop is visible here once: step N copies of the environment in lock-step
(``gymnasium.vector.SyncVectorEnv``), store what happened in a time-major :class:`Rollout`,
let the agent learn from it when its schedule says so, log finished episodes, evaluate at
intervals, checkpoint. Algorithm modules supply an agent with this interface:

* ``num_envs``: how many sub-environments to run;
* ``act(obs [N, ...]) -> actions [N]`` (sampled) and ``greedy(obs) -> action`` (evaluation);
* ``to_env(actions)``: what the envs receive (the actions themselves, except that PPO clips its
  Gaussian samples to the action box; the rollout keeps the samples);
* ``ready(rollout) -> bool`` — whether to learn now (A2C: every n steps; REINFORCE: after
  whole episodes); after ``update(rollout)`` the loop empties the rollout;
* ``metrics() -> dict`` — algorithm columns for a metrics row (the latest update's losses);
* ``state_dict()`` / ``load_state_dict()`` — everything needed to resume exactly.

Next-step autoreset (gymnasium ≥ 1.0): after a step of sub-env i that returned
``terminated or truncated``, the *next* ``step()`` of sub-env i ignores its action and returns
the reset observation with reward 0 and both flags false. That slot is not a transition: the
rollout stores it with ``valid = False`` and agents mask it out of every loss. It is not
counted as an env step either. At the step that ended the episode, the observation returned
*is* the real final observation, so ``next_obs`` of a truncated step is what to bootstrap
V from (no ``info["final_obs"]`` is involved in this mode).
"""

from __future__ import annotations

import copy
import pickle
from typing import Any

import gymnasium as gym
import numpy as np

from rlcourse.common.runs import RunDir
from rlcourse.common.session import Session, env_snapshot


class Rollout:
    """Time-major storage of transitions from N sub-environments.

    ``arrays()`` gives ``obs`` and ``next_obs`` [T, N, *obs_shape], ``actions`` [T, N, ...],
    ``rewards`` [T, N] (float64), ``terminated``, ``truncated`` and ``valid`` [T, N] (bool).
    Row t holds what every sub-env did at vector step t; ``next_obs[t]`` is the observation the
    step returned (the real next state, also for a terminated or truncated step). Slots with
    ``valid = False`` are next-step-autoreset steps: not transitions; their flags are false.
    """

    FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated", "valid")

    def __init__(self) -> None:
        self._rows: dict[str, list[np.ndarray]] = {name: [] for name in self.FIELDS}
        self.episodes_finished = 0  # episodes that ended (terminated or truncated) inside this rollout

    def add(self, obs, actions, rewards, next_obs, terminated, truncated, valid) -> None:
        valid = np.asarray(valid, dtype=bool)
        row = {
            "obs": obs, "actions": actions, "rewards": np.where(valid, rewards, 0.0), "next_obs": next_obs,
            "terminated": np.asarray(terminated, dtype=bool) & valid,
            "truncated": np.asarray(truncated, dtype=bool) & valid, "valid": valid,
        }
        for name, value in row.items():
            self._rows[name].append(np.array(value, copy=True))
        self.episodes_finished += int((row["terminated"] | row["truncated"]).sum())

    def __len__(self) -> int:
        return len(self._rows["obs"])

    def arrays(self) -> dict[str, np.ndarray]:
        if not len(self):
            raise ValueError("the rollout is empty")
        return {name: np.stack(rows) for name, rows in self._rows.items()}

    def clear(self) -> None:
        for rows in self._rows.values():
            rows.clear()
        self.episodes_finished = 0

    def state_dict(self) -> dict:
        return {**{name: list(rows) for name, rows in self._rows.items()}, "episodes_finished": self.episodes_finished}

    def load_state_dict(self, state: dict) -> None:
        self._rows = {name: list(state[name]) for name in self.FIELDS}
        self.episodes_finished = int(state["episodes_finished"])


class _Given:
    """A picklable env factory that hands out an env built beforehand (lambdas do not pickle)."""

    def __init__(self, env: gym.Env) -> None:
        self.env = env

    def __call__(self) -> gym.Env:
        return self.env


def vectorize(env: gym.Env, num_envs: int) -> gym.vector.SyncVectorEnv:
    """``env`` and ``num_envs − 1`` fresh copies of it as a next-step-autoreset SyncVectorEnv.

    Copies are re-made from ``env.spec`` when it has one, else deep-copied (before any use).
    """
    copies = [env]
    for _ in range(num_envs - 1):
        copies.append(gym.make(env.spec) if env.spec is not None else copy.deepcopy(env))
    return gym.vector.SyncVectorEnv([_Given(e) for e in copies], autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)


def run_on_policy(agent, env, eval_env, run: RunDir, total_steps: int, seed: int, eval_every: int,
                  eval_episodes: int, checkpoint_every: int, progress: bool = True,
                  desc: str = "train") -> dict[str, Any]:
    """Train ``agent`` for ``total_steps`` env steps (transitions summed over the sub-envs),
    logging into ``run``; returns a summary.

    The loop stops after the first vector step that reaches ``total_steps``, so with N
    sub-envs it may take up to N − 1 steps more. An evaluation (a checkpoint) is made each
    time the step count crosses a multiple of ``eval_every`` (``checkpoint_every``), and at the end.
    """
    num_envs = int(getattr(agent, "num_envs", 1))
    rollout = Rollout()
    with Session(agent, run, eval_env, total_steps, seed, eval_every, eval_episodes, checkpoint_every, progress,
                 desc) as session:
        saved = session.resumed
        if saved is not None and saved["envs"] is not None:  # mid-episode, exactly where it stopped
            env.close()
            envs = pickle.loads(saved["envs"])
            obs, resetting = saved["obs"], saved["resetting"]
            ep_return, ep_length = saved["ep_return"], saved["ep_length"]
            rollout.load_state_dict(saved["rollout"])
        else:  # fresh episodes (after an unpicklable env, the partial rollout is dropped with them)
            envs = vectorize(env, num_envs)
            obs, _ = envs.reset(seed=seed if saved is None else seed + 7919 * (session.episode + 1))
            resetting = np.zeros(num_envs, dtype=bool)  # sub-envs whose next step() is an autoreset
            ep_return, ep_length = np.zeros(num_envs), np.zeros(num_envs, dtype=np.int64)

        def loop_state() -> dict:
            return {"envs": env_snapshot(envs), "obs": obs, "resetting": resetting, "ep_return": ep_return,
                    "ep_length": ep_length, "rollout": rollout.state_dict()}

        try:
            while session.step < total_steps:
                actions = agent.act(obs)
                next_obs, rewards, terminated, truncated, _ = envs.step(agent.to_env(actions))
                valid = ~resetting
                rollout.add(obs, actions, rewards, next_obs, terminated, truncated, valid)
                before = session.step
                session.step += int(valid.sum())
                ep_return += np.where(valid, rewards, 0.0)
                ep_length += valid
                if agent.ready(rollout):
                    agent.update(rollout)
                    rollout.clear()
                done = (terminated | truncated) & valid
                for i in np.flatnonzero(done):
                    session.log_episode(ep_return[i], ep_length[i], **agent.metrics())
                    ep_return[i], ep_length[i] = 0.0, 0
                resetting = done
                obs = next_obs
                if session.tick(before, loop_state):
                    break
        finally:
            envs.close()  # closes the given env too
    return session.finish()
