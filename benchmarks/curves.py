"""Learning curves of each algorithm at the course's budgets, for docs/algorithms.md.

    python -m benchmarks.curves [--seeds 3] [--jobs 2] [--algos dqn ddqn a2c reinforce td3 sac]

Each algorithm trains with ``rlcourse.train``'s defaults for its env (the tuned settings where
there are some), one run per seed; the figure is the evaluation return (the greedy policy,
every ``eval_every`` steps) with a 95% bootstrap band over seeds. IMPALA and BCQ have their own
figures ("IMPALA: the reward collapse", "BCQ vs offline DDPG on Pendulum-v1").
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import map_jobs, write_section

DOCS = Path(__file__).resolve().parent.parent / "docs"
# algorithm -> (env, env steps, evaluation interval)
BUDGETS = {
    "dqn": ("CartPole-v1", 50_000, 2_500),
    "ddqn": ("CartPole-v1", 50_000, 2_500),
    "reinforce": ("CartPole-v1", 150_000, 7_500),
    "a2c": ("CartPole-v1", 150_000, 7_500),
    "td3": ("Pendulum-v1", 20_000, 1_000),
    "sac": ("Pendulum-v1", 20_000, 1_000),
}


def train_one(algo: str, seed: int, out: str) -> tuple[list, list, float]:
    """(evaluation steps, evaluation returns, wall seconds) of one run."""
    import rlcourse

    env, steps, every = BUDGETS[algo]
    started = time.perf_counter()
    run = rlcourse.train(algo, env, steps, seed=seed, out=Path(out) / f"{algo}-{seed}", progress=False,
                         overrides={"eval_every": every})
    return run.eval["step"].tolist(), run.eval["eval_return"].tolist(), time.perf_counter() - started


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--algos", nargs="+", default=list(BUDGETS), choices=list(BUDGETS))
    args = parser.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rlcourse.plotting import plot_curves
    from rlcourse.stats import bootstrap_ci

    with tempfile.TemporaryDirectory(prefix="rlcourse-curves-") as out:
        jobs = [(algo, seed, out) for algo in args.algos for seed in range(args.seeds)]
        results = dict(zip([job[:2] for job in jobs], map_jobs(train_one, jobs, args.jobs), strict=True))
    rows = []
    for env in dict.fromkeys(BUDGETS[algo][0] for algo in args.algos):
        algos = [algo for algo in args.algos if BUDGETS[algo][0] == env]
        groups = {algo: [(np.array(results[algo, s][0]), np.array(results[algo, s][1])) for s in range(args.seeds)]
                  for algo in algos}
        fig, ax = plt.subplots(figsize=(7, 4))
        plot_curves(groups, ax=ax, show_runs=True, ylabel="evaluation return (greedy policy)")
        ax.set_title(f"{env}, {args.seeds} seeds each: mean and 95% bootstrap band", fontsize=10)
        figure = DOCS / f"curves_{env.split('-')[0].lower()}.png"
        fig.tight_layout()
        fig.savefig(figure, dpi=110)
        plt.close(fig)
        for algo in algos:
            finals = np.array([results[algo, s][1][-1] for s in range(args.seeds)])
            low, high = bootstrap_ci(finals, seed=0)
            wall = np.median([results[algo, s][2] for s in range(args.seeds)])
            rows.append(f"| `{algo}` | {env} | {BUDGETS[algo][1]:,} | {finals.mean():.0f} [{low:.0f}, {high:.0f}] | "
                        f"{', '.join(f'{f:.0f}' for f in finals)} | {wall:.0f} s | ![{env}]({figure.name}) |")
    body = f"""Each algorithm with `rlcourse.train`'s settings for the env (its tuned settings where there
are some), {args.seeds} seeds, the greedy policy evaluated at intervals; final evaluation: the
last one, with a 95% bootstrap CI of the mean over seeds. Runs {args.jobs} at a time.

| algorithm | env | env steps | final evaluation, mean [95% CI] | per seed | median wall per run | curves |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Reproduce: `python -m benchmarks.curves --seeds {args.seeds} --jobs {args.jobs}`."""
    write_section("Learning curves of each algorithm", body)


if __name__ == "__main__":
    main()
