"""Henderson et al.'s seed story, measured: one algorithm, ten seeds, split five against five.

Every run is the same algorithm with the same hyperparameters, so any "difference" between two
groups of seeds is noise. For each of the 126 distinct ways to split the ten seeds into two
groups of five, this counts how often three ways of comparing the groups call the split a
difference:

* naive: the better group's mean score is more than 10% above the other's (the kind of gap
  papers report as an improvement);
* Welch's t-test, two-sided, p < 0.05 (:func:`rlcourse.stats.welch_ttest`);
* a 95% bootstrap CI of the difference of means that excludes 0
  (:func:`rlcourse.stats.bootstrap_diff_ci`).

It then asks how many seeds per group a Welch test needs to detect a real 10% improvement
with 80% power, given the spread the ten seeds show (:func:`rlcourse.stats.seeds_needed`).

    python -m benchmarks.seed_study [--algo dqn] [--steps 30000] [--jobs 2]

Figures: docs/seed_study.png; numbers: docs/benchmarks.md. Runs are kept (and reused) in
benchmarks/_out/seed_study/.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from benchmarks.common import write_section

ROOT = Path(__file__).resolve().parent.parent
N_SEEDS = 10
NAIVE_GAP = 0.10


def split_verdicts(scores: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """For every 5/5 split of ``scores`` (10,) the three verdicts (bool arrays) and Welch p."""
    from rlcourse import stats

    n = scores.size
    splits = [c for c in itertools.combinations(range(n), n // 2) if 0 in c]  # each split once
    naive, welch, boot, pvalues = [], [], [], []
    for group in splits:
        a = scores[list(group)]
        b = scores[[i for i in range(n) if i not in group]]
        hi, lo = max(a.mean(), b.mean()), min(a.mean(), b.mean())
        naive.append(hi > (1 + NAIVE_GAP) * lo)
        p = stats.welch_ttest(a, b).pvalue
        pvalues.append(p)
        welch.append(p < 0.05)
        low, high = stats.bootstrap_diff_ci(a, b, n_resamples=2000, seed=seed)
        boot.append(low > 0 or high < 0)
    return {
        "splits": np.array(splits), "naive": np.array(naive), "welch": np.array(welch),
        "bootstrap": np.array(boot), "pvalue": np.array(pvalues),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="dqn")
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--metric", default="auc", choices=["auc", "final", "eval"])
    args = parser.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rlcourse import stats
    from rlcourse.compare import learning_curve, load_group, run_score
    from rlcourse.plotting import plot_curves, plot_power_curve
    from rlcourse.sweep import sweep

    out = ROOT / "benchmarks" / "_out" / f"seed_study_{args.algo}_{args.steps}"
    sweep(args.algo, args.env, f"0-{N_SEEDS - 1}", out, steps=args.steps, jobs=args.jobs, progress=True)
    group = load_group(out)
    scores = np.array([run_score(run, args.metric) for run in group.runs])
    verdicts = split_verdicts(scores)
    n_splits = len(verdicts["splits"])
    rates = {k: float(verdicts[k].mean()) for k in ("naive", "welch", "bootstrap")}
    std = float(scores.std(ddof=1))
    effect = NAIVE_GAP * float(scores.mean())
    needed = stats.seeds_needed(effect, std, std)

    # The most "significant" split: the one a reader of a paper would be shown.
    worst = int(np.argmin(verdicts["pvalue"]))
    a_idx = [int(i) for i in verdicts["splits"][worst]]
    b_idx = [i for i in range(N_SEEDS) if i not in a_idx]
    curves = [learning_curve(run, smooth=10) for run in group.runs]
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.6))
    def label(seeds: list[int]) -> str:
        return "seeds " + ",".join(map(str, seeds))

    plot_curves({label(a_idx): [curves[i] for i in a_idx], label(b_idx): [curves[i] for i in b_idx]},
                ax=axes[0], ylabel="training return (10-episode mean)")
    axes[0].legend(loc="upper left", fontsize=8)
    axes[0].set_title(f"Same {args.algo}, same settings: the most 'different' split\n"
                      f"(Welch p = {verdicts['pvalue'][worst]:.3f})")
    axes[1].hist(verdicts["pvalue"], bins=20, range=(0, 1), color="C2", edgecolor="white")
    axes[1].axvline(0.05, color="C3", linestyle="--", label="p = 0.05")
    axes[1].set_xlabel("Welch p-value of the split")
    axes[1].set_ylabel(f"splits (of {n_splits})")
    axes[1].set_title(f"All 5/5 splits of {N_SEEDS} seeds: naive 'gap > 10%' {rates['naive']:.0%}, "
                      f"Welch {rates['welch']:.0%},\nbootstrap CI {rates['bootstrap']:.0%} call it a difference")
    axes[1].legend()
    plot_power_curve([round(effect / 2), round(effect), round(2 * effect)], std, std, ax=axes[2])
    axes[2].set_title(f"Power vs seeds for real gaps of 5%, 10%, 20%\n(σ = {std:.0f}, from these runs)")
    fig.tight_layout()
    figure = ROOT / "docs" / "seed_study.png"
    fig.savefig(figure, dpi=110)

    body = f"""
{args.algo} on {args.env}, {args.steps:,} steps, seeds 0–{N_SEEDS - 1}, identical settings; score per
run: `{args.metric}` (rlcourse.compare's metric). Scores: {', '.join(f'{s:.0f}' for s in scores)}
(mean {scores.mean():.0f}, std {std:.0f}).

| verdict over all {n_splits} splits into 5 vs 5 seeds | share of splits called "different" |
|---|---|
| naive: better mean > 10% above the other | {rates['naive']:.0%} |
| Welch t-test, p < 0.05 | {rates['welch']:.0%} |
| 95% bootstrap CI of the difference excludes 0 | {rates['bootstrap']:.0%} |

Splits of one algorithm are not independent samples, so these shares are a demonstration,
not error rates; `tests/test_compare.py` measures the rates on independent simulated groups.
To detect a real 10% improvement (ε = {effect:.0f}) with 80% power at this spread, a
one-sided Welch test needs **{needed} seeds per group** (Colas et al. 2018).

![seed study](seed_study.png)

Reproduce: `python -m benchmarks.seed_study --algo {args.algo} --steps {args.steps}`.
"""
    write_section(f"Seed study: {args.algo} on {args.env}, 10 seeds split 5/5", body)
    print(body)


if __name__ == "__main__":
    main()
