"""The bookkeeping every training loop shares, written once.

A training loop (off-policy, on-policy, offline, IMPALA's learner) keeps only its RL logic
and hands the rest to a :class:`Session`: resuming from the run directory's checkpoint
(agent, random states, counters), the progress bar, Ctrl-C (deferred to the end of the
current step, then a checkpoint), the measurements owed at intervals (evaluations into
eval.csv, value estimates into values.csv, checkpoints), a metrics row per finished episode,
and the final summary::

    with Session(agent, run, eval_env, total_steps, seed, ...) as session:
        while session.step < total_steps:
            before = session.step
            ...  # act, learn; session.step += env steps (or updates) done
            session.log_episode(episode_return, episode_length, **agent.end_episode())
            if session.tick(before, loop_state):
                break  # Ctrl-C: checkpoint saved
    return session.finish()
"""

from __future__ import annotations

import pickle
import signal
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from rlcourse.common.evaluation import evaluate_policy
from rlcourse.common.runs import RunDir
from rlcourse.common.seeding import global_rng_states, restore_global_rng_states


def progress_bar(total: int, initial: int, enabled: bool, desc: str, unit: str = "step"):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, desc=desc, unit=unit, dynamic_ncols=True,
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


def env_snapshot(env) -> bytes | None:
    """The env (or vector env) pickled mid-episode, if that restores it exactly (pure-Python
    envs do). EzPickle envs (MuJoCo) re-create themselves from constructor arguments when
    unpickled, losing the physics state, so for them a resume starts fresh episodes instead."""
    from gymnasium.utils import EzPickle

    if any(isinstance(e.unwrapped, EzPickle) for e in getattr(env, "envs", [env])):
        return None
    try:
        return pickle.dumps(env)
    except Exception:  # noqa: BLE001 - any unpicklable env falls back the same way
        return None


def crossed(before: int, after: int, every: int) -> bool:
    """Whether a count going from ``before`` to ``after`` passed a multiple of ``every``."""
    return after // every > before // every


class Session:
    """One training run's bookkeeping (see the module docstring).

    ``step`` counts what the run's total counts (env steps, gradient updates or frames) and
    ``episode`` the metrics rows; both, the recent returns, the agent and the global random
    states are restored on resume, and the loop's own state comes back as ``resumed`` (None
    for a fresh run). ``refresh_every`` is how often (in ``step``) the progress bar updates.
    """

    def __init__(self, agent, run: RunDir, eval_env, total_steps: int, seed: int, eval_every: int,
                 eval_episodes: int, checkpoint_every: int, progress: bool = True, desc: str = "train",
                 unit: str = "step", value_tracker=None, value_every: int = 0, refresh_every: int = 200) -> None:
        self.agent, self.run, self.eval_env = agent, run, eval_env
        self.total_steps, self.seed, self.unit = int(total_steps), int(seed), unit
        self.eval_every, self.eval_episodes, self.checkpoint_every = eval_every, eval_episodes, checkpoint_every
        self.value_tracker, self.value_every, self.refresh_every = value_tracker, value_every, refresh_every
        self.progress, self.desc = progress, desc
        self.step = self.episode = 0
        self.recent: deque[float] = deque(maxlen=20)
        self.resumed: dict[str, Any] | None = None
        self.interrupted = False
        state = run.resumed_state
        if state is not None:
            agent.load_state_dict(state["agent"])
            restore_global_rng_states(state)
            self.step, self.episode = state["step"], state["episode"]
            self.recent.extend(state["recent"])
            self.resumed = state["loop"]

    def __enter__(self) -> Session:
        self._ctrl_c = {"hit": False}
        try:  # Ctrl-C becomes a flag checked between steps, so a checkpoint is never half a step
            self._previous_handler = signal.signal(signal.SIGINT, lambda *_: self._ctrl_c.__setitem__("hit", True))
        except ValueError:  # not the main thread: leave signals alone
            self._previous_handler = None
        self.bar = progress_bar(self.total_steps, self.step, self.progress, self.desc, self.unit)
        return self

    def __exit__(self, *exc) -> None:
        self.bar.close()
        if self._previous_handler is not None:
            signal.signal(signal.SIGINT, self._previous_handler)

    def log_episode(self, episode_return: float, episode_length: int, **columns) -> None:
        """A metrics row for an episode that ended at ``step``, with the agent's ``columns``."""
        self.episode += 1
        self.recent.append(float(episode_return))
        self.run.metrics.write({"step": self.step, "episode_return": float(episode_return),
                                "episode_length": int(episode_length), "wall_time": self.run.wall_time(),
                                **columns})

    def tick(self, before: int, loop_state: Callable[[], dict] = dict, **shown: str) -> bool:
        """What is owed after ``step`` moved on from ``before``: an evaluation every ``eval_every``, value
        estimates every ``value_every``, a checkpoint (with ``loop_state()``) every ``checkpoint_every``, all
        three after the last step; the progress bar, with ``shown`` beside it. True when the loop must stop
        (Ctrl-C: a checkpoint is saved)."""
        step, last = self.step, self.step >= self.total_steps
        if crossed(before, step, self.eval_every) or last:
            returns = evaluate_policy(self.eval_env, self.agent.greedy, self.eval_episodes, self.seed)
            self.run.eval.write({"step": step, "eval_return": float(returns.mean()), "wall_time": self.run.wall_time()})
        if self.value_tracker is not None and (crossed(before, step, self.value_every) or last):
            values = self.value_tracker.measure(self.agent.greedy, self.agent.q_estimate)
            self.run.values.write({"step": step, **values, "wall_time": self.run.wall_time()})
        if crossed(before, step, self.checkpoint_every) or last:
            self.checkpoint(loop_state())
        if crossed(before, step, self.refresh_every) or last:
            self.bar.update(min(step, self.total_steps) - self.bar.n)
            show_progress(self.bar, self.run, self.recent, **shown)
        if self._ctrl_c["hit"]:
            self.checkpoint(loop_state())
            self.interrupted = True
        return self.interrupted

    def checkpoint(self, loop_state: dict) -> None:
        self.run.save_checkpoint({"step": self.step, "episode": self.episode, "recent": list(self.recent),
                                  "agent": self.agent.state_dict(), **global_rng_states(), "loop": loop_state})

    def finish(self, **extra) -> dict[str, Any]:
        """The summary (into config.json); after Ctrl-C a KeyboardInterrupt that says how to resume."""
        summary = {"steps": self.step, "episodes": self.episode, "interrupted": self.interrupted,
                   "mean_recent_return": float(np.mean(self.recent)) if self.recent else None, **extra}
        if self.interrupted:
            self.run.close()
            raise KeyboardInterrupt(f"interrupted at {self.unit} {self.step}; resume with --resume (checkpoint saved)")
        self.run.finish(summary)
        return summary
