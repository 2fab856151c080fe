"""IMPALA on CartPole-v1: throughput with 1, 2 and 4 actors against synchronous A2C, and the
seed report's reward collapse shown and fixed.

    python -m benchmarks.impala throughput [--frames 150000] [--seeds 3]
    python -m benchmarks.impala scaling
    python -m benchmarks.impala collapse [--seeds 5] [--frames 500000]

``throughput``: env frames/s (training included) and learner updates/s for 1, 2 and 4 local
actors, and A2C (SyncVectorEnv) with the same networks and the same frames per update
(8 envs × 16 steps = 8 unrolls × 16 steps), all in one run; plus frames and wall time to a
running mean of 475 (last 20 training episodes).

``scaling``: one actor's and the learner's frames/s, each alone on one core, and what they
imply for a cluster (where the single learner becomes the bottleneck).

``collapse``: per seed, whether the running mean of the last 20 training returns, once it
reached 475, stayed ≥ 400 for the rest of training; for a configuration that collapses and
for the defaults (``IMPALAConfig``), with a side-by-side plot in docs/impala_collapse.png.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import write_section

DOCS = Path(__file__).resolve().parent.parent / "docs"
WINDOW = 20
# Without the stabilisers: Adam with the usual tiny ε, a constant learning rate, no gradient
# clipping, no entropy bonus, untruncated importance weights in the advantage.
UNSTABLE = {"optimizer": "adam", "optimizer_eps": 1e-8, "learning_rate": 2e-3, "lr_decay": False,
            "max_grad_norm": 0.0, "entropy_coef": 0.0, "clip_pg_rho": 100.0}
# The defaults with the optimiser swapped: the stabiliser that matters most here.
ADAM = {"optimizer": "adam", "optimizer_eps": 1e-8}
# The report's fix for the collapse, alone: no stabiliser but a learning rate decaying to 0.
LR_DECAY_ONLY = {**UNSTABLE, "lr_decay": True}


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


def steady_frames_per_s(run) -> float:
    """Frames/s over the last two thirds of the episode rows: without the actors' start-up
    (near zero when forked; spawned processes import torch and gymnasium, ≈ 2 s here) and
    the final evaluation."""
    step, wall = run.metrics["step"], run.metrics["wall_time"]
    a, b = len(step) // 3, len(step) - 1
    return float((step[b] - step[a]) / (wall[b] - wall[a]))


A2C_SAME_BATCH = {"num_envs": 8, "n_steps": 16, "optimizer": "adam", "learning_rate": 1e-3, "entropy_coef": 0.01}


def throughput(args) -> None:
    from rlcourse.impala import STABLE

    configs = [(f"IMPALA, {n} actor{'s' if n > 1 else ''}", "impala", {"num_actors": n}) for n in (1, 2, 4)]
    configs.append(("IMPALA, 2 actors, Adam ε = 1e-8 (learns faster, collapses later)", "impala", ADAM))
    configs.append(("IMPALA, 2 actors, without stabilisers (collapses)", "impala", UNSTABLE))
    configs.append(("IMPALA, 2 actors, STABLE (slower; holds 475 once there)", "impala", STABLE))
    configs.append(("IMPALA, 2 actors, spawned instead of forked", "impala", {"start_method": "spawn"}))
    configs.append(("A2C (SyncVectorEnv 8 envs × 16 steps, Adam 1e-3)", "a2c", A2C_SAME_BATCH))
    lines, results = [], {}
    for name, algo, over in configs:
        steady, total_fps, ups, hits, lags = [], [], [], [], []
        for seed in range(args.seeds):
            run, total = _train(algo, args.frames, seed, over)
            steady.append(steady_frames_per_s(run))
            total_fps.append(args.frames / total)
            updates = run.config["summary"]["updates"] if algo == "impala" else run.metrics["updates"][-1]
            ups.append(updates / total)
            hits.append(_to_475(run))
            lags.append(run.config["summary"].get("mean_policy_lag") or 0.0)
            print(name, seed, round(steady[-1]), hits[-1], flush=True)
        reached = [h for h in hits if h is not None]
        results[name] = (np.median(steady), len(reached), np.median([h[1] for h in reached]) if reached else None)
        to_475 = (f"{len(reached)}/{args.seeds}; median {np.median([h[0] for h in reached]):,.0f} / "
                  f"{np.median([h[1] for h in reached]):.1f} s" if reached else f"0/{args.seeds}")
        lines.append(f"| {name} | {np.median(steady):,.0f} | {np.median(total_fps):,.0f} | {np.median(ups):.0f} | "
                     f"{to_475} | {np.median(lags):.1f} |")
    body = f"""
CartPole-v1, {args.frames:,} frames per run, {args.seeds} seeds per configuration, medians. Same networks
(64-64 tanh policy and value) and 128 frames per update (IMPALA: 8 unrolls of 16 steps, from actors
stepping 8 envs each; A2C: 8 envs × 16 steps). "Steady" frames/s leave out the start-up and the
final evaluation; "end to end" divides by the whole run. Wall time to 475 (the mean of the last 20
training episodes) is from the start of the run, start-up included. Actors are forked
(`start_method="auto"` in a script) unless the row says otherwise; spawned actors first import
torch and gymnasium, about 2 s here.

| configuration | env frames/s, steady | end to end | learner updates/s | reached 475: frames / wall | mean lag |
|---|---|---|---|---|---|
{chr(10).join(lines)}

{throughput_verdict(results)}

Reproduce: `python -m benchmarks.impala throughput --frames {args.frames} --seeds {args.seeds}`.
"""
    write_section("IMPALA throughput", body)
    print(body)


def throughput_verdict(results: dict) -> str:
    """Issue 5's two throughput targets, from the table's medians."""
    a2c_fps, _, a2c_wall = next(v for k, v in results.items() if k.startswith("A2C"))
    fps = results["IMPALA, 2 actors"][0]
    lines = [f"Frames/s with 2 actors (defaults) over A2C's, steady: {fps / a2c_fps:.2f}× (target ≥ 1.5×)."]
    for name, (_, hits, wall) in results.items():
        if not name.startswith("IMPALA, 2 actors") or a2c_wall is None:
            continue
        if hits:
            lines.append(f"Median wall time to 475, {name}: {wall:.1f} s against A2C's {a2c_wall:.1f} s "
                         f"({'lower' if wall < a2c_wall else 'not lower'}; reached on {hits} seeds).")
        else:
            lines.append(f"{name}: did not reach 475 within the run.")
    return "\n".join(f"- {line}" for line in lines)



def actor_frames_per_s(envs: int, frames: int) -> float:
    """Env frames per second of one actor (the real actor loop, CartPole-v1, unrolls of 16
    steps, a 64-64 policy) stepping ``envs`` envs, its unrolls going into a list."""
    import multiprocessing as mp
    import threading

    from rlcourse.impala import _actor_main, _networks

    policy, _ = _networks(4, 2, (64, 64))
    shared = {k: v.clone() for k, v in policy.state_dict().items()}
    stop, sent = threading.Event(), []

    class Queue:
        def put(self, item, timeout=None):
            sent.append(item)
            if len(sent) * 16 * envs >= frames:
                stop.set()

    start = time.perf_counter()
    _actor_main(0, "CartPole-v1", (64, 64), 16, envs, 0, shared, mp.Value("l", 0, lock=False), Queue(), stop)
    return len(sent) * 16 * envs / (time.perf_counter() - start)


def scaling(args) -> None:
    """Where the design stops scaling: one actor process's frames/s and the learner's
    frames/s, each measured alone on one core, for the sizes that matter."""
    import gymnasium as gym
    import torch

    from rlcourse.common.seeding import set_torch_threads
    from rlcourse.impala import IMPALAConfig, IMPALALearner

    set_torch_threads()
    actor_rows = [(envs, actor_frames_per_s(envs, 40_000)) for envs in (1, 8, 32)]
    env = gym.make("CartPole-v1")
    learner_rows = []
    rng = np.random.default_rng(0)
    for unrolls in (8, 32, 128):
        T = 16
        learner = IMPALALearner(env.observation_space, env.action_space,
                                IMPALAConfig(envs_per_actor=1, batch_size=unrolls, queue_size=unrolls), 10**9, 0)
        send = {"obs": rng.normal(size=(T + 1, unrolls, 4)).astype(np.float32),
                "actions": rng.integers(0, 2, (T, unrolls)), "rewards": np.ones((T, unrolls), np.float32),
                "terminated": rng.random((T, unrolls)) < 0.05, "truncated": np.zeros((T, unrolls), bool),
                "final_obs": np.zeros((T, unrolls, 4), np.float32),
                "log_probs": np.full((T, unrolls), np.log(0.5), np.float32)}
        for _ in range(5):
            learner.update([send], 0)
        n = max(10, 4000 // unrolls)
        start = time.perf_counter()
        for _ in range(n):
            learner.update([send], 0)
        per_update = (time.perf_counter() - start) / n
        learner_rows.append((unrolls * T, 1 / per_update, unrolls * T / per_update))
    actor_fps = dict(actor_rows)[8]
    lines_a = "\n".join(f"| {e} | {fps:,.0f} |" for e, fps in actor_rows)
    lines_l = "\n".join(f"| {b:,} | {ups:,.0f} | {fps:,.0f} |" for b, ups, fps in learner_rows)
    cap = {b: fps for b, _, fps in learner_rows}
    body = f"""
Each part measured alone on one core (CartPole-v1, 64-64 networks, torch {torch.__version__}, 1 thread).

| envs per actor | one actor's env frames/s (acting + env steps) |
|---|---|
{lines_a}

| frames per learner update | updates/s | frames/s the learner can consume |
|---|---|---|
{lines_l}

How far the local-process design scales, from these numbers: an actor stepping 8 envs produces
≈ {actor_fps:,.0f} frames/s per core; a learner on one core consumes ≈ {cap[128]:,.0f} frames/s at 128
frames per update. On this 2-core machine the learner and two actors share the cores, so the
measured throughput (section above) sits below both. On a Ray cluster the actors scale with cores
but the single learner does not: at 128 frames per update it saturates at about
{cap[128] / actor_fps:.1f} actor cores' worth of frames; at 512 and 2,048 frames per update (larger
batches amortise the per-update overhead) at ≈ {cap[512] / actor_fps:.1f} and ≈ {cap[2048] / actor_fps:.1f}.
Beyond that, more actors only raise the policy lag (unrolls wait in the queue, and with
`max_policy_lag` they are dropped). What to change then: bigger learner batches (with the
learning rate retuned), a GPU learner, or several learners averaging gradients
(`torch.distributed`) — the actors need no change. Espeholt et al. (2018) make the same point:
their learner is one GPU fed by hundreds of CPU actors.

Reproduce: `python -m benchmarks.impala scaling`.
"""
    write_section("IMPALA scaling", body)
    print(body)


def held_window(reach: float | None, frames: int) -> str:
    """What "held" covered for the median STABLE seed."""
    if reach is None:
        return ""
    left = frames - reach
    return (f"\nSTABLE's median seed reached 475 at {reach:,.0f} frames, so its \"held\" covers the last "
            f"{left:,.0f} frames ({100 * left / frames:.0f}% of the run).\n")


def collapse(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rlcourse.impala import STABLE

    configs = {"without stabilisers": UNSTABLE, "rlcourse defaults": {}, "STABLE (ours)": STABLE,
               "without stabilisers, learning rate decayed": LR_DECAY_ONLY}
    if args.with_adam:
        configs = {"without stabilisers": UNSTABLE, "defaults, but Adam (ε = 1e-8)": ADAM, **configs}
    fig, axes = plt.subplots(1, len(configs), figsize=(3.8 * len(configs), 4), sharey=True, layout="constrained")
    lines, median_reach = [], {}
    for ax, (name, over) in zip(axes, configs.items(), strict=True):
        verdicts, reach = [], []
        for seed in range(args.seeds):
            run, total = _train("impala", args.frames, seed, over)
            m = run.metrics
            verdicts.append(collapse_verdict(m["episode_return"]))
            reach.append(_to_475(run))
            ax.plot(m["step"], running_mean(m["episode_return"]), linewidth=1, label=f"seed {seed}")
            print(name, seed, verdicts[-1], f"{total:.0f}s", flush=True)
        ax.axhline(475, color="k", linewidth=0.8)
        ax.axhline(400, color="k", linewidth=0.8, linestyle="--")
        ax.set_title(f"{name}: {sum(ok for _, ok in verdicts)}/{args.seeds} held", fontsize=10)
        ax.set_xlabel("env frames")
        reached, held = sum(r for r, _ in verdicts), sum(ok for _, ok in verdicts)
        frames = [r[0] for r in reach if r]
        median = f"{statistics.median(frames):,.0f}" if frames else "—"
        median_reach[name] = statistics.median(frames) if frames else None
        lines.append(f"| {name} | {reached}/{args.seeds} | {median} | {held}/{args.seeds} |")
    axes[0].set_ylabel(f"running mean of the last {WINDOW} training returns")
    axes[0].legend(fontsize=7)
    fig.savefig(DOCS / "impala_collapse.png", dpi=110)
    body = f"""
CartPole-v1, {args.frames:,} frames, {args.seeds} seeds, 2 local actors. "Held" = once the running mean of
the last {WINDOW} training returns reached 475, it never fell below 400 for the rest of training.
Without stabilisers: {UNSTABLE}. The defaults (`IMPALAConfig`): RMSProp (α = 0.99, ε = 0.01) as in
Espeholt et al. (2018), learning rate 2e-3 decayed linearly to 0, gradient norm clipped to 1, entropy
bonus 0.01, ρ̄ = ρ̄_pg = 1.

The mechanism, as seen in metrics.csv: once every episode reaches the 500-step limit, the V-trace
targets are met almost exactly (value loss ≈ 0, gradient norm ≈ 0.01) for tens of thousands of
frames, and what gradient is left is noise. Adam's per-parameter step lr·m̂/(√v̂ + ε) with ε = 1e-8
is about lr in size whatever the gradient's scale, so the policy random-walks on that noise until
episodes start to fail; the failures bring large advantages against a value function fitted to a
constant, the value loss jumps by orders of magnitude and the policy collapses (`--with-adam` adds a
panel of the defaults with Adam instead of RMSProp). The last panel is the report's own fix on its
own: the learner without stabilisers, its learning rate decayed linearly to 0.
With RMSProp and the paper's ε = 0.01 ≫ √v̂, the step is ≈ lr·g/ε, proportional to the tiny
gradient: while nothing goes wrong, the policy stays put.

What is left for the defaults: RMSProp's damping also stops the policy from sharpening (entropy
stays ≈ 0.5 nats whatever the entropy bonus, 0.01 to 0.001), so episodes still fail now and then,
and a failure soon after the first 475, against a value function that has learned "100
everywhere", brings large negative advantages that can pull the running mean below 400 before
it recovers.

Ours, `rlcourse.impala.STABLE` = {STABLE}: the defaults with advantage normalisation (and
their learning-rate decay). Standardising each batch's advantages bounds the policy step any
one batch can take: a failure's advantages, however large against a value function fitted to
100, move the policy no more than a calm batch's. The price is speed: early on, when the
advantages are large *and* informative, they are scaled down too, so STABLE needs more frames
to reach 475 (table), and by then the decayed learning rate is about a third of its start.

| configuration | reached 475 | median frames to 475 | held ≥ 400 afterwards |
|---|---|---|---|
{chr(10).join(lines)}

{held_window(median_reach.get("STABLE (ours)"), args.frames)}
![collapse](impala_collapse.png)

Reproduce: `python -m benchmarks.impala collapse --seeds {args.seeds} --frames {args.frames}`.
"""
    write_section("IMPALA: the reward collapse", body)
    print(body)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="part", required=True)
    p = sub.add_parser("throughput")
    p.add_argument("--frames", type=int, default=150_000)
    p.add_argument("--seeds", type=int, default=3)
    p.set_defaults(fn=throughput)
    p = sub.add_parser("scaling")
    p.set_defaults(fn=scaling)
    p = sub.add_parser("collapse")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--frames", type=int, default=500_000)
    p.add_argument("--with-adam", action="store_true", help="also the defaults with Adam (ε = 1e-8)")
    p.set_defaults(fn=collapse)
    args = parser.parse_args(argv)
    args.fn(args)


if __name__ == "__main__":
    main()
