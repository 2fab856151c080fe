"""The training loop shared by off-policy agents (DQN, DDPG, TD3, SAC): act, step the env,
store, update, log finished episodes, evaluate at intervals, checkpoint. Algorithm modules
supply an agent with this interface:

* ``act(obs, step) -> action`` (exploratory) and ``greedy(obs) -> action`` (evaluation);
* ``observe(obs, action, reward, next_obs, terminated, truncated)``;
* ``update(step) -> None`` — learn, when its schedule says so;
* ``end_episode() -> dict`` — algorithm columns for the metrics row;
* ``state_dict()`` / ``load_state_dict()`` — everything needed to resume exactly;
* optionally ``q_estimate(obs_batch) -> [n]`` (the critic at (s, π(s))), for value tracking.

A single (non-vector) environment is stepped and reset explicitly, so no transition ever
crosses a reset; a truncated episode stores its real final observation as ``next_obs``.
"""

from __future__ import annotations

import pickle
from typing import Any

from rlcourse.common.runs import RunDir
from rlcourse.common.session import Session, env_snapshot


def run_off_policy(agent, env, eval_env, run: RunDir, total_steps: int, seed: int, eval_every: int,
                   eval_episodes: int, checkpoint_every: int, progress: bool = True, desc: str = "train",
                   value_tracker=None, value_every: int = 0) -> dict[str, Any]:
    """Train ``agent`` for ``total_steps`` env steps, logging into ``run``; returns a summary.

    With a ``value_tracker`` (:class:`rlcourse.common.values.ValueTracker`), every
    ``value_every`` steps the agent's ``q_estimate`` on the tracker's fixed states and the
    Monte-Carlo return of its greedy policy from them go to ``run.values``.
    """
    with Session(agent, run, eval_env, total_steps, seed, eval_every, eval_episodes, checkpoint_every, progress,
                 desc, value_tracker=value_tracker, value_every=value_every) as session:
        saved = session.resumed
        if saved is not None and saved["env"] is not None:  # mid-episode, exactly where it stopped
            env = pickle.loads(saved["env"])
            obs, ep_return, ep_length = saved["obs"], saved["ep_return"], saved["ep_length"]
        else:  # a fresh run, or an env that cannot be pickled: a new episode
            obs, _ = env.reset(seed=seed if saved is None else seed + 7919 * (session.episode + 1))
            ep_return, ep_length = 0.0, 0
            if saved is not None:
                agent.end_episode()  # the cut episode's partial record

        def loop_state() -> dict:
            return {"env": env_snapshot(env), "obs": obs, "ep_return": ep_return, "ep_length": ep_length}

        while session.step < total_steps:
            action = agent.act(obs, session.step)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            agent.observe(obs, action, reward, next_obs, terminated, truncated)
            session.step += 1
            ep_return += float(reward)
            ep_length += 1
            agent.update(session.step)
            if terminated or truncated:
                session.log_episode(ep_return, ep_length, **agent.end_episode())
                obs, _ = env.reset()
                ep_return, ep_length = 0.0, 0
            else:
                obs = next_obs
            if session.tick(session.step - 1, loop_state):
                break
    return session.finish()
