"""The training loop shared by off-policy agents (DQN, DDPG, TD3, SAC).

The loop is visible here once: act, step the env, store, update, log finished episodes,
evaluate at intervals, checkpoint. Algorithm modules supply an agent with this interface:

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
import signal
from collections import deque
from contextlib import contextmanager
from typing import Any

import numpy as np

from rlcourse.common.evaluation import evaluate_policy
from rlcourse.common.runs import RunDir
from rlcourse.common.seeding import global_rng_states, restore_global_rng_states


@contextmanager
def _deferred_interrupt():
    """Turn Ctrl-C into a flag checked between steps, so a checkpoint is never half a step."""
    flag = {"hit": False}
    try:
        previous = signal.signal(signal.SIGINT, lambda *_: flag.__setitem__("hit", True))
    except ValueError:  # not the main thread: leave signals alone
        yield flag
        return
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def _env_state(env) -> bytes | None:
    """The env pickled mid-episode, if that restores it exactly (pure-Python envs do).

    EzPickle envs (MuJoCo) re-create themselves from constructor arguments when unpickled,
    losing the physics state, so for them a resume starts a fresh episode instead.
    """
    from gymnasium.utils import EzPickle

    if isinstance(env.unwrapped, EzPickle):
        return None
    try:
        return pickle.dumps(env)
    except Exception:  # noqa: BLE001 - any unpicklable env falls back the same way
        return None


def progress_bar(total: int, initial: int, enabled: bool, desc: str):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, desc=desc, unit="step", dynamic_ncols=True,
                smoothing=0.05)


def show_progress(bar, run: RunDir, recent, **extra: str) -> None:
    """The numbers beside a progress bar: the mean return of the recent training episodes, the
    latest evaluation of the greedy policy, and ``extra``."""
    shown = {"recent_return": f"{np.mean(recent):.1f}"} if recent else {}
    last = run.eval.last_row
    if last is not None:
        shown["eval_return"] = f"{float(last['eval_return']):.1f}"
    shown.update(extra)
    if shown:
        bar.set_postfix(shown, refresh=False)


def record_measurements(agent, eval_env, run, step: int, total_steps: int, seed: int, eval_every: int,
                        eval_episodes: int, value_tracker=None, value_every: int = 0) -> None:
    """The measurements a training loop owes after ``step`` (env steps online, updates
    offline): the greedy policy's return into eval.csv every ``eval_every`` steps, value
    estimates against Monte-Carlo returns into values.csv every ``value_every``, both after
    the last step."""
    last = step == total_steps
    if step % eval_every == 0 or last:
        returns = evaluate_policy(eval_env, agent.greedy, eval_episodes, seed)
        run.eval.write({"step": step, "eval_return": float(returns.mean()), "wall_time": run.wall_time()})
    if value_tracker is not None and (step % value_every == 0 or last):
        values = value_tracker.measure(agent.greedy, agent.q_estimate)
        run.values.write({"step": step, **values, "wall_time": run.wall_time()})


def run_off_policy(
    agent,
    env,
    eval_env,
    run: RunDir,
    total_steps: int,
    seed: int,
    eval_every: int,
    eval_episodes: int,
    checkpoint_every: int,
    progress: bool = True,
    desc: str = "train",
    value_tracker=None,
    value_every: int = 0,
) -> dict[str, Any]:
    """Train ``agent`` for ``total_steps`` env steps, logging into ``run``; returns a summary.

    With a ``value_tracker`` (:class:`rlcourse.common.values.ValueTracker`), every
    ``value_every`` steps the agent's ``q_estimate`` on the tracker's fixed states and the
    Monte-Carlo return of its greedy policy from them go to ``run.values``.
    """
    recent = deque(maxlen=20)
    state = run.resumed_state
    if state is not None:
        agent.load_state_dict(state["agent"])
        restore_global_rng_states(state)
        step, episode = state["step"], state["episode"]
        recent.extend(state["recent"])
        if state["env"] is not None:
            env = pickle.loads(state["env"])
            obs, ep_return, ep_length = state["obs"], state["ep_return"], state["ep_length"]
        else:
            obs, _ = env.reset(seed=seed + 7919 * (episode + 1))
            ep_return, ep_length = 0.0, 0
            agent.end_episode()
    else:
        step, episode = 0, 0
        obs, _ = env.reset(seed=seed)
        ep_return, ep_length = 0.0, 0

    def checkpoint() -> None:
        run.save_checkpoint({
            "step": step, "episode": episode, "recent": list(recent),
            "agent": agent.state_dict(), **global_rng_states(),
            "env": _env_state(env), "obs": obs, "ep_return": ep_return, "ep_length": ep_length,
        })

    bar = progress_bar(total_steps, step, progress, desc)
    interrupted = False
    with _deferred_interrupt() as interrupt:
        while step < total_steps:
            action = agent.act(obs, step)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            agent.observe(obs, action, reward, next_obs, terminated, truncated)
            step += 1
            ep_return += float(reward)
            ep_length += 1
            agent.update(step)
            if terminated or truncated:
                episode += 1
                recent.append(ep_return)
                run.metrics.write({
                    "step": step, "episode_return": ep_return, "episode_length": ep_length,
                    "wall_time": run.wall_time(), **agent.end_episode(),
                })
                obs, _ = env.reset()
                ep_return, ep_length = 0.0, 0
            else:
                obs = next_obs
            record_measurements(agent, eval_env, run, step, total_steps, seed, eval_every, eval_episodes,
                                value_tracker, value_every)
            if step % checkpoint_every == 0 or step == total_steps:
                checkpoint()
            if bar.n != step and (step % 200 == 0 or step == total_steps):
                bar.update(step - bar.n)
                show_progress(bar, run, recent)
            if interrupt["hit"]:
                checkpoint()
                interrupted = True
                break
    bar.close()
    summary = {
        "steps": step, "episodes": episode, "interrupted": interrupted,
        "mean_recent_return": float(np.mean(recent)) if recent else None,
    }
    if interrupted:
        run.close()
        raise KeyboardInterrupt(f"interrupted at step {step}; resume with --resume (checkpoint saved)")
    run.finish(summary)
    return summary
