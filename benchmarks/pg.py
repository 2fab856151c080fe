"""Policy gradient on CartPole-v1: A2C, and REINFORCE with a learned baseline.

Target (issue: pg): A2C reaches a mean return ≥ 475 over the last 20 *training* episodes
(the sampled policy) within 300k env steps. Reported for each algorithm: seeds that reach
the threshold, and, over those seeds, the median env steps and wall time to reach it (the
metrics row at which the running mean first crosses 475). Default hyperparameters only.

    python -m benchmarks.pg [--seeds 10] [--jobs 1] [--algos a2c reinforce]
                            [--a2c-steps 300000] [--reinforce-steps 300000]

With ``--jobs 1`` the run is pinned to one core; wall times with more jobs than free cores
are not comparable.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

from benchmarks.common import pin_to_one_core, write_section

ENV = "CartPole-v1"
THRESHOLD = 475.0
WINDOW = 20


def first_crossing(steps: np.ndarray, returns: np.ndarray, threshold: float = THRESHOLD, window: int = WINDOW):
    """Index of the first episode at which the mean of the last ``window`` returns ≥ threshold."""
    for i in range(window - 1, len(returns)):
        if returns[i - window + 1 : i + 1].mean() >= threshold:
            return i
    return None


def one_seed(algo: str, steps: int, seed: int) -> dict:
    import rlcourse

    with tempfile.TemporaryDirectory(prefix=f"bench-{algo}-") as out:
        start = time.perf_counter()
        run = rlcourse.train(algo, ENV, steps, seed=seed, out=out, progress=False)
        elapsed = time.perf_counter() - start
    m = run.metrics
    i = first_crossing(m["step"], m["episode_return"])
    return {
        "algo": algo, "seed": seed, "steps": steps, "run_time": elapsed, "episodes": len(m["step"]),
        "solved": i is not None,
        "steps_to_threshold": int(m["step"][i]) if i is not None else None,
        "time_to_threshold": float(m["wall_time"][i]) if i is not None else None,
        "final_train_mean": float(m["episode_return"][-WINDOW:].mean()),
        "final_eval": float(run.eval["eval_return"][-1]),
    }


def _median(values, fmt: str) -> str:
    values = [v for v in values if v is not None]
    return fmt.format(statistics.median(values)) if values else "–"


def report(results: list[dict], budgets: dict[str, int], note: str, command: str) -> str:
    lines = [
        f"{ENV}, default hyperparameters (`rlcourse.pg`), threshold: mean of the last {WINDOW} training "
        f"episodes ≥ {THRESHOLD:g} (the sampled policy). Steps and times to threshold are medians over the "
        f"seeds that reach it. {note}.",
        "",
        "| algorithm | budget (env steps) | seeds solved | median steps to threshold | median wall time to "
        "threshold | median run time | final eval return (mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    for algo, budget in budgets.items():
        rows = [r for r in results if r["algo"] == algo]
        if not rows:
            continue
        solved = [r for r in rows if r["solved"]]
        lines.append(
            f"| {algo} | {budget:,} | {len(solved)}/{len(rows)} | "
            f"{_median([r['steps_to_threshold'] for r in solved], '{:,.0f}')} | "
            f"{_median([r['time_to_threshold'] for r in solved], '{:.0f} s')} | "
            f"{_median([r['run_time'] for r in rows], '{:.0f} s')} | "
            f"{np.mean([r['final_eval'] for r in rows]):.1f} |"
        )
    lines += ["", "Per seed (steps to threshold, or the last-20 mean at the end of the budget):", ""]
    for algo in budgets:
        rows = sorted((r for r in results if r["algo"] == algo), key=lambda r: r["seed"])
        if rows:
            cells = [f"{r['seed']}: {r['steps_to_threshold']:,}" if r["solved"]
                     else f"{r['seed']}: not solved ({r['final_train_mean']:.0f})" for r in rows]
            lines.append(f"- {algo}: " + "; ".join(cells))
    lines += ["", f"Reproduce: `{command}`."]
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 per algorithm")
    parser.add_argument("--jobs", type=int, default=1, help="parallel processes (1: pinned to one core)")
    parser.add_argument("--algos", nargs="+", default=["a2c", "reinforce"], choices=["a2c", "reinforce"])
    parser.add_argument("--a2c-steps", type=int, default=300_000)
    parser.add_argument("--reinforce-steps", type=int, default=300_000)
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args(argv)
    budgets = {"a2c": args.a2c_steps, "reinforce": args.reinforce_steps}
    budgets = {a: budgets[a] for a in args.algos}
    jobs = [(algo, steps, seed) for algo, steps in budgets.items() for seed in range(args.seeds)]
    if args.jobs == 1:
        note = pin_to_one_core()
        results = []
        for job in jobs:
            results.append(one_seed(*job))
            print(results[-1], flush=True)
    else:
        note = f"{args.jobs} parallel processes, one torch thread each"
        with ProcessPoolExecutor(args.jobs, mp_context=get_context("spawn")) as pool:
            results = []
            for result in pool.map(one_seed, *zip(*jobs, strict=True)):
                results.append(result)
                print(result, flush=True)
    command = (f"python -m benchmarks.pg --seeds {args.seeds} --jobs {args.jobs} --algos {' '.join(args.algos)} "
               f"--a2c-steps {args.a2c_steps} --reinforce-steps {args.reinforce_steps}")
    body = report(results, budgets, note, command)
    if not args.no_write:
        write_section("Policy gradient: A2C and REINFORCE on CartPole-v1", body)
    print(body)


if __name__ == "__main__":
    main()
