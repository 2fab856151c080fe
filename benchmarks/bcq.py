"""Batch RL on Pendulum-v1: BCQ against offline DDPG, both trained only on one noisy-expert buffer.

    python -m benchmarks.bcq [--seeds 5] [--updates 30000] [--transitions 100000] [--noise 0.3]
                             [--random-prob 0.3] [--expert-steps 10000] [--docs DIR]

Fujimoto, Meger & Precup (2019) show that off-policy agents trained on a fixed buffer, with no
further interaction, fail through *extrapolation error* (their §3): the critic is queried at
actions the buffer does not contain, and the actor climbs those errors. Their "imperfect
demonstrations" buffers are a trained expert's actions with Gaussian noise N(0, 0.3²) (in units
of the action bound) and, with probability 0.3, a uniformly random action instead (the
defaults of the authors' buffer-generation script); BCQ learns from them, DDPG does not. This
benchmark repeats that comparison at a CPU budget:

1. A TD3 behaviour policy ("expert") trained online for ``--expert-steps`` env steps with the
   Pendulum settings of :mod:`benchmarks.continuous` (64-64, Adam 1e-3); its deterministic
   evaluation return is the reference a perfect imitation would reach.
2. One buffer of ``--transitions`` transitions of the expert with σ = ``--noise`` and random
   actions with probability ``--random-prob`` (:func:`rlcourse.datasets.collect_dataset`,
   seed 0); the mean return of its complete episodes is the *behaviour policy's* return.
3. ``--seeds`` seeds each of BCQ and offline DDPG for ``--updates`` gradient updates on that
   buffer, the same 64-64 actor and critics and Adam 1e-3 (BCQ's VAE 128-128; everything else
   the paper's: n = 10, λ = 0.75, Φ = 0.05, τ = 0.005, batch 100), no env steps for training.
   Every ``eval_every`` updates the policy is evaluated (5 episodes), and on 10 fixed states
   the critic's estimate Q₁(s, π(s)) is set against the discounted Monte-Carlo return of the
   policy from the same states (:mod:`rlcourse.common.values`, γ = 0.99, 528-step rollouts).

Why Pendulum-v1: it is cheap (3-D observation, 1-D action, 200-step episodes, no MuJoCo), and
a TD3 expert is quick to make (docs/benchmarks.md, "TD3 and SAC on Pendulum-v1": −200 within 20k env
steps), so expert, buffer and ten offline runs fit in well under an hour on one core. Its rewards are
negative: a critic that has not caught up yet errs *high* (initialised near 0), so only the gap
at the end of training reads as overestimation; an offline critic that keeps drifting away
from the Monte-Carlo value after the policy has settled is extrapolation error.

Writes the section "BCQ vs offline DDPG on Pendulum-v1" of docs/benchmarks.md and the figure
docs/bcq_pendulum.png (learning curves and value estimates); ``--docs DIR`` writes both into
DIR instead (for trial runs that must not touch docs/).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import benchmarks.common as common
from benchmarks.continuous import PENDULUM

DOCS = Path(__file__).resolve().parent.parent / "docs"
ENV = "Pendulum-v1"
SECTION = "BCQ vs offline DDPG on Pendulum-v1"
# Offline settings shared by both agents (the expert's network size); BCQ adds its VAE.
OFFLINE = {"hidden": (64, 64), "actor_lr": 1e-3, "critic_lr": 1e-3, "batch_size": 100, "eval_episodes": 5,
           "value_states": 10}
AGENTS = {
    "bcq": ("BCQ", {"vae_hidden": (128, 128), "vae_lr": 1e-3}),
    "ddpg": ("offline DDPG", {}),
}


def _ci(values) -> str:
    from rlcourse import stats

    values = np.asarray(values, dtype=float)
    if values.size < 2:
        return "— (1 seed)"
    low, high = stats.bootstrap_ci(values, n_resamples=5000, seed=0)
    return f"[{low:.0f}, {high:.0f}]"


def train_expert(out: Path, steps: int):
    import rlcourse

    start = time.perf_counter()
    run = rlcourse.train("td3", ENV, steps, seed=0, out=out,
                         overrides={**PENDULUM["td3"], "eval_every": max(1, steps // 10), "eval_episodes": 10,
                                    "checkpoint_every": steps}, progress=False)
    return run, time.perf_counter() - start


def offline_runs(algo: str, dataset: Path, root: Path, seeds: int, updates: int, eval_every: int):
    import rlcourse

    overrides = {**OFFLINE, **AGENTS[algo][1], "eval_every": eval_every, "value_every": eval_every,
                 "log_every": eval_every, "checkpoint_every": updates}
    runs, totals = [], []
    for seed in range(seeds):
        start = time.perf_counter()
        run = rlcourse.train(algo, ENV, updates, seed=seed, out=root / f"{algo}_{seed}", overrides=overrides,
                             dataset=dataset, progress=False)
        totals.append(time.perf_counter() - start)
        v = run.values
        print(f"{algo} seed {seed}: final eval {run.eval['eval_return'][-1]:.0f}, Q {v['q_estimate'][-1]:.0f} vs MC "
              f"{v['mc_return'][-1]:.0f}, {totals[-1]:.0f} s", flush=True)
        runs.append(run)
    return runs, totals


def figure(groups: dict, expert_return: float, behaviour_return: float, path: Path, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rlcourse.plotting import plot_curves, plot_value_estimates

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5), layout="constrained")
    plot_curves({label: [(r.eval["step"], r.eval["eval_return"]) for r in runs] for label, runs in groups.items()},
                ax=left, xlabel="gradient updates", ylabel="evaluation return")
    left.axhline(expert_return, color="k", linestyle=":", label=f"TD3 expert ({expert_return:.0f})")
    left.axhline(behaviour_return, color="grey", linestyle="--", label=f"behaviour policy ({behaviour_return:.0f})")
    left.legend(loc="best")
    left.set_title(f"{ENV}: offline from {args.transitions:,} noisy-expert transitions, 95% CI")
    plot_value_estimates(groups, ax=right, xlabel="gradient updates")
    right.set_yscale("symlog", linthresh=100)
    right.set_title("critic estimate Q₁(s, π(s)) vs Monte-Carlo value (10 states)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--updates", type=int, default=30_000, help="gradient updates per offline run")
    parser.add_argument("--eval-every", type=int, default=None,
                        help="updates between evaluations and value measurements (default updates/15)")
    parser.add_argument("--transitions", type=int, default=100_000)
    parser.add_argument("--noise", type=float, default=0.3, help="σ of the behaviour's Gaussian action noise")
    parser.add_argument("--random-prob", type=float, default=0.3, help="probability of a uniformly random action")
    parser.add_argument("--expert-steps", type=int, default=10_000, help="env steps of the TD3 expert")
    parser.add_argument("--docs", type=Path, default=None,
                        help="write benchmarks.md and the figure here instead of docs/ (trial runs)")
    args = parser.parse_args(argv)
    docs = args.docs or DOCS
    if args.docs is not None:
        args.docs.mkdir(parents=True, exist_ok=True)
        common.RESULTS = args.docs / "benchmarks.md"
    eval_every = args.eval_every or max(1, args.updates // 15)

    from rlcourse.datasets import collect_dataset

    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bcq-benchmark-") as tmp:
        root = Path(tmp)
        expert, expert_time = train_expert(root / "expert", args.expert_steps)
        expert_return = float(expert.eval["eval_return"][-1])
        print(f"TD3 expert: eval return {expert_return:.0f} after {args.expert_steps:,} steps, {expert_time:.0f} s",
              flush=True)
        t = time.perf_counter()
        data = collect_dataset(root / "expert", ENV, args.transitions, noise=args.noise,
                               random_prob=args.random_prob, seed=0, out=root / "buffer.npz")
        collect_time = time.perf_counter() - t
        behaviour_return = data.metadata["episode_return_mean"]
        print(f"buffer: {len(data):,} transitions, behaviour return {behaviour_return:.0f}, {collect_time:.0f} s",
              flush=True)
        groups, rows, timing = {}, [], []
        for algo, (label, _) in AGENTS.items():
            runs, totals = offline_runs(algo, root / "buffer.npz", root, args.seeds, args.updates, eval_every)
            groups[label] = runs
            finals = [r.eval["eval_return"][-1] for r in runs]
            q_final = [r.values["q_estimate"][-1] for r in runs]
            mc_final = [r.values["mc_return"][-1] for r in runs]
            gaps = [q - m for q, m in zip(q_final, mc_final, strict=True)]
            rows.append(f"| {label} | {np.mean(finals):.0f} | {_ci(finals)} | {', '.join(f'{f:.0f}' for f in finals)} "
                        f"| {np.mean(q_final):.0f} | {np.mean(mc_final):.0f} | {np.mean(gaps):+.0f} {_ci(gaps)} |")
            timing.append(f"{label} {np.median(totals):.0f} s per seed")
        figure(groups, expert_return, behaviour_return, docs / "bcq_pendulum.png", args)
    total = time.perf_counter() - start
    reproduce = (f"--seeds {args.seeds} --updates {args.updates} --transitions {args.transitions} --noise {args.noise} "
                 f"--random-prob {args.random_prob} --expert-steps {args.expert_steps}")
    body = f"""
Fujimoto, Meger & Precup (2019), "imperfect demonstrations", at a CPU budget (`benchmarks/bcq.py`):
a TD3 expert ({args.expert_steps:,} env steps, `benchmarks.continuous.PENDULUM`) generates one buffer of
{args.transitions:,} transitions with N(0, {args.noise}²) action noise and a uniformly random action with
probability {args.random_prob}; then {args.seeds} seeds each of BCQ and offline DDPG train on that buffer alone
for {args.updates:,} gradient updates (64-64 actor and critics, Adam 1e-3, batch 100; BCQ's VAE 128-128 and
the paper's n = 10, λ = 0.75, Φ = 0.05). Evaluation: 5 episodes every {eval_every:,} updates; value
estimate Q₁(s, π(s)) against the discounted Monte-Carlo return (γ = 0.99) on 10 fixed states, at the end.

| | return |
|---|---|
| TD3 expert (deterministic evaluation, 10 episodes) | {expert_return:.0f} |
| behaviour policy (the buffer's {data.metadata['episodes']} complete episodes) | {behaviour_return:.0f} |

| agent | mean final eval | 95% bootstrap CI | per seed | final Q estimate | final MC value | estimate − MC (95% CI) |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}

![BCQ vs offline DDPG](bcq_pendulum.png)

Timing: expert {expert_time:.0f} s, buffer {collect_time:.0f} s, {'; '.join(timing)}; {total / 60:.1f} min in all.

Reproduce: `python -m benchmarks.bcq {reproduce}`.
"""
    common.write_section(SECTION, body)
    print(body)


if __name__ == "__main__":
    main()
