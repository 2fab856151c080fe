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
    if not 0.0 <= g <= 1.0 or np.isnan(g):
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}; use e.g. gamma=0.9")
    return g


def validate_mdp(P, R, gamma: float | None = None) -> tuple[object, np.ndarray, int, int]:
    """Check an MDP's shapes and probabilities and return ``(P2d, R, S, A)``.

    ``P2d`` is ``P`` viewed as a 2-D (S·A, S) array or CSR matrix, which every solver uses.
    Raises ``ValueError`` naming the argument and the fix.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.ndim != 2:
        raise ValueError(f"R must have shape (S, A) (expected reward of each state-action), got {R.shape}")
    n_states, n_actions = R.shape
    if not np.all(np.isfinite(R)):
        raise ValueError("R contains NaN or infinite rewards; every r(s, a) must be finite")

    if sp.issparse(P):
        if P.shape != (n_states * n_actions, n_states):
            raise ValueError(
                f"sparse P must have shape (S*A, S) = ({n_states * n_actions}, {n_states}) to "
                f"match R of shape {R.shape}, got {P.shape}; row s*A+a holds p(.|s,a)"
            )
        P2d = sp.csr_matrix(P, dtype=np.float64)
        if P2d.nnz and P2d.data.min() < 0:
            raise ValueError("P has negative transition probabilities; every entry must be >= 0")
        row_sums = np.asarray(P2d.sum(axis=1)).ravel()
    else:
        P = np.asarray(P, dtype=np.float64)
        if P.shape != (n_states, n_actions, n_states):
            raise ValueError(
                f"P must have shape (S, A, S) = ({n_states}, {n_actions}, {n_states}) to match R "
                f"of shape {R.shape}, got {P.shape}; P[s, a, s'] = p(s'|s,a)"
            )
        if (P < 0).any():
            bad = tuple(int(i) for i in np.argwhere(P < 0)[0])
            raise ValueError(f"P has a negative transition probability at P{list(bad)}; entries must be >= 0")
        P2d = P.reshape(n_states * n_actions, n_states)
        row_sums = P2d.sum(axis=1)
    bad_rows = np.flatnonzero(np.abs(row_sums - 1.0) > _ROW_SUM_TOL)
    if bad_rows.size:
        s, a = divmod(int(bad_rows[0]), n_actions)
        raise ValueError(
            f"P[{s}, {a}, :] sums to {row_sums[bad_rows[0]]:.6g}, not 1 ({bad_rows.size} such rows); "
            "each p(.|s,a) must be a probability distribution (make terminal states absorbing: "
            "P[s, a, s] = 1)"
        )
    if gamma is not None:
        check_gamma(gamma)
    return P2d, R, n_states, n_actions


def policy_matrix(policy, n_states: int, n_actions: int) -> np.ndarray:
    """A policy as an (S, A) array of action probabilities.

    Accepts (S,) integer actions (deterministic) or (S, A) probabilities.
    """
    policy = np.asarray(policy)
    if policy.shape == (n_states,):
        if not np.issubdtype(policy.dtype, np.integer):
            if not np.all(np.equal(np.mod(policy, 1), 0)):
                raise ValueError("a deterministic policy must hold integer actions, shape (S,)")
            policy = policy.astype(np.int64)
        if policy.min(initial=0) < 0 or policy.max(initial=0) >= n_actions:
            raise ValueError(f"policy actions must be in [0, {n_actions}), got {policy.min()}..{policy.max()}")
        probs = np.zeros((n_states, n_actions))
        probs[np.arange(n_states), policy] = 1.0
        return probs
    if policy.shape == (n_states, n_actions):
        probs = policy.astype(np.float64)
        if (probs < 0).any() or np.any(np.abs(probs.sum(axis=1) - 1.0) > _ROW_SUM_TOL):
            raise ValueError("a stochastic policy (S, A) must have non-negative rows that sum to 1")
        return probs
    raise ValueError(
        f"policy must have shape (S,) of actions or (S, A) of probabilities = ({n_states},) or "
        f"({n_states}, {n_actions}), got {policy.shape}"
    )


def policy_model(P2d, R: np.ndarray, probs: np.ndarray):
    """The Markov chain a policy induces: ``(P_pi, r_pi)`` with P_pi (S, S), r_pi (S,)."""
    n_states, n_actions = R.shape
    r_pi = (probs * R).sum(axis=1)
    # W[s, s*A + a] = pi(a|s): P_pi = W @ P2d mixes the rows of P by the policy.
    weights = sp.csr_matrix(
        (probs.ravel(), (np.repeat(np.arange(n_states), n_actions), np.arange(n_states * n_actions))),
        shape=(n_states, n_states * n_actions),
    )
    P_pi = weights @ P2d
    if sp.issparse(P_pi):
        P_pi = sp.csr_matrix(P_pi)
    return P_pi, r_pi


def absorbing_states(P2d, R: np.ndarray) -> np.ndarray:
    """Boolean (S,): states that every action keeps in place with zero reward (terminals)."""
    n_states, n_actions = R.shape
    idx = np.arange(n_states * n_actions)
    self_prob = np.asarray(P2d[idx, np.repeat(np.arange(n_states), n_actions)]).ravel()
    stays = np.isclose(self_prob, 1.0).reshape(n_states, n_actions).all(axis=1)
    return stays & (R == 0).all(axis=1)


def reaches_absorbing(P_pi, absorbing: np.ndarray) -> np.ndarray:
    """Boolean (S,): states from which the chain reaches an absorbing state with positive
    probability. With γ = 1, values are finite only where this holds everywhere."""
    graph = sp.csr_matrix(P_pi) if not sp.issparse(P_pi) else P_pi.tocsr()
    reverse = (graph.T > 0).tocsr()
    reached = absorbing.copy()
    frontier = np.flatnonzero(absorbing)
    while frontier.size:
        preds = reverse[frontier].indices
        new = preds[~reached[preds]]
        reached[new] = True
        frontier = np.unique(new)
    return reached


def mdp_from_env(env, sparse: bool | None = None) -> tuple[object, np.ndarray]:
    """The model ``(P, R)`` of a gymnasium toy-text environment.

    Works for FrozenLake, CliffWalking, Taxi and the rlcourse gridworlds, which expose
    ``env.unwrapped.P[s][a] = [(prob, next_state, reward, terminated), ...]``.

    Transitions flagged ``terminated`` lead into their next state as usual, and that state
    is made absorbing with zero reward, so V(terminal) = 0. (FrozenLake's holes and goal and
    Taxi's drop-off are handled this way. CliffWalking's cliff sends the agent back to the
    start without terminating and is kept as is.)

    Args:
        env: a gymnasium env (wrappers are looked through).
        sparse: return P as scipy.sparse (S·A, S) instead of dense (S, A, S); default: sparse
            only when the dense array would exceed 4 million entries.
    Returns:
        ``(P, R)`` with R the expected reward of each (s, a).
    """
    base = getattr(env, "unwrapped", env)
    model = getattr(base, "P", None)
    if model is None or not hasattr(base, "observation_space") or not hasattr(base.observation_space, "n"):
        raise ValueError(
            f"mdp_from_env needs a toy-text env with a Discrete observation space and a model "
            f"env.unwrapped.P (FrozenLake, CliffWalking, Taxi, rlcourse gridworlds); got {type(base).__name__}"
        )
    n_states, n_actions = int(base.observation_space.n), int(base.action_space.n)
    if sparse is None:
        sparse = n_states * n_actions * n_states > _DENSE_LIMIT

    rows, cols, vals = [], [], []
    R = np.zeros((n_states, n_actions))
    terminal = np.zeros(n_states, dtype=bool)
    for s in range(n_states):
        for a in range(n_actions):
            for prob, s_next, reward, done in model[s][a]:
                rows.append(s * n_actions + a)
                cols.append(int(s_next))
                vals.append(float(prob))
                R[s, a] += float(prob) * float(reward)
                if done:
                    terminal[int(s_next)] = True
    P = sp.csr_matrix((vals, (rows, cols)), shape=(n_states * n_actions, n_states))
    P.sum_duplicates()
    if terminal.any():
        # Make terminal states absorbing with zero reward (their outgoing model is unused).
        keep = ~np.repeat(terminal, n_actions)
        P = sp.diags(keep.astype(float)) @ P
        t_rows = np.flatnonzero(~keep)
        P = P + sp.csr_matrix(
            (np.ones(t_rows.size), (t_rows, t_rows // n_actions)), shape=P.shape
        )
        R[terminal] = 0.0
    P = sp.csr_matrix(P)
    if not sparse:
        P = P.toarray().reshape(n_states, n_actions, n_states)
    validate_mdp(P, R)
    return P, R
