"""DQN and Double DQN on CartPole-v1 (and Acrobot-v1), against stable-baselines3 in the same run.

With DQN's defaults: per seed, the first env step at which the mean of the last 20 *training*
episodes reaches 475, and the wall time to that point, with SB3's RL-Zoo settings in the same run;
the defaults on Acrobot-v1. ``--throughput``: env steps per second (training included) of rlcourse
and SB3 with SB3's RL-Zoo CartPole settings (architecture, batch and update schedule identical), as
a ratio. ``--fast-variants``: the sweep that chose the defaults. One torch thread throughout.

    python -m benchmarks.dqn [--seeds 10] [--sb3-seeds 2] [--jobs 1] [--skip-acrobot]  # the defaults
    python -m benchmarks.dqn --fast-variants [--seeds 10]                # the sweep that chose them
    python -m benchmarks.dqn --throughput

``--jobs 2`` runs the rlcourse learning runs two at a time (one per core of a 2-core machine);
SB3's runs and the paired throughput runs always run alone.

Needs the bench extra (``pip install -e '.[bench]'``) for the SB3 columns.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import map_jobs, write_section

THRESHOLD = 475.0
WINDOW = 20

# SB3 RL-Zoo's hyperparameters for DQN on CartPole-v1 (rl-baselines3-zoo, hyperparams/dqn.yml).
ZOO_CARTPOLE = {
    "learning_rate": 2.3e-3, "batch_size": 64, "buffer_size": 100_000, "learning_starts": 1000, "gamma": 0.99,
    "target_update_interval": 10, "train_freq": 256, "gradient_steps": 128, "exploration_fraction": 0.16,
    "exploration_final_eps": 0.04, "hidden": (256, 256),
    # SB3's own defaults, spelled out because rlcourse's differ: hard target copy, Huber loss.
    "tau": 1.0, "loss": "huber", "max_grad_norm": 10.0,
}


def steps_to_threshold(steps, returns, wall, threshold=THRESHOLD, window=WINDOW):
    """(env step, wall seconds) when the mean of the last ``window`` episodes first reaches
    ``threshold``, or ``None``."""
    returns = np.asarray(returns, dtype=float)
    if returns.size < window:
        return None
    rolling = np.convolve(returns, np.ones(window) / window, "valid")
    hit = np.flatnonzero(rolling >= threshold)
    if not hit.size:
        return None
    i = hit[0] + window - 1
    return int(steps[i]), float(wall[i])


def run_rlcourse(algo, env_id, steps, seed, overrides=None):
    import rlcourse

    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        run = rlcourse.train(algo, env_id, steps, seed=seed, out=out,
                             overrides={"eval_every": steps, "checkpoint_every": steps, **(overrides or {})},
                             progress=False)
        total = time.perf_counter() - start
    m = run.metrics
    return m["step"], m["episode_return"], m["wall_time"], total


def learning_job(algo, env_id, steps, seed, overrides=None):
    """One rlcourse learning run: (steps to threshold or None, mean of the last 20 returns)."""
    from rlcourse.common.seeding import set_torch_threads

    set_torch_threads(1)
    steps_, returns, wall, _ = run_rlcourse(algo, env_id, steps, seed, overrides)
    return steps_to_threshold(steps_, returns, wall), float(np.mean(returns[-WINDOW:]))


def run_jobs(jobs, n_parallel):
    """``learning_job`` for each (algo, env_id, steps, seed, overrides), in order."""
    return map_jobs(learning_job, jobs, n_parallel)


def run_sb3(env_id, steps, seed, hp):
    """SB3 DQN with the same hyperparameters; returns (steps, returns, wall, total)."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(1)

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.steps, self.returns, self.wall = [], [], []
            self.start = time.perf_counter()

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    self.steps.append(self.num_timesteps)
                    self.returns.append(info["episode"]["r"])
                    self.wall.append(time.perf_counter() - self.start)
            return True

    env = Monitor(gym.make(env_id))
    model = DQN(
        "MlpPolicy", env, tau=hp["tau"], max_grad_norm=hp["max_grad_norm"],
        learning_rate=hp["learning_rate"], batch_size=hp["batch_size"],
        buffer_size=hp["buffer_size"], learning_starts=hp["learning_starts"], gamma=hp["gamma"],
        target_update_interval=hp["target_update_interval"], train_freq=hp["train_freq"],
        gradient_steps=hp["gradient_steps"], exploration_fraction=hp["exploration_fraction"],
        exploration_final_eps=hp["exploration_final_eps"], policy_kwargs={"net_arch": list(hp["hidden"])},
        seed=seed, device="cpu", verbose=0,
    )
    record = Record()
    start = time.perf_counter()
    model.learn(total_timesteps=steps, callback=record)
    total = time.perf_counter() - start
    return np.array(record.steps), np.array(record.returns), np.array(record.wall), total


def fmt_solved(results):
    solved = [r for r in results if r is not None]
    if not solved:
        return "—", "—"
    return f"{statistics.median(s for s, _ in solved):,.0f}", f"{statistics.median(w for _, w in solved):.1f} s"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--sb3-seeds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--throughput-steps", type=int, default=20_000)
    parser.add_argument("--acrobot-seeds", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=1, help="rlcourse learning runs in parallel")
    parser.add_argument("--skip-acrobot", action="store_true")
    parser.add_argument("--throughput", action="store_true",
                        help="only the paired env-steps/s runs against SB3 at its settings (own section of the doc)")
    parser.add_argument("--fast-variants", action="store_true",
                        help="FAST_BEFORE and one-change variants of it on held-out seeds (own section of the doc)")
    parser.add_argument("--seed-offset", type=int, default=100,
                        help="with --fast-variants: first seed (held out from the other sections' 0..9)")
    args = parser.parse_args(argv)
    if args.throughput:
        return throughput_only(args)
    if args.fast_variants:
        return fast_variants(args)
    return defaults_section(args)


def sb3_learning_runs(steps: int, seeds: int) -> list:
    """SB3 DQN with its RL-Zoo CartPole settings on seeds 0..seeds-1, one after another: per
    seed, ((env step, wall seconds) at the threshold or None, wall seconds for the whole run)."""
    results = []
    for seed in range(seeds):
        steps_, returns, wall, total = run_sb3("CartPole-v1", steps, seed, ZOO_CARTPOLE)
        results.append((steps_to_threshold(steps_, returns, wall), total))
        print("sb3", seed, results[-1], flush=True)
    return results


def sb3_learning_row(runs) -> str:
    results = [hit for hit, _ in runs]
    med_steps, med_wall = fmt_solved(results)
    return (f"| stable-baselines3 DQN (RL-Zoo settings) | {sum(r is not None for r in results)}/{len(results)} | "
            f"{med_steps} | {med_wall} |")


def paired_throughput(steps: int, pairs: int = 3) -> str:
    """rlcourse and SB3 DQN at SB3's RL-Zoo CartPole settings, run alternately ``pairs``
    times for ``steps`` env steps each: the sentence reporting env steps/s and their ratio."""
    ours, theirs = [], []
    for seed in range(pairs):
        *_, t_ours = run_rlcourse("dqn", "CartPole-v1", steps, seed, ZOO_CARTPOLE)
        *_, t_sb3 = run_sb3("CartPole-v1", steps, seed, ZOO_CARTPOLE)
        ours.append(steps / t_ours)
        theirs.append(steps / t_sb3)
        print("throughput", seed, f"rlcourse {ours[-1]:.0f}/s", f"sb3 {theirs[-1]:.0f}/s", flush=True)
    ratio = statistics.median(o / t for o, t in zip(ours, theirs, strict=True))
    return (f"Throughput with SB3's exact settings (RL-Zoo CartPole: 256×256 MLP, batch 64, 128 gradient "
            f"steps every 256 env steps), {steps:,} steps, {pairs} paired runs: rlcourse "
            f"{statistics.median(ours):,.0f} env steps/s, SB3 {statistics.median(theirs):,.0f} env steps/s: "
            f"**{ratio:.2f}×** (median of paired ratios; target 1.5×: {'met' if ratio >= 1.5 else 'not met'}).")


def defaults_vs_sb3(walls, sb3_runs) -> str:
    """The sentence comparing the defaults' median wall time to threshold with SB3's, measured in the
    same run. ``walls``: (algo, seeds solved, median wall or None) per rlcourse agent;
    ``sb3_runs``: as :func:`sb3_learning_runs` returns them."""
    solved = [hit[1] for hit, _ in sb3_runs if hit is not None]
    if solved:
        sb3_wall = statistics.median(solved)
        ratios = ", ".join(f"`{algo}` {sb3_wall / w:.1f}×" for algo, _, w in walls if w is not None)
        return (f"SB3 (RL-Zoo settings, same run): {len(solved)}/{len(sb3_runs)} seeds solved, median "
                f"{sb3_wall:.1f} s to threshold. Median wall time to threshold, SB3's over the defaults': {ratios}.")
    # SB3 would have reached the threshold after its whole budget if at all: a lower bound.
    budget = statistics.median(total for _, total in sb3_runs)
    ratios = ", ".join(f"`{algo}` ≥ {budget / w:.1f}×" for algo, _, w in walls if w is not None)
    return (f"SB3 (RL-Zoo settings, same run) solved none of its {len(sb3_runs)} seeds within the budget; "
            f"it ran the whole budget in a median {budget:.1f} s without reaching the threshold, so its time to "
            f"threshold is longer than that. "
            f"SB3's time to threshold over the defaults' is therefore at least: {ratios}.")


def throughput_only(args) -> None:
    """The paired throughput, in its own section."""
    from rlcourse.common.seeding import set_torch_threads

    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise SystemExit("--throughput compares with stable-baselines3, which is not installed: "
                         "pip install -e '.[bench]'") from None
    set_torch_threads(1)
    body = f"""
{paired_throughput(args.throughput_steps)} One torch thread, as in training.
Where an update's time goes at this size: "Where an update's time goes".

Reproduce: `python -m benchmarks.dqn --throughput --throughput-steps {args.throughput_steps}`.
"""
    write_section("DQN throughput at SB3's settings", body)
    print(body)


def defaults_section(args) -> None:
    """DQN and Double DQN with their defaults against the 9-of-10 and wall-time targets, SB3 in the
    same run, and the defaults on Acrobot-v1."""
    from rlcourse.common.seeding import set_torch_threads
    from rlcourse.dqn import DQNConfig

    set_torch_threads(1)
    defaults = DQNConfig()
    schedule = {key: getattr(defaults, key) for key in ("hidden", "batch_size", "train_freq", "learning_rate",
                                                         "target_update_interval", "tau")}
    jobs = [(algo, "CartPole-v1", args.steps, seed, {}) for algo in ("dqn", "ddqn") for seed in range(args.seeds)]
    if not args.skip_acrobot:
        jobs += [("dqn", "Acrobot-v1", 100_000, seed, {}) for seed in range(args.acrobot_seeds)]
    outcomes = dict(zip([j[:4] for j in jobs], run_jobs(jobs, args.jobs), strict=True))
    rows, per_seed, walls = [], [], []
    for algo in ("dqn", "ddqn"):
        results = [outcomes[(algo, "CartPole-v1", args.steps, seed)][0] for seed in range(args.seeds)]
        print(algo, results, flush=True)
        med_steps, med_wall = fmt_solved(results)
        solved = [r for r in results if r is not None]
        walls.append((algo, len(solved), statistics.median(w for _, w in solved) if solved else None))
        rows.append(f"| rlcourse `{algo}` (defaults) | {len(solved)}/{args.seeds} | {med_steps} | {med_wall} |")
        per_seed.append(f"- {algo}: " + "; ".join(
            f"{seed}: {r[0]:,} ({r[1]:.1f} s)" if r else f"{seed}: not solved" for seed, r in enumerate(results)))
    verdicts = "\n".join(
        f"- {algo}: {n}/{args.seeds} seeds solved (target ≥ 9/10), median wall time "
        + (f"{w:.1f} s (target ≤ 15 s: {'met' if w <= 15 else 'not met'})" if w is not None else "—")
        for algo, n, w in walls)
    sb3 = ""
    if args.sb3_seeds:
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            sb3 = "\nstable-baselines3 is not installed (`pip install -e '.[bench]'`): no SB3 row.\n"
        else:
            sb3_results = sb3_learning_runs(args.steps, args.sb3_seeds)
            rows.append(sb3_learning_row(sb3_results))
            sb3 = "\n" + defaults_vs_sb3(walls, sb3_results) + "\n"
    acrobot = ""
    if not args.skip_acrobot:
        finals = [outcomes[("dqn", "Acrobot-v1", 100_000, seed)][1] for seed in range(args.acrobot_seeds)]
        print("acrobot", finals, flush=True)
        acrobot = (f"\nAcrobot-v1, DQN defaults, 100k steps, {args.acrobot_seeds} seeds: mean of the last {WINDOW} "
                   f"training episodes {', '.join(f'{f:.0f}' for f in finals)} (target ≥ −100: "
                   f"{sum(f >= -100 for f in finals)}/{args.acrobot_seeds}).\n")
    parallel = (f" Learning runs {args.jobs} at a time (one per core), so their wall times include some "
                "contention." if args.jobs > 1 else " Runs one after another.")
    body = f"""
DQN's defaults (`rlcourse.dqn.DQNConfig`), {schedule}: one gradient step and one target update
every 4 env steps (a gradient step costs many env steps on a CPU: "Where an update's time goes"),
chosen on seeds 100..109 ("DQN: variants of FAST on held-out seeds"), so the seeds below played no
part in choosing them.
CartPole-v1: first env step at which the mean return of the last {WINDOW} training episodes reaches
{THRESHOLD:.0f}, within {args.steps:,} steps; medians over the seeds that got there. One torch thread.{parallel}

| agent | seeds solved | median steps to threshold | median wall time to threshold |
|---|---|---|---|
{chr(10).join(rows)}

Per seed (steps and wall time to threshold):

{chr(10).join(per_seed)}

{verdicts}
{sb3}{acrobot}
A seed's outcome at these budgets is chaotic: a change in floating-point rounding alone (another CPU's
matrix kernels, another torch) changes which seeds solve. Ten seeds estimate a success rate, not a
property of each seed.

Reproduce: `python -m benchmarks.dqn --seeds {args.seeds} --sb3-seeds {args.sb3_seeds} --jobs {args.jobs}`.
"""
    write_section("DQN and Double DQN defaults on CartPole-v1", body)
    print(body)



# The preset rlcourse.dqn.FAST had before the sweep below (the preset is gone: its winner became the defaults).
FAST_BEFORE = {"hidden": (64, 64), "batch_size": 64, "train_freq": 4, "learning_rate": 2.5e-3,
               "target_update_interval": 4, "tau": 0.05}
# One change each to FAST_BEFORE, chosen for what could steady a run that learns from few
# updates: a larger batch (less gradient noise), a shorter horizon, a loss less sensitive to
# large TD errors, a faster ε decay, a slower-moving target, a combination; then more updates,
# and a 128-128 network with batch 128 (adopted: DQN's defaults now), also with a smaller
# step size and a slower target. The names key the results log: keep them.
FAST_VARIANTS = {
    "previous FAST": {},
    "batch 128": {"batch_size": 128},
    "γ = 0.98": {"gamma": 0.98},
    "Huber loss": {"loss": "huber"},
    "ε decay over 5%": {"exploration_fraction": 0.05},
    "target every 8 steps, τ = 0.1": {"target_update_interval": 8, "tau": 0.1},
    "lr 2e-3, batch 128, γ = 0.98": {"learning_rate": 2e-3, "batch_size": 128, "gamma": 0.98},
    "an update every 2 env steps": {"train_freq": 2},
    "128-128, batch 128 (the defaults)": {"hidden": (128, 128), "batch_size": 128},
    "128-128, batch 128, lr 1e-3, τ = 0.02": {"hidden": (128, 128), "batch_size": 128, "learning_rate": 1e-3,
                                              "tau": 0.02},
}
VARIANTS_LOG = Path(__file__).parent / "_out" / "dqn_fast_variants.jsonl"


def fast_variants(args) -> None:
    """Whether some one-change variant of FAST_BEFORE solves CartPole in more seeds: steps to
    threshold only (wall time depends on each variant's cost per step), on seeds held out
    from the other sections. Each (variant, algo) result is appended to ``VARIANTS_LOG`` as
    it finishes and reused by a later run with the same steps and seeds, so a stopped sweep
    loses nothing."""
    seeds = list(range(args.seed_offset, args.seed_offset + args.seeds))
    VARIANTS_LOG.parent.mkdir(exist_ok=True)
    done = {}
    if VARIANTS_LOG.exists():
        for line in VARIANTS_LOG.read_text().splitlines():
            entry = json.loads(line)
            if entry["steps"] == args.steps and entry["seeds"] == seeds:
                done[(entry["variant"], entry["algo"])] = entry["per_seed"]
    rows, counts = [], {}
    for name, change in FAST_VARIANTS.items():
        cells = []
        for algo in ("dqn", "ddqn"):
            if (name, algo) not in done:
                jobs = [(algo, "CartPole-v1", args.steps, seed, {**FAST_BEFORE, **change}) for seed in seeds]
                per_seed = [hit[0] if hit else None for hit, _ in run_jobs(jobs, args.jobs)]
                with VARIANTS_LOG.open("a") as log:
                    log.write(json.dumps({"variant": name, "algo": algo, "steps": args.steps, "seeds": seeds,
                                          "per_seed": per_seed}) + "\n")
                done[(name, algo)] = per_seed
            solved = [r for r in done[(name, algo)] if r is not None]
            print(name, algo, done[(name, algo)], flush=True)
            median = f"{statistics.median(solved):,.0f}" if solved else "—"
            cells.append(f"{len(solved)}/{len(seeds)} | {median}")
            counts.setdefault(name, []).append(len(solved))
        rows.append(f"| {name} | {change or '—'} | {' | '.join(cells)} |")
    target = int(np.ceil(0.9 * len(seeds)))
    good = [name for name, (a, b) in counts.items() if min(a, b) >= target]
    every = [n for pair in counts.values() for n in pair]
    verdict = (f"Variants solving at least {target}/{len(seeds)} seeds with both agents: {', '.join(good)}."
               if good else f"No variant solves {target}/{len(seeds)} seeds with both agents; the counts range "
               f"from {min(every)}/{len(seeds)} to {max(every)}/{len(seeds)}.")
    body = f"""
An earlier preset, `benchmarks.dqn.FAST_BEFORE` = {FAST_BEFORE}, and variants of it that change one thing
(or, where the change lists several, a few), on seeds {seeds[0]}..{seeds[-1]} (held out from the
other sections), CartPole-v1, the same criterion (mean of the last {WINDOW} training episodes
≥ {THRESHOLD:.0f} within {args.steps:,} steps).
Steps only: the wall time per env step depends on the network, the batch and the number of
updates ("Where an update's time goes"). The row marked "the defaults" became DQN's defaults;
their seeds 0..9 are in "DQN and Double DQN defaults on CartPole-v1".

| variant | change | dqn solved | dqn median steps | ddqn solved | ddqn median steps |
|---|---|---|---|---|---|
{chr(10).join(rows)}

{verdict}

Reproduce: `python -m benchmarks.dqn --fast-variants --seeds {args.seeds} --seed-offset {args.seed_offset}`
(results are kept in `benchmarks/_out/{VARIANTS_LOG.name}`; delete it to rerun from scratch).
"""
    write_section("DQN: variants of FAST on held-out seeds", body)
    print(body)


if __name__ == "__main__":
    main()
