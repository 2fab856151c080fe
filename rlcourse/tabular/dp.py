"""Dynamic programming for finite MDPs (Sutton & Barto 2018, chapter 4).

Symbols follow the book: v_π(s) = Σ_a π(a|s) [r(s,a) + γ Σ_s' p(s'|s,a) v_π(s')] (eq. 4.4,
with r(s, a) the expected reward), and the Bellman optimality backup
v(s) ← max_a [r(s,a) + γ Σ_s' p(s'|s,a) v(s')] (eq. 4.10).

Every function accepts a dense P of shape (S, A, S) or a scipy.sparse P of shape (S·A, S);
see :mod:`rlcourse.tabular.mdp`. Dense and sparse paths share one implementation: P is
viewed as (S·A, S), so a backup is one matrix-vector product.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rlcourse.tabular.mdp import (
    absorbing_states,
    check_gamma,
    policy_matrix,
    policy_model,
    reaches_absorbing,
    validate_mdp,
)

DEFAULT_MAX_SWEEPS = 100_000


def bellman_backup(P, R, gamma: float, V) -> np.ndarray:
    """One-step look-ahead q(s, a) = r(s, a) + γ Σ_s' p(s'|s, a) V(s') for state values V (S,).

    Returns Q of shape (S, A). Value iteration's backup is ``bellman_backup(...).max(axis=1)``.
    """
    P2d, R, n_states, n_actions = validate_mdp(P, R, gamma)
    V = np.asarray(V, dtype=np.float64)
    if V.shape != (n_states,):
        raise ValueError(f"V must have shape (S,) = ({n_states},), got {V.shape}")
    return _backup(P2d, R, float(gamma), V)


def _backup(P2d, R: np.ndarray, gamma: float, V: np.ndarray) -> np.ndarray:
    # Unvalidated inner loop of every solver.
    return R + gamma * np.asarray(P2d @ V).reshape(R.shape)


def greedy_policy(P, R, gamma: float, V) -> np.ndarray:
    """π(s) = argmax_a q(s, a) for q = :func:`bellman_backup` (ties: the lowest action)."""
    return np.argmax(bellman_backup(P, R, gamma, V), axis=1)


def policy_evaluation(P, R, gamma: float, policy, tol: float = 1e-10, method: str = "exact",
                      max_sweeps: int = DEFAULT_MAX_SWEEPS) -> np.ndarray:
    """State values v_π (S,) of a policy.

    Args:
        policy: (S,) actions or (S, A) probabilities π(a|s).
        tol: for the iterative methods, stop when max_s |V_{k+1}(s) − V_k(s)| < tol.
        method: ``"exact"`` solves (I − γ P_π) v = r_π (dense LAPACK or sparse LU);
            ``"iterative"`` applies synchronous sweeps V_{k+1} = r_π + γ P_π V_k;
            ``"inplace"`` sweeps the states in order, using new values as soon as they are
            computed (S&B p. 75; converges in fewer sweeps, one Python step per state).
        max_sweeps: iterative methods raise ``ValueError`` if not converged by then.
    """
    P2d, R, n_states, n_actions = validate_mdp(P, R)
    gamma = check_gamma(gamma)
    probs = policy_matrix(policy, n_states, n_actions)
    if method not in {"exact", "iterative", "inplace"}:
        raise ValueError(f"method must be 'exact', 'iterative' or 'inplace', got {method!r}")
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    return _evaluate(P2d, R, gamma, probs, tol, method, max_sweeps)


def _evaluate(P2d, R, gamma, probs, tol=1e-10, method="exact", max_sweeps=DEFAULT_MAX_SWEEPS) -> np.ndarray:
    """policy_evaluation on validated inputs (P2d of shape (S·A, S), probs (S, A))."""
    P_pi, r_pi = policy_model(P2d, R, probs)
    free = np.ones(R.shape[0], dtype=bool)
    if gamma == 1.0:
        absorbing = absorbing_states(P2d, R)
        ok = reaches_absorbing(P_pi, absorbing)
        if not ok.all():
            raise ValueError(f"policy evaluation with gamma=1 diverges: from {int((~ok).sum())} state(s) the policy "
                             "never reaches a terminal (absorbing, zero-reward) state, so returns are unbounded; "
                             "use gamma < 1 or a policy that terminates")
        # Terminal values are 0 by definition; solving for them would make I − P_π singular.
        free = ~absorbing
    idx = np.flatnonzero(free)
    V = np.zeros(R.shape[0])

    if method == "exact":
        if sp.issparse(P_pi):
            A = sp.identity(idx.size, format="csc") - gamma * P_pi[idx][:, idx].tocsc()
            V[idx] = spla.spsolve(A, r_pi[idx])
        else:
            A = np.eye(idx.size) - gamma * P_pi[np.ix_(idx, idx)]
            V[idx] = np.linalg.solve(A, r_pi[idx])
        return V

    P_rows = sp.csr_matrix(P_pi)  # for the in-place sweep: row s holds p(.|s) under π
    for _ in range(max_sweeps):
        if method == "iterative":  # synchronous: V_{k+1} = r_π + γ P_π V_k
            V_new = r_pi + gamma * np.asarray(P_pi @ V).ravel()
            V_new[~free] = 0.0
            delta = np.max(np.abs(V_new - V))
            V = V_new
        else:  # in place: V(s) is overwritten as soon as it is computed
            delta = 0.0
            for s in idx:
                row = slice(P_rows.indptr[s], P_rows.indptr[s + 1])
                v = r_pi[s] + gamma * float(P_rows.data[row] @ V[P_rows.indices[row]])
                delta = max(delta, abs(v - V[s]))
                V[s] = v
        if delta < tol:
            return V
    raise ValueError(f"policy evaluation did not converge to tol={tol} in max_sweeps={max_sweeps}; "
                     "raise max_sweeps or tol, or use method='exact'")


def value_iteration(P, R, gamma: float, tol: float = 1e-10, max_sweeps: int = DEFAULT_MAX_SWEEPS,
                    V0=None) -> tuple[np.ndarray, np.ndarray]:
    """Value iteration (S&B section 4.4): V_{k+1}(s) = max_a [r(s,a) + γ Σ p(s'|s,a) V_k(s')].

    Synchronous sweeps from ``V0`` (default zeros) until max_s |V_{k+1} − V_k| < ``tol``. With γ < 1 the result
    is within tol·γ/(1−γ) of v*. With γ = 1 the sweeps converge for episodic MDPs in which every policy worth
    following terminates; otherwise ``max_sweeps`` is reached and a ``ValueError`` explains why.

    Returns ``(V, pi)``: V (S,) and the greedy policy pi (S,) of ints with respect to V.
    """
    P2d, R, n_states, n_actions = validate_mdp(P, R)
    gamma = check_gamma(gamma)
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    V = np.zeros(n_states) if V0 is None else np.array(V0, dtype=np.float64)
    if V.shape != (n_states,):
        raise ValueError(f"V0 must have shape (S,) = ({n_states},), got {V.shape}")
    # Action-major copy of the model, rows a·S + s: the max over actions then runs over
    # contiguous (S,) rows, about 30x faster than numpy's max along a short last axis.
    P_am = P2d[np.arange(n_states * n_actions).reshape(n_states, n_actions).T.ravel()]
    R_am = np.ascontiguousarray(R.T)
    for _ in range(max_sweeps):
        Q = np.asarray(P_am @ V).reshape(n_actions, n_states)
        Q *= gamma  # in place: several times faster than gamma * Q + R_am on large models
        Q += R_am
        V_new = Q.max(axis=0)
        delta = np.max(np.abs(V_new - V))
        V = V_new
        if delta < tol:
            return V, np.argmax(_backup(P2d, R, gamma, V), axis=1)
    hint = " (with gamma=1 some policy may never terminate)" if gamma == 1.0 else ""
    raise ValueError(f"value iteration did not converge to tol={tol} in max_sweeps={max_sweeps}{hint}; "
                     "raise max_sweeps or tol, or use gamma < 1")


def policy_iteration(P, R, gamma: float, max_iterations: int = 10_000) -> tuple[np.ndarray, np.ndarray]:
    """Policy iteration (S&B section 4.3): exact evaluation, then greedy improvement, until the policy is stable.

    The first policy is uniformly random (it terminates whenever any policy can, so γ = 1
    works for episodic tasks). Improvement switches an action only when it is better by more
    than a rounding margin, so ties never make the loop cycle.

    Returns ``(V, pi)``: v_π of the final policy and the policy (S,) of ints.
    """
    P2d, R, n_states, n_actions = validate_mdp(P, R)
    gamma = check_gamma(gamma)
    probs = np.full((n_states, n_actions), 1.0 / n_actions)
    pi = None
    for _ in range(max_iterations):
        V = _evaluate(P2d, R, gamma, probs)
        Q = _backup(P2d, R, gamma, V)
        best = np.argmax(Q, axis=1)
        if pi is not None:
            margin = 1e-12 * max(1.0, float(np.max(np.abs(Q))))
            improves = Q[np.arange(n_states), best] > Q[np.arange(n_states), pi] + margin
            if not improves.any():
                return V, pi
            best = np.where(improves, best, pi)
        pi = best
        probs = policy_matrix(pi, n_states, n_actions)
    raise ValueError(f"policy iteration did not stabilise in max_iterations={max_iterations}")
