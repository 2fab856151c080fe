"""PPO: learning CartPole-v1 with the tuned settings, and throughput against stable-baselines3.

    python -m benchmarks.ppo learning [--seeds 10] [--steps 100000] [--jobs 1]
    python -m benchmarks.ppo throughput [--steps 20000] [--repeats 3] [--envs CartPole-v1 HalfCheetah-v5]

Learning: the mean of the last 20 training episodes reaches 475 within 100k env steps with
rlcourse.tuned's CartPole-v1 settings (RL Zoo's). Throughput: env steps/s at SB3's PPO
defaults (one env, 2,048 steps per rollout, 10 epochs of minibatches of 64, 64-64 tanh
networks), both libraries on one torch thread, paired by repeat.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile

from benchmarks.common import map_jobs, pin_to_one_core, write_section
from benchmarks.continuous import have_sb3, run_sb3
from benchmarks.pg import one_seed, report


def learning(args) -> None:
    note = pin_to_one_core() if args.jobs == 1 else f"{args.jobs} parallel processes, one torch thread each"
    results = map_jobs(one_seed, [("ppo", args.steps, seed) for seed in range(args.seeds)], args.jobs)
    command = f"python -m benchmarks.ppo learning --seeds {args.seeds} --steps {args.steps} --jobs {args.jobs}"
    body = report(results, {"ppo": args.steps}, note, command).replace(
        "default hyperparameters (`rlcourse.pg`)", "rlcourse.tuned's settings for PPO (RL Zoo's)")
    write_section("PPO on CartPole-v1", body)
    print(body)


def ours(env_id: str, steps: int, seed: int) -> float:
    """rlcourse PPO's env steps/s at SB3's defaults (constant step size, as SB3's): the training
    loop's, from the wall time of the run's last episode row, as SB3's clock covers its learn()
    only (no set-up, imports or model construction)."""
    import rlcourse

    overrides = {"anneal_lr": False, "eval_every": 10**9, "eval_episodes": 1, "checkpoint_every": steps}
    with tempfile.TemporaryDirectory() as out:
        run = rlcourse.train("ppo", env_id, steps, seed=seed, out=out, overrides=overrides, progress=False,
                             tuned=False)
    return float(run.metrics["step"][-1] / run.metrics["wall_time"][-1])


def throughput(args) -> None:
    from rlcourse.common.seeding import set_torch_threads

    set_torch_threads(1)
    rows, verdicts = [], []
    for env_id in args.envs:
        mine, theirs = [], []
        for rep in range(args.repeats):
            mine.append(ours(env_id, args.steps, rep))
            if have_sb3():
                theirs.append(args.steps / run_sb3("ppo", env_id, args.steps, rep, {}, threads=1)[-1])
            print(env_id, rep, round(mine[-1]), round(theirs[-1]) if theirs else None, flush=True)
        if theirs:
            ratio = statistics.median(m / t for m, t in zip(mine, theirs, strict=True))
            rows.append(f"| {env_id} | {statistics.median(mine):.0f} | {statistics.median(theirs):.0f} | "
                        f"{ratio:.2f}× |")
            verdicts.append(f"- {env_id}: {ratio:.2f}× SB3 (target ≥ 1.5×: {'met' if ratio >= 1.5 else 'not met'}).")
        else:
            rows.append(f"| {env_id} | {statistics.median(mine):.0f} | — | — |")
    command = (f"python -m benchmarks.ppo throughput --steps {args.steps} --repeats {args.repeats} "
               f"--envs {' '.join(args.envs)}")
    body = "\n".join([
        f"SB3's PPO defaults (one env, n_steps 2,048, 10 epochs, minibatch 64, 64-64 tanh networks), "
        f"{args.steps:,} env steps per run, {args.repeats} runs each, one torch thread, medians of the paired "
        "ratios. Both clocks cover training only: SB3's its learn(), ours the training loop up to the last "
        "finished episode (metrics.csv's wall time), without set-up or model construction.", "",
        "| env | rlcourse env steps/s | SB3 env steps/s | ratio |", "|---|---|---|---|", *rows, "",
        *verdicts, "", f"Reproduce: `{command}`."])
    write_section("PPO throughput", body)
    print(body)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="part", required=True)
    p = sub.add_parser("learning")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--jobs", type=int, default=1, help="parallel processes (1: pinned to one core)")
    p.set_defaults(fn=learning)
    p = sub.add_parser("throughput")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--envs", nargs="+", default=["CartPole-v1", "HalfCheetah-v5"])
    p.set_defaults(fn=throughput)
    args = parser.parse_args(argv)
    args.fn(args)


if __name__ == "__main__":
    main()
