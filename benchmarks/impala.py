"""IMPALA on CartPole-v1: throughput with 1, 2 and 4 actors against synchronous A2C, and the
seed report's reward collapse shown and fixed.

    python -m benchmarks.impala throughput [--frames 60000]
    python -m benchmarks.impala collapse [--seeds 5] [--frames 500000]

``throughput``: env frames/s (training included) and learner updates/s for 1, 2 and 4 local
actors, and A2C (SyncVectorEnv) with the same networks and the same frames per update
(8 envs × 16 steps = 4 unrolls × 32 steps), all in one run; plus frames and wall time to a
running mean of 475 (last 20 training episodes).

``collapse``: per seed, whether the running mean of the last 20 training returns, once it
reached 475, stayed ≥ 400 for the rest of training; for a configuration that collapses and
for the defaults (``IMPALAConfig``), with a side-by-side plot in docs/impala_collapse.png.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import write_section

DOCS = Path(__file__).resolve().parent.parent / "docs"
WINDOW = 20
# Without the stabilisers: constant, larger learning rate, no gradient clipping, no entropy
# bonus, untruncated traces in the advantage, no bound on the lag.
UNSTABLE = {"learning_rate": 3e-3, "lr_decay": False, "max_grad_norm": 0.0, "entropy_coef": 0.0,
            "clip_pg_rho": 100.0}


def running_mean(returns, window: int = WINDOW) -> np.ndarray:
    returns = np.asarray(returns, dtype=float)
    if returns.size < window:
        return np.full(returns.size, np.nan)
    out = np.full(returns.size, np.nan)
    out[window - 1:] = np.convolve(returns, np.ones(window) / window, "valid")
    return out


def collapse_verdict(returns, reach: float = 475.0, floor: float = 400.0) -> tuple[bool, bool]:
    """(reached ``reach``, stayed ≥ ``floor`` from then on) for the running mean."""
    rm = running_mean(returns)
    hit = np.flatnonzero(rm >= reach)
    if not hit.size:
        return False, False
    return True, bool(np.nanmin(rm[hit[0]:]) >= floor)


def _train(algo, frames, seed, overrides):
    import rlcourse

    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        run = rlcourse.train(algo, "CartPole-v1", frames, seed=seed, out=out, progress=False,
                             overrides={"eval_every": frames, "checkpoint_every": frames, **overrides})
        return run, time.perf_counter() - start


def _to_475(run):
    rm = running_mean(run.metrics["episode_return"])
    hit = np.flatnonzero(rm >= 475)
    return (int(run.metrics["step"][hit[0]]), float(run.metrics["wall_time"][hit[0]])) if hit.size else None


def throughput(args) -> None:
    rows = []
    for n in (1, 2, 4):
        run, total = _train("impala", args.frames, 0, {"num_actors": n})
        s = run.config["summary"]
        rows.append((f"IMPALA, {n} actor{'s' if n > 1 else ''}", args.frames / total, s["updates"] / total,
                     _to_475(run), s["mean_policy_lag"]))
        print(rows[-1], flush=True)
    run, total = _train("a2c", args.frames, 0, {"num_envs": 8, "n_steps": 16, "optimizer": "adam",
                                                 "learning_rate": 1e-3, "entropy_coef": 0.01})
    rows.append(("A2C (8 envs × 16 steps, Adam 1e-3)", args.frames / total, run.metrics["updates"][-1] / total,
                 _to_475(run), 0.0))
    lines = [f"| {name} | {fps:,.0f} | {ups:.1f} | "
             f"{'—' if hit is None else f'{hit[0]:,} / {hit[1]:.0f} s'} | {lag:.1f} |"
             for name, fps, ups, hit, lag in rows]
    body = f"""
CartPole-v1, {args.frames:,} frames per configuration, training included, one run each (noisy: read
ratios, not digits). Same networks (64-64 tanh policy and value) and 128 frames per update.

| configuration | env frames/s | learner updates/s | frames / wall time to running mean 475 | mean policy lag |
|---|---|---|---|---|
{chr(10).join(lines)}

Reproduce: `python -m benchmarks.impala throughput --frames {args.frames}`.
"""
    write_section("IMPALA throughput", body)
    print(body)


def collapse(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = {"without stabilisers": UNSTABLE, "rlcourse defaults": {}}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True, layout="constrained")
    lines = []
    for ax, (name, over) in zip(axes, configs.items(), strict=True):
        verdicts = []
        for seed in range(args.seeds):
            run, total = _train("impala", args.frames, seed, over)
            m = run.metrics
            verdicts.append(collapse_verdict(m["episode_return"]))
            ax.plot(m["step"], running_mean(m["episode_return"]), linewidth=1, label=f"seed {seed}")
            print(name, seed, verdicts[-1], f"{total:.0f}s", flush=True)
        ax.axhline(475, color="k", linewidth=0.8)
        ax.axhline(400, color="k", linewidth=0.8, linestyle="--")
        ax.set_title(f"{name}: {sum(ok for _, ok in verdicts)}/{args.seeds} held ≥ 400 after 475")
        ax.set_xlabel("env frames")
        reached, held = sum(r for r, _ in verdicts), sum(ok for _, ok in verdicts)
        lines.append(f"| {name} | {reached}/{args.seeds} | {held}/{args.seeds} |")
    axes[0].set_ylabel(f"running mean of the last {WINDOW} training returns")
    axes[0].legend(fontsize=7)
    fig.savefig(DOCS / "impala_collapse.png", dpi=110)
    body = f"""
CartPole-v1, {args.frames:,} frames, {args.seeds} seeds, 2 local actors. "Held" = once the running mean of
the last {WINDOW} training returns reached 475, it never fell below 400 for the rest of training.
Without stabilisers: {UNSTABLE}.

| configuration | reached 475 | held ≥ 400 afterwards |
|---|---|---|
{chr(10).join(lines)}

![collapse](impala_collapse.png)

Reproduce: `python -m benchmarks.impala collapse --seeds {args.seeds} --frames {args.frames}`.
"""
    write_section("IMPALA: the reward collapse", body)
    print(body)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="part", required=True)
    p = sub.add_parser("throughput")
    p.add_argument("--frames", type=int, default=60_000)
    p.set_defaults(fn=throughput)
    p = sub.add_parser("collapse")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--frames", type=int, default=500_000)
    p.set_defaults(fn=collapse)
    args = parser.parse_args(argv)
    args.fn(args)


if __name__ == "__main__":
    main()
