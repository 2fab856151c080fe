"""Where an update's time goes: DQN, TD3 and SAC, phase by phase.

Each agent is built as ``rlcourse.train`` builds it, its buffer is filled with transitions
from its env (random actions), and then ``agent.update(step)`` runs as in the training
loop. The parts of an update are timed by wrapping, on this agent only, the callables each
phase goes through, with ``time.perf_counter`` around each call:

- replay sampling: ``buffer.sample`` (numpy indexing and copies);
- forward passes: the ``forward`` of each network the agent owns (online, target, actor,
  critics);
- backward: ``torch.Tensor.backward`` and ``torch.autograd.grad``;
- gradient clipping: ``torch.nn.utils.clip_grad_norm_``;
- optimizer steps: each optimizer's ``step`` (Adam);
- target update: the Polyak ``soft_update`` (and TD3's ``soft_update_fn``);
- the rest ("other"): what is left of ``update``: targets, losses, tensor conversions,
  ``.item()`` and logging, and Python glue between the phases.

One env step's cost apart from updates (``agent.act`` plus ``env.step`` plus
``agent.observe``) is timed in the same run, so the table shows what an env step costs
with its updates. One torch thread and subnormal floats flushed to zero, as in training.

    python -m benchmarks.profile [--updates 3000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np

from benchmarks.common import subnormals_flushed, write_section

PHASES = ["replay sampling", "forward passes", "backward", "gradient clipping", "optimizer steps",
          "target update", "other"]

SB3_SIZE = {"hidden": (256, 256), "batch_size": 256}
# (label, algo, env id, hyperparameter overrides)
CASES = [
    ("dqn defaults (128-128, batch 128, an update every 4 env steps)", "dqn", "CartPole-v1", {}),
    # Each algorithm's last row is at SB3's size, the one the floor's verdict reads.
    ("dqn, SB3 RL-Zoo net and batch (256-256, batch 64)", "dqn", "CartPole-v1",
     {"hidden": (256, 256), "batch_size": 64}),
    ("td3, SB3 net and batch (256-256, batch 256)", "td3", "Pendulum-v1", SB3_SIZE),
    ("sac, SB3 net and batch (256-256, batch 256)", "sac", "Pendulum-v1", SB3_SIZE),
]


class PhaseTimer:
    """Accumulates wall time and calls per phase. Different phases never nest (a network's
    forward is not inside another phase), and a call inside one of its own phase is left to
    the outer one, so they add up without double counting; "gradient steps" wraps them all
    and is used only to count updates."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.active: set[str] = set()

    def wrap(self, phase: str, fn):
        seconds, calls, active = self.seconds, self.calls, self.active

        def timed(*args, **kwargs):
            if phase in active:
                return fn(*args, **kwargs)
            calls[phase] += 1
            active.add(phase)
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                seconds[phase] += time.perf_counter() - start
                active.discard(phase)

        return timed


def _networks(agent):
    import torch

    return {name: net for name, net in vars(agent).items() if isinstance(net, torch.nn.Module)}


def _optimizers(agent):
    import torch

    return [opt for opt in vars(agent).values() if isinstance(opt, torch.optim.Optimizer)]


@contextmanager
def instrumented(agent, timer: PhaseTimer):
    """Wrap the phases' callables for ``agent`` (and the global torch functions) for the
    duration of the block, then put everything back."""
    import importlib

    import torch

    patches = []  # (object, attribute, original, whether obj itself held it)

    def patch(obj, attr, phase):
        original = getattr(obj, attr)
        patches.append((obj, attr, original, attr in vars(obj)))
        setattr(obj, attr, timer.wrap(phase, original))

    patch(agent, "gradient_step", "gradient steps")  # counts the updates; not a phase
    patch(agent.buffer, "sample", "replay sampling")
    for net in _networks(agent).values():
        patch(net, "forward", "forward passes")
    for opt in _optimizers(agent):
        patch(opt, "step", "optimizer steps")
    patch(torch.Tensor, "backward", "backward")
    patch(torch.autograd, "grad", "backward")
    patch(torch.nn.utils, "clip_grad_norm_", "gradient clipping")
    # The soft_update of the agent's module and of its base classes' (DQN and SAC call it
    # from there), and the function TD3 holds as its soft_update_fn.
    modules = {cls.__module__ for cls in type(agent).__mro__ if cls.__module__.startswith("rlcourse")}
    for module in map(importlib.import_module, sorted(modules)):
        if hasattr(module, "soft_update"):
            patch(module, "soft_update", "target update")
    if hasattr(agent, "soft_update_fn"):
        patch(agent, "soft_update_fn", "target update")
    try:
        yield
    finally:
        for obj, attr, original, own in reversed(patches):
            if own:
                setattr(obj, attr, original)
            else:
                delattr(obj, attr)


def build(algo: str, env_id: str, overrides: dict, fill: int, seed: int = 0):
    """The agent ``rlcourse.train`` would build, its buffer filled by random actions."""
    import gymnasium as gym

    from rlcourse.run import agent_class, make_config

    config = make_config(algo, {**overrides, "learning_starts": 0})
    env = gym.make(env_id)
    agent = agent_class(algo)(env.observation_space, env.action_space, config, 10**7, seed)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(fill):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        agent.buffer.add(obs, action, reward, next_obs, terminated, truncated)
        obs = next_obs if not (terminated or truncated) else env.reset()[0]
    return agent, env


def env_step_cost(agent, env, n: int) -> float:
    """Seconds per env step of act + env.step + observe (no updates)."""
    obs, _ = env.reset(seed=1)
    start = time.perf_counter()
    for _ in range(n):
        action = agent.act(obs, 10**6)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        agent.observe(obs, action, reward, next_obs, terminated, truncated)
        if terminated or truncated:
            agent.end_episode()
            obs, _ = env.reset()
        else:
            obs = next_obs
    return (time.perf_counter() - start) / n


def profile_case(algo: str, env_id: str, overrides: dict, updates: int) -> dict[str, float]:
    """Milliseconds per update by phase (and 'total'), plus 'env step' in ms."""
    agent, env = build(algo, env_id, overrides, fill=2000)
    first = 10**6
    with subnormals_flushed():
        for step in range(first, first + 100):  # warm-up: allocator, optimizer state
            agent.update(step)
    timer = PhaseTimer()
    with subnormals_flushed(), instrumented(agent, timer):
        step = first + 100
        start = time.perf_counter()
        while timer.calls["gradient steps"] < updates:
            agent.update(step)
            step += 1
        total = time.perf_counter() - start
    n_updates = timer.calls["gradient steps"]
    flops = flops_per_update(agent, step)
    ms = {phase: 1e3 * timer.seconds.get(phase, 0.0) / n_updates for phase in PHASES[:-1]}
    ms["total"] = 1e3 * total / n_updates
    ms["other"] = ms["total"] - sum(ms[p] for p in PHASES[:-1])
    ms["env step"] = 1e3 * env_step_cost(agent, env, 2000)
    ms["updates per env step"] = _updates_per_env_step(agent)
    ms["flops"] = flops
    env.close()
    return ms


def flops_per_update(agent, step: int, updates: int = 6) -> float:
    """Floating-point operations of one update's matrix products, forward and backward
    (torch's FlopCounterMode), averaged over a few updates (TD3's actor runs every other)."""
    from torch.utils.flop_counter import FlopCounterMode

    timer, counter = PhaseTimer(), FlopCounterMode(display=False)
    with instrumented(agent, timer), counter:
        while timer.calls["gradient steps"] < updates:
            agent.update(step)
            step += 1
    return counter.get_total_flops() / timer.calls["gradient steps"]


def gemm_flops_per_s(n: int = 256, repeats: int = 200) -> float:
    """This machine's fp32 matrix-product rate on one thread (n×n by n×n, the largest layer
    here). Smaller products run slower per FLOP, so FLOPs / this rate is a lower bound on
    the time an update's matrix products need."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(10):
        a @ b
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * n**3 * repeats / (time.perf_counter() - start)


def _updates_per_env_step(agent) -> float:
    c = agent.config
    return float(getattr(c, "gradient_steps", 1)) / float(getattr(c, "train_freq", 1))


def floor_regime(over_floor: dict[str, float], last_share: dict[str, dict[str, float]]) -> str:
    """What TD3's and SAC's distance from their floor says about where the rest of the time goes."""
    td3, sac = over_floor["td3"], over_floor["sac"]
    share = (f": at the floor's rate the products would be {100 / td3:.0f}% (TD3) and {100 / sac:.0f}% (SAC) "
             "of an update")
    if max(td3, sac) < 2:
        return share + ", so they are most of the time."
    return (share + ". The rest is work that streams memory more than it computes: activations and their gradients, "
            "the copies that broadcast biases, and Adam's passes over every weight "
            f"({last_share['td3']['optimizer steps']:.0f}% of TD3's update and "
            f"{last_share['sac']['optimizer steps']:.0f}% of SAC's here).")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=3000, help="timed updates per case and repeat")
    parser.add_argument("--repeats", type=int, default=3, help="repeats per case (medians reported)")
    parser.add_argument("--no-write", action="store_true", help="print the section, do not update docs/")
    args = parser.parse_args(argv)

    import os

    from rlcourse.common.seeding import set_torch_threads

    set_torch_threads(1)
    gemm = statistics.median(gemm_flops_per_s() for _ in range(5))
    rows, floors, over_floor, passes, first_share, last_share = [], [], {}, {}, {}, {}
    # Repeats interleaved across the cases, so that a slow spell of this shared machine falls
    # on every case alike (rows are compared with each other).
    runs_of = {label: [] for label, *_ in CASES}
    for rep in range(args.repeats):
        for label, algo, env_id, overrides in CASES:
            runs_of[label].append(profile_case(algo, env_id, overrides, args.updates))
            print(rep, label, round(runs_of[label][-1]["total"], 4), flush=True)
    for label, algo, *_ in CASES:
        runs = runs_of[label]
        med = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
        print(label, {k: round(v, 4) for k, v in med.items()}, flush=True)
        shares = " | ".join(f"{med[p]:.3f} ({100 * med[p] / med['total']:.0f}%)" for p in PHASES)
        per_step = med["env step"] + med["updates per env step"] * med["total"]
        rows.append(f"| {label} | {med['total']:.3f} | {shares} | {1e3 * med['env step']:.0f} µs | "
                    f"{1e3 / per_step:,.0f} |")
        floor_ms = 1e3 * med["flops"] / gemm
        over_floor[algo] = med["total"] / floor_ms  # the last case of an algorithm: SB3's size
        passes[algo] = (med["forward passes"] + med["backward"]) / med["total"]
        first_share.setdefault(algo, {p: 100 * med[p] / med["total"] for p in PHASES})
        last_share[algo] = {p: 100 * med[p] / med["total"] for p in PHASES}  # SB3's size, like over_floor
        floors.append(f"| {label} | {med['flops'] / 1e6:.1f} | {floor_ms:.3f} | {med['total']:.3f} | "
                      f"{med['total'] / floor_ms:.1f}× |")
    load = os.getloadavg()[0]
    regime = floor_regime(over_floor, last_share)
    body = f"""
Milliseconds per gradient update by phase (share of the update in brackets), medians of
{args.repeats} runs of {args.updates:,} updates each, one torch thread, subnormal floats flushed to
zero (as in training); "env step" is one call each of `agent.act`, `env.step` and
`agent.observe` without updates, back to back (in training,
right after an update evicted them from the cache, they cost about three times as much: see
"TD3 and SAC throughput"); the last column is the env steps/s these imply with the agent's
updates per env step (training loop overheads such as logging excluded). How: each phase's
callables are wrapped with a timer on the agent only (`benchmarks/profile.py` says which),
"other" is the rest of `update`: targets, losses, tensor conversions and Python glue.
Load average at the end: {load:.1f}.

| agent | ms per update | {" | ".join(PHASES)} | env step | env steps/s |
|---|---|{"---|" * len(PHASES)}---|---|
{chr(10).join(rows)}

The floor: the matrix products' FLOPs per update (forward and backward, torch's
`FlopCounterMode`) over this machine's single-thread fp32 matrix-product rate, measured in
the same run on 256×256 matrices: {gemm / 1e9:.1f} GFLOP/s. No implementation of the same
update on this CPU can be faster than the floor; "update / floor" is how far from it the
update is, so it bounds what removing overhead could still gain.

| agent | MFLOP per update | floor (ms) | update (ms) | update / floor |
|---|---|---|---|---|
{chr(10).join(floors)}

What this says. At SB3's size, TD3 and SAC spend {100 * passes["td3"]:.0f}% and {100 * passes["sac"]:.0f}% of an update
in forward and backward passes and are {over_floor["td3"]:.1f}× and {over_floor["sac"]:.1f}× their floor{regime}
Removing every other cost could make an update at most that much faster. Since SB3 runs the
same products, a throughput ratio to SB3 is bounded by (our ratio) × (update / floor) on this
CPU, before env steps are counted.
DQN's small network is the other regime: {over_floor["dqn"]:.1f}× its floor
at SB3's size, so per-operation overhead (about 10 to 50 µs per torch call on this machine),
not arithmetic, is much of its time: in its first row
the optimizer step takes {first_share["dqn"]["optimizer steps"]:.0f}%
of the update, gradient clipping {first_share["dqn"]["gradient clipping"]:.0f}% and the Polyak update
{first_share["dqn"]["target update"]:.0f}%, each a handful of torch calls.

Reproduce: `python -m benchmarks.profile --updates {args.updates} --repeats {args.repeats}`.
"""
    if not args.no_write:
        write_section("Where an update's time goes", body)
    print(body)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
