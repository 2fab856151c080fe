"""Temporal-difference control with tables (Sutton & Barto 2018, chapter 6).

First the single-step functions a lesson asks for (ε-greedy, the Q-learning, Sarsa and Double
Q-learning updates), then seeded training loops over any env with discrete observations and actions.

Update rules, with step size α and discount γ (no bootstrap when s′ is terminal):

* Q-learning (eq. 6.8):   Q(s,a) ← Q(s,a) + α [r + γ max_a′ Q(s′,a′) − Q(s,a)]
* Sarsa (eq. 6.7):        Q(s,a) ← Q(s,a) + α [r + γ Q(s′,a′) − Q(s,a)]
* Double Q (section 6.7): with probability ½,
  Q₁(s,a) ← Q₁(s,a) + α [r + γ Q₂(s′, argmax_a′ Q₁(s′,a′)) − Q₁(s,a)], else the mirror.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from rlcourse.envs.maximization_bias import LEFT, MaximizationBiasEnv
from rlcourse.tabular.mdp import check_gamma


def epsilon_greedy(q_values, epsilon: float, rng: np.random.Generator) -> int:
    """Choose an action, an ``int`` in [0, A), ε-greedily from the (A,) values of the current state.

    With probability ε a uniformly random action, otherwise a greedy one; ties among the
    maximal values are broken uniformly at random (a fixed tie-break would make an agent
    with equal initial estimates always try the same action first).

    Draw order, so that a seed gives one sequence: ``rng.random()`` decides explore vs
    exploit, then one ``rng.integers`` picks the random or tied action.
    """
    q_values = np.asarray(q_values, dtype=np.float64)
    if q_values.ndim != 1 or q_values.size == 0:
        raise ValueError(f"q_values must be a non-empty 1-D array (A,), got shape {q_values.shape}")
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}")
    if rng.random() < epsilon:
        return int(rng.integers(q_values.size))
    best = np.flatnonzero(q_values == q_values.max())
    return int(best[rng.integers(best.size)])


def q_learning_update(Q, s, a, r, s_next, terminated, alpha, gamma) -> float:
    """One Q-learning step on ``Q`` (S, A), in place. Returns the TD error δ."""
    target = r if terminated else r + gamma * np.max(Q[s_next])
    td_error = float(target - Q[s, a])
    Q[s, a] += alpha * td_error
    return td_error


def sarsa_update(Q, s, a, r, s_next, a_next, terminated, alpha, gamma) -> float:
    """One Sarsa step on ``Q`` (S, A) in place, towards ``a_next``, the next action taken. Returns the TD error δ."""
    target = r if terminated else r + gamma * Q[s_next, a_next]
    td_error = float(target - Q[s, a])
    Q[s, a] += alpha * td_error
    return td_error


def double_q_learning_update(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng) -> float:
    """One Double Q-learning step (van Hasselt 2010; S&B section 6.7), in place. Returns the TD error δ.

    With probability ½ (``rng.random() < 0.5``) ``Q1`` is updated towards r + γ Q2(s′, argmax_a′ Q1(s′, a′));
    otherwise ``Q2`` towards r + γ Q1(s′, argmax Q2(s′)). Selecting with one table and evaluating with the
    other removes the upward bias of max_a′ Q(s′, a′). Ties in the argmax go to the lowest action.
    """
    learner, evaluator = (Q1, Q2) if rng.random() < 0.5 else (Q2, Q1)
    target = r if terminated else r + gamma * evaluator[s_next, int(np.argmax(learner[s_next]))]
    td_error = float(target - learner[s, a])
    learner[s, a] += alpha * td_error
    return td_error


# --- training loops --------------------------------------------------------------------


@dataclass
class TDResult:
    """What a tabular TD run returns; the per-episode arrays have shape (n_episodes,).

    Attributes:
        Q: (S, A) final action values (Double Q: the mean of the two tables); actions that
            ``info["action_mask"]`` marked invalid hold −inf.
        episode_returns, episode_lengths, first_actions: each episode's undiscounted sum of
            rewards, number of steps and first action.
        left_from_a: bool, for ``rlcourse/MaximizationBias-v0`` whether the agent went left
            from A; ``None`` for other environments.
        Q1, Q2: the two tables of Double Q-learning (``None`` otherwise).
    """

    Q: np.ndarray
    episode_returns: np.ndarray
    episode_lengths: np.ndarray
    first_actions: np.ndarray
    left_from_a: np.ndarray | None = None
    Q1: np.ndarray | None = None
    Q2: np.ndarray | None = None


def td_control(env, algorithm: str, n_episodes: int, alpha: float = 0.1, gamma: float = 1.0, epsilon: float = 0.1,
               seed: int = 0, q_init: float = 0.0, update: Callable | None = None,
               select_action: Callable = epsilon_greedy) -> TDResult:
    """Train a tabular agent online with ε-greedy behaviour.

    Args:
        env: a gymnasium env or env id with Discrete observation and action spaces.
        algorithm: ``"q_learning"``, ``"sarsa"`` or ``"double_q"``.
        n_episodes: number of episodes (each ends by termination or the env's time limit).
        alpha, gamma, epsilon, q_init: step size, discount, exploration probability, initial value of every Q entry.
        seed: seeds the env's first reset, its action space and the agent's generator.
        update: replaces the update rule (e.g. with a student's implementation); same signature as
            ``q_learning_update``, ``sarsa_update`` or ``double_q_learning_update``.
        select_action: replaces :func:`epsilon_greedy` (same signature).
    """
    defaults = {"q_learning": q_learning_update, "sarsa": sarsa_update, "double_q": double_q_learning_update}
    if algorithm not in defaults:
        raise ValueError(f"algorithm must be one of {sorted(defaults)}, got {algorithm!r}")
    if int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
    if not alpha > 0:
        raise ValueError(f"alpha (step size) must be > 0, got {alpha!r}")
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}")
    gamma = check_gamma(gamma)
    update = update or defaults[algorithm]

    if isinstance(env, str):  # importing rlcourse has registered the rlcourse/ ids
        try:
            env = gym.make(env)
        except gym.error.Error as exc:
            raise ValueError(f"unknown environment id {env!r}: {exc}") from None
    obs_space, action_space = env.observation_space, env.action_space
    if not isinstance(obs_space, gym.spaces.Discrete) or not isinstance(action_space, gym.spaces.Discrete):
        raise ValueError("tabular TD control needs Discrete observation and action spaces, got "
                         f"{type(obs_space).__name__} observations and {type(action_space).__name__} actions; "
                         "use a toy-text env (FrozenLake, CliffWalking, Taxi) or an rlcourse gridworld")
    n_states, n_actions = int(obs_space.n), int(action_space.n)
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    double = algorithm == "double_q"
    tables = [np.full((n_states, n_actions), float(q_init)) for _ in range(2 if double else 1)]
    masked = np.zeros(n_states, dtype=bool)

    def valid_actions(state: int, info: dict) -> np.ndarray | None:
        mask = info.get("action_mask")
        if mask is None:
            return None
        valid = np.flatnonzero(mask)
        if valid.size and not masked[state]:
            # Invalid actions must never win a max, so they get −inf the first time seen.
            for table in tables:
                table[state, np.asarray(mask) == 0] = -np.inf
            masked[state] = True
        return valid

    def act(state: int, info: dict) -> int:
        q = tables[0][state] + tables[1][state] if double else tables[0][state]
        valid = valid_actions(state, info)
        if valid is None:
            return int(select_action(q, epsilon, rng))
        return int(valid[select_action(q[valid], epsilon, rng)])

    returns = np.zeros(n_episodes)
    lengths = np.zeros(n_episodes, dtype=np.int64)
    first_actions = np.zeros(n_episodes, dtype=np.int64)
    coin = (rng,) if double else ()  # Double Q-learning's update also takes the generator, for its coin flip
    for episode in range(n_episodes):
        state, info = env.reset(seed=seed if episode == 0 else None)
        action = first_actions[episode] = act(state, info)
        done = False
        while not done:
            next_state, reward, terminated, truncated, info = env.step(action)
            returns[episode] += reward
            lengths[episode] += 1
            done = terminated or truncated
            if algorithm == "sarsa":
                # The next action is needed for the target; after termination it is unused.
                next_action = act(next_state, info) if not terminated else 0
                update(tables[0], state, action, reward, next_state, next_action, terminated, alpha, gamma)
            else:
                valid_actions(next_state, info)  # mask s′ before it is bootstrapped from
                update(*tables, state, action, reward, next_state, terminated, alpha, gamma, *coin)
                next_action = act(next_state, info) if not done else 0
            state, action = next_state, next_action

    return TDResult(Q=(tables[0] + tables[1]) / 2 if double else tables[0],
                    episode_returns=returns, episode_lengths=lengths, first_actions=first_actions,
                    left_from_a=(first_actions == LEFT) if isinstance(env.unwrapped, MaximizationBiasEnv) else None,
                    Q1=tables[0] if double else None, Q2=tables[1] if double else None)


def q_learning(env, n_episodes: int, **kwargs) -> TDResult:
    """Q-learning with ε-greedy behaviour; see :func:`td_control` for the arguments."""
    return td_control(env, "q_learning", n_episodes, **kwargs)


def sarsa(env, n_episodes: int, **kwargs) -> TDResult:
    """Sarsa with ε-greedy behaviour; see :func:`td_control` for the arguments."""
    return td_control(env, "sarsa", n_episodes, **kwargs)


def double_q_learning(env, n_episodes: int, **kwargs) -> TDResult:
    """Double Q-learning, acting ε-greedily on Q₁ + Q₂; see :func:`td_control`."""
    return td_control(env, "double_q", n_episodes, **kwargs)
