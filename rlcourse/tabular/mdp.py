"""Finite MDPs as arrays: validation, conversions, and models of gymnasium toy-text envs.

An MDP is ``(P, R)``:

* ``P`` — transition probabilities, either a dense array of shape (S, A, S) with
  ``P[s, a, s'] = p(s' | s, a)``, or, for large MDPs, a ``scipy.sparse`` matrix of shape
  (S·A, S) whose row ``s·A + a`` is p(· | s, a);
* ``R`` — expected immediate rewards r(s, a), shape (S, A).

Terminal states are absorbing with zero reward, so the value of a terminal state is 0 and
the same formulas serve episodic and continuing tasks.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

# Rows of P must sum to one up to this tolerance (models built from floats).
_ROW_SUM_TOL = 1e-8
# Above this many dense entries (S·A·S), mdp_from_env returns a sparse P.
_DENSE_LIMIT = 4_000_000


def check_gamma(gamma: float) -> float:
    """Validate a discount factor: a real number in [0, 1]."""
    try:
        g = float(gamma)
    except (TypeError, ValueError):
        raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}") from None
    if not 0.0 <= g <= 1.0:  # NaN fails this too
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}; use e.g. gamma=0.9")
    return g


def validate_mdp(P, R, gamma: float | None = None) -> tuple[object, np.ndarray, int, int]:
    """Check an MDP's shapes and probabilities and return ``(P2d, R, S, A)``, with ``P2d`` the (S·A, S) array or
    CSR matrix every solver uses. Raises ``ValueError`` naming the argument and the fix."""
    R = np.asarray(R, dtype=np.float64)
    if R.ndim != 2:
        raise ValueError(f"R must have shape (S, A) (expected reward of each state-action), got {R.shape}")
    n_states, n_actions = R.shape
    if not np.all(np.isfinite(R)):
        raise ValueError("R contains NaN or infinite rewards; every r(s, a) must be finite")

    if sp.issparse(P):
        if P.shape != (n_states * n_actions, n_states):
            raise ValueError(f"sparse P must have shape (S*A, S) = ({n_states * n_actions}, {n_states}) to "
                             f"match R of shape {R.shape}, got {P.shape}; row s*A+a holds p(.|s,a)")
        P2d = sp.csr_matrix(P, dtype=np.float64)
    else:
        P = np.asarray(P, dtype=np.float64)
        if P.shape != (n_states, n_actions, n_states):
            raise ValueError(f"P must have shape (S, A, S) = ({n_states}, {n_actions}, {n_states}) to match R "
                             f"of shape {R.shape}, got {P.shape}; P[s, a, s'] = p(s'|s,a)")
        P2d = P.reshape(n_states * n_actions, n_states)
    rows, cols = (P2d < 0).nonzero()  # works for an array and a sparse matrix alike
    if rows.size:
        s, a = divmod(int(rows[0]), n_actions)
        raise ValueError(f"P has a negative transition probability at P[{s}, {a}, {cols[0]}]; entries must be >= 0")
    row_sums = np.asarray(P2d.sum(axis=1)).ravel()
    bad_rows = np.flatnonzero(np.abs(row_sums - 1.0) > _ROW_SUM_TOL)
    if bad_rows.size:
        s, a = divmod(int(bad_rows[0]), n_actions)
        raise ValueError(f"P[{s}, {a}, :] sums to {row_sums[bad_rows[0]]:.6g}, not 1 ({bad_rows.size} such rows); "
                         "each p(.|s,a) must be a probability distribution (make terminal states absorbing: "
                         "P[s, a, s] = 1)")
    if gamma is not None:
        check_gamma(gamma)
    return P2d, R, n_states, n_actions


def policy_matrix(policy, n_states: int, n_actions: int) -> np.ndarray:
    """A policy as an (S, A) array of action probabilities, from (S,) integer actions
    (deterministic) or (S, A) probabilities."""
    policy = np.asarray(policy)
    if policy.shape == (n_states,):
        if np.any(policy % 1 != 0):
            raise ValueError("a deterministic policy must hold integer actions, shape (S,)")
        policy = policy.astype(np.int64)
        if policy.min(initial=0) < 0 or policy.max(initial=0) >= n_actions:
            raise ValueError(f"policy actions must be in [0, {n_actions}), got {policy.min()}..{policy.max()}")
        return np.eye(n_actions)[policy]
    if policy.shape == (n_states, n_actions):
        probs = policy.astype(np.float64)
        if (probs < 0).any() or np.any(np.abs(probs.sum(axis=1) - 1.0) > _ROW_SUM_TOL):
            raise ValueError("a stochastic policy (S, A) must have non-negative rows that sum to 1")
        return probs
    raise ValueError(f"policy must have shape (S,) of actions or (S, A) of probabilities = ({n_states},) or "
                     f"({n_states}, {n_actions}), got {policy.shape}")


def policy_model(P2d, R: np.ndarray, probs: np.ndarray):
    """The Markov chain a policy induces: ``(P_pi, r_pi)`` with P_pi (S, S), r_pi (S,)."""
    r_pi = (probs * R).sum(axis=1)
    # W[s, s·A + a] = π(a|s): P_π = W @ P2d mixes the rows of P by the policy.
    cols = np.arange(R.size)
    weights = sp.csr_matrix((probs.ravel(), (cols // R.shape[1], cols)), shape=(R.shape[0], R.size))
    return weights @ P2d, r_pi


def absorbing_states(P2d, R: np.ndarray) -> np.ndarray:
    """Boolean (S,): states that every action keeps in place with zero reward (terminals)."""
    rows = np.arange(R.size)  # row s·A + a of P2d is p(.|s, a), so its column s holds p(s|s, a)
    self_prob = np.asarray(P2d[rows, rows // R.shape[1]]).ravel()
    stays = np.isclose(self_prob, 1.0).reshape(R.shape).all(axis=1)
    return stays & (R == 0).all(axis=1)


def reaches_absorbing(P_pi, absorbing: np.ndarray) -> np.ndarray:
    """Boolean (S,): states from which the chain reaches an absorbing state with positive
    probability. With γ = 1, values are finite only where this holds everywhere."""
    # A graph search backwards along the edges s -> s' with p(s'|s) > 0, from every absorbing state.
    reverse = (sp.csr_matrix(P_pi) > 0).T
    return np.isfinite(dijkstra(reverse, indices=np.flatnonzero(absorbing), unweighted=True, min_only=True))


def mdp_from_env(env, sparse: bool | None = None) -> tuple[object, np.ndarray]:
    """The model ``(P, R)`` of a toy-text env (FrozenLake, CliffWalking, Taxi, the rlcourse gridworlds; wrappers
    are looked through), read from ``env.unwrapped.P[s][a] = [(prob, next_state, reward, terminated), ...]``.

    A transition flagged ``terminated`` leads into its next state as usual, and that state is made absorbing with
    zero reward, so V(terminal) = 0: FrozenLake's holes and goal, Taxi's drop-off. (CliffWalking's cliff sends the
    agent back to the start without terminating and is kept as is.)

    ``sparse=True`` returns P as scipy.sparse (S·A, S) instead of dense (S, A, S); by default P is
    sparse only when the dense array would exceed 4 million entries.
    """
    base = getattr(env, "unwrapped", env)
    model = getattr(base, "P", None)
    if model is None or not hasattr(base, "observation_space") or not hasattr(base.observation_space, "n"):
        raise ValueError("mdp_from_env needs a toy-text env with a Discrete observation space and a model "
                         "env.unwrapped.P (FrozenLake, CliffWalking, Taxi, rlcourse gridworlds); got "
                         f"{type(base).__name__}")
    n_states, n_actions = int(base.observation_space.n), int(base.action_space.n)
    if sparse is None:
        sparse = n_states * n_actions * n_states > _DENSE_LIMIT

    transitions = {(s, a): model[s][a] for s in range(n_states) for a in range(n_actions)}
    terminal = {int(s_next) for outcomes in transitions.values() for _, s_next, _, done in outcomes if done}
    rows, cols, vals = [], [], []
    R = np.zeros((n_states, n_actions))
    for (s, a), outcomes in transitions.items():
        if s in terminal:  # made absorbing with zero reward; its outgoing model is unused
            outcomes = [(1.0, s, 0.0, True)]
        for prob, s_next, reward, _ in outcomes:
            rows.append(s * n_actions + a)
            cols.append(int(s_next))
            vals.append(float(prob))
            R[s, a] += float(prob) * float(reward)
    # Duplicate (row, col) entries, several outcomes with the same next state, are summed.
    P = sp.csr_matrix((vals, (rows, cols)), shape=(n_states * n_actions, n_states))
    if not sparse:
        P = P.toarray().reshape(n_states, n_actions, n_states)
    validate_mdp(P, R)
    return P, R
