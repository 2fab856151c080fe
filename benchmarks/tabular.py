"""Value iteration on a 256×256 gridworld (65,536 states) to tolerance 1e-6, one core.

Target (issue: foundation): under 1 s. Baseline in the same run: the textbook's loop over
states, actions and successors on the dict-of-lists model that toy-text environments use.

    python -m benchmarks.tabular [--naive-sweeps N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import median_time, pin_to_one_core, write_section

N = 256
GAMMA = 0.99
TOL = 1e-6


def naive_value_iteration(model, n_states, n_actions, gamma, tol, max_sweeps=None):
    """Sutton & Barto's pseudo-code, literally: Python loops, synchronous sweeps."""
    V = [0.0] * n_states
    sweeps = 0
    while True:
        new_V = [0.0] * n_states
        delta = 0.0
        for s in range(n_states):
            best = -float("inf")
            for a in range(n_actions):
                q = 0.0
                for prob, s_next, reward, _ in model[s][a]:
                    q += prob * (reward + gamma * V[s_next])
                if q > best:
                    best = q
            new_V[s] = best
            delta = max(delta, abs(best - V[s]))
        V = new_V
        sweeps += 1
        if delta < tol or (max_sweeps is not None and sweeps >= max_sweeps):
            return np.array(V), sweeps


def count_sweeps(P, R, gamma, tol):
    """Sweeps value iteration needs (same stopping rule), for the report."""
    from rlcourse.tabular.dp import _backup

    V = np.zeros(R.shape[0])
    for k in range(1, 100_000):
        V_new = _backup(P, R, gamma, V).max(axis=1)
        if np.max(np.abs(V_new - V)) < tol:
            return k
        V = V_new
    raise RuntimeError("no convergence")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument(
        "--naive-sweeps", type=int, default=None,
        help="stop the naive baseline after this many sweeps and extrapolate (default: run it to convergence)",
    )
    args = parser.parse_args(argv)
    pinning = pin_to_one_core()

    from rlcourse.envs import GridWorldEnv
    from rlcourse.tabular import value_iteration

    env = GridWorldEnv(N, N, terminal_states=[N * N - 1], step_reward=-1.0)
    P, R = env.transition_matrix(sparse=True)
    t_fast, times, (V, pi) = median_time(lambda: value_iteration(P, R, GAMMA, tol=TOL), args.repeats)
    sweeps = count_sweeps(P, R, GAMMA, TOL)

    model = env.P  # dict-of-lists model, built before timing
    start = time.perf_counter()
    V_naive, naive_sweeps = naive_value_iteration(model, N * N, 4, GAMMA, TOL, args.naive_sweeps)
    t_naive = time.perf_counter() - start
    if naive_sweeps < sweeps:
        per_sweep = t_naive / naive_sweeps
        naive_note = f"{per_sweep * sweeps:.1f} s (extrapolated from {naive_sweeps} sweeps)"
        t_naive_full = per_sweep * sweeps
    else:
        assert np.allclose(V_naive, V, atol=1e-9), "naive and vectorised value iteration disagree"
        naive_note = f"{t_naive:.1f} s (ran to convergence, same values to 1e-9)"
        t_naive_full = t_naive

    verdict = "meets" if t_fast < 1.0 else "MISSES"
    fast_cell = f"{t_fast * 1000:.0f} ms (median of {args.repeats}; min {min(times) * 1000:.0f} ms)"
    body = f"""
Value iteration, {N}×{N} deterministic gridworld ({N * N:,} states, 4 actions, −1 per step,
terminal corner), γ = {GAMMA}, stop when max |V_k+1 − V_k| < {TOL:g}: {sweeps} sweeps. {pinning}.

| implementation | time | ratio |
|---|---|---|
| `rlcourse.tabular.value_iteration` (scipy.sparse, action-major rows) | {fast_cell} | 1× |
| textbook Python loops over the toy-text model (`env.P`) | {naive_note} | {t_naive_full / t_fast:.0f}× slower |

Target: under 1 s on one core: **{verdict}**. Reproduce: `python -m benchmarks.tabular`.
"""
    write_section("Tabular: value iteration on 65,536 states", body)
    print(body)


if __name__ == "__main__":
    main()
