"""DDPG, TD3 and SAC: learning on Pendulum-v1 and MuJoCo, throughput against stable-baselines3
and against a bare update loop, and overestimation (DDPG vs TD3 value estimates).

    python -m benchmarks.continuous pendulum [--seeds 5] [--sb3-seeds 1]
    python -m benchmarks.continuous throughput [--steps 3000] [--repeats 3] [--threads 1 2]
    python -m benchmarks.continuous overestimation [--seeds 5]
    python -m benchmarks.continuous mujoco [--seeds 5] [--jobs 1] [--tasks InvertedPendulum-v5 HalfCheetah-v5 Hopper-v5]

Each part rewrites its own section of docs/benchmarks.md. One torch thread everywhere (SB3
included), as in every benchmark here. SB3 columns need the bench extra
(``pip install -e '.[bench]'``).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from benchmarks.common import cpu_name, subnormals_flushed, write_section
from rlcourse.tuned import TUNED

DOCS = Path(__file__).resolve().parent.parent / "docs"
PENDULUM_THRESHOLD = -200.0

# Pendulum-v1 settings of rlcourse, chosen here (64-64 networks learn Pendulum as fast per
# step as 256-256 and cost a fraction per update); everything else is the default config.
PENDULUM = {algo: TUNED[algo, "Pendulum-v1"][0] for algo in ("td3", "sac")}  # what `rlcourse train` applies
# stable-baselines3 RL-Zoo settings for Pendulum-v1 (rl-baselines3-zoo, hyperparams/td3.yml
# and sac.yml): TD3 trains once per episode with as many gradient steps as env steps.
ZOO_PENDULUM = {
    "td3": {"buffer_size": 200_000, "gamma": 0.98, "learning_starts": 10_000, "learning_rate": 1e-3,
            "train_freq": (1, "episode"), "gradient_steps": -1, "noise_std": 0.1, "net_arch": [400, 300]},
    "sac": {"learning_rate": 1e-3},
}


def first_crossing(steps, values, wall, threshold):
    """(step, wall seconds) of the first evaluation ≥ threshold, or None."""
    hit = np.flatnonzero(np.asarray(values) >= threshold)
    return (int(steps[hit[0]]), float(wall[hit[0]])) if hit.size else None


def run_rlcourse(algo, env_id, steps, seed, overrides):
    import rlcourse

    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        run = rlcourse.train(algo, env_id, steps, seed=seed, out=out,
                             overrides={"checkpoint_every": steps, **overrides}, progress=False)
        total = time.perf_counter() - start
    return run, total


def sb3_model(algo, env_id, seed, hp):
    import gymnasium as gym
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    env = gym.make(env_id)
    kwargs = dict(hp)
    if "net_arch" in kwargs:
        kwargs["policy_kwargs"] = {"net_arch": kwargs.pop("net_arch")}
    if "noise_std" in kwargs:
        dim = env.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(dim), kwargs.pop("noise_std") * np.ones(dim))
    cls = {"td3": TD3, "sac": SAC, "ppo": PPO}[algo]
    return cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kwargs)


def run_sb3(algo, env_id, steps, seed, hp, eval_every=None, eval_episodes=5, threads=1):
    """SB3 with ``hp`` on ``threads`` torch threads; evaluates its deterministic policy every
    ``eval_every`` steps with rlcourse's evaluate_policy (same seeds as ours). Returns (eval
    steps, returns, wall, total)."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from rlcourse.common.evaluation import evaluate_policy

    torch.set_num_threads(threads)
    model = sb3_model(algo, env_id, seed, hp)
    eval_env = gym.make(env_id)
    record = {"step": [], "return": [], "wall": []}
    start = time.perf_counter()

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if eval_every and self.num_timesteps % eval_every == 0:
                returns = evaluate_policy(eval_env, lambda o: self.model.predict(o, deterministic=True)[0],
                                          eval_episodes, seed)
                record["step"].append(self.num_timesteps)
                record["return"].append(float(returns.mean()))
                record["wall"].append(time.perf_counter() - start)
            return True

    model.learn(total_timesteps=steps, callback=Evaluate())
    total = time.perf_counter() - start
    return np.array(record["step"]), np.array(record["return"]), np.array(record["wall"]), total


def have_sb3() -> bool:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return False
    return True


def _median_crossing(results):
    solved = [r for r in results if r is not None]
    if not solved:
        return "—", "—"
    return f"{statistics.median(s for s, _ in solved):,.0f}", f"{statistics.median(w for _, w in solved):.1f} s"


# --- Pendulum learning --------------------------------------------------------------------


def pendulum_verdict(ours: dict, sb3: dict, steps: int, busy: bool) -> str:
    """The paragraph judging the Pendulum runs against their targets, from their numbers: ``ours``
    and ``sb3`` map an algo to its per-seed crossings ((step, wall seconds) or None); the
    targets are ≥ 4/5 of the seeds at −200 by ``steps`` (scaled to the seeds run) and a
    median wall time ≤ 60 s."""
    parts, ratios = [], []
    for algo, crossings in ours.items():
        hit = [c for c in crossings if c is not None]
        need = int(np.ceil(0.8 * len(crossings)))
        wall = statistics.median(c[1] for c in hit) if hit else None
        met = len(hit) >= need and wall is not None and wall <= 60
        parts.append(f"{algo.upper()} reaches −200 by {steps // 1000}k steps in {len(hit)}/{len(crossings)} seeds "
                     f"(target ≥ {need}/{len(crossings)}), median wall time "
                     + (f"{wall:.1f} s" if wall is not None else "—") + " (target ≤ 60 s): "
                     + ("met" if met else "**not met**"))
        theirs = [c[1] for c in sb3.get(algo, []) if c is not None]
        if wall is not None and theirs:
            ratios.append(f"{statistics.median(theirs) / wall:.1f}× ({algo.upper()})")
        elif sb3.get(algo):
            ratios.append(f"— ({algo.upper()}: no SB3 seed reached −200)")
    text = "Verdicts against the targets: " + "; ".join(parts) + "."
    if ratios:
        text += f" SB3, in the same run, needs {' and '.join(ratios)} our median wall time to −200."
    text += (" Other work shared the machine, so the wall times are upper bounds." if busy
             else " The run had the machine to itself.")
    return text


# label -> (algorithm, change to its settings): the defaults, and SAC's earlier initial temperature
PENDULUM_AGENTS = {"td3": ("td3", {}), "sac": ("sac", {}), "sac, α₀ = 0.2": ("sac", {"alpha": 0.2})}


def pendulum(args) -> None:
    load_start = os.getloadavg()[0]
    rows, details, ours, sb3 = [], [], {}, {}
    for label, (algo, change) in PENDULUM_AGENTS.items():
        crossings, finals = [], []
        for seed in range(args.seeds):
            run, total = run_rlcourse(algo, "Pendulum-v1", args.steps, seed,
                                      {**PENDULUM[algo], **change, "eval_every": 1000, "eval_episodes": 5})
            e = run.eval
            crossings.append(first_crossing(e["step"], e["eval_return"], e["wall_time"], PENDULUM_THRESHOLD))
            finals.append(e["eval_return"][-1])
            print(label, seed, crossings[-1], f"final {finals[-1]:.0f}", f"{total:.0f}s", flush=True)
        med_steps, med_wall = _median_crossing(crossings)
        rows.append(f"| rlcourse `{label}` (`benchmarks.continuous.PENDULUM`) | "
                    f"{sum(c is not None for c in crossings)}/{args.seeds} | {med_steps} | {med_wall} | "
                    f"{np.median(finals):.0f} |")
        details.append(f"{label}: " + ", ".join("—" if c is None else f"{c[0]:,} ({c[1]:.0f} s)" for c in crossings))
        if not change:  # the verdicts are about the defaults
            ours[algo] = crossings
    note = ""
    if have_sb3():
        for algo in ("td3", "sac"):
            crossings, finals, totals = [], [], []
            for seed in range(args.sb3_seeds):
                steps, returns, wall, total = run_sb3(algo, "Pendulum-v1", args.steps, seed, ZOO_PENDULUM[algo],
                                                      eval_every=1000)
                crossings.append(first_crossing(steps, returns, wall, PENDULUM_THRESHOLD))
                finals.append(returns[-1])
                totals.append(total)
                print("sb3", algo, seed, crossings[-1], f"{total:.0f}s", flush=True)
            med_steps, med_wall = _median_crossing(crossings)
            rows.append(f"| stable-baselines3 {algo.upper()} (RL-Zoo settings) | "
                        f"{sum(c is not None for c in crossings)}/{args.sb3_seeds} | {med_steps} | {med_wall} | "
                        f"{np.median(finals):.0f} |")
            details.append(f"SB3 {algo}: {args.steps:,} steps took {statistics.median(totals):.0f} s (median)")
            sb3[algo] = crossings
    else:
        note = "\nstable-baselines3 is not installed (`pip install -e '.[bench]'`): SB3 rows skipped.\n"
    body = f"""
Pendulum-v1: deterministic evaluation (5 episodes, every 1,000 steps); first step at which the
mean evaluation return reaches {PENDULUM_THRESHOLD:.0f}, within {args.steps:,} steps, and the wall time
to that point (training and evaluations). Medians over the seeds that got there. One torch thread.

| agent | seeds reaching −200 | median steps | median wall time | median final eval return |
|---|---|---|---|---|
{chr(10).join(rows)}
{note}
Per seed (step, wall time): {"; ".join(details)}.

{pendulum_verdict(ours, sb3, args.steps, busy=max(load_start, os.getloadavg()[0]) > 1.5)}

Reproduce: `python -m benchmarks.continuous pendulum --seeds {args.seeds} --sb3-seeds {args.sb3_seeds}`.
"""
    write_section("TD3 and SAC on Pendulum-v1", body)
    print(body)


# --- throughput ---------------------------------------------------------------------------

SB3_ARCH = {"hidden": (256, 256), "batch_size": 256}


def bare_update_loop(algo, obs_dim, act_dim, n_updates, threads=1):
    """Updates per second of the same networks and optimisers on one fixed, preallocated
    batch, on ``threads`` torch threads, subnormal floats flushed as in training: no env, no
    replay sampling, no logging. The ceiling an agent can approach."""
    import gymnasium as gym
    import torch

    space_obs = gym.spaces.Box(-1, 1, (obs_dim,), np.float32)
    space_act = gym.spaces.Box(-1, 1, (act_dim,), np.float32)
    if algo == "td3":
        from rlcourse.td3 import TD3Agent, TD3Config

        agent = TD3Agent(space_obs, space_act, TD3Config(**SB3_ARCH), 10**6, 0)
    else:
        from rlcourse.sac import SACAgent, SACConfig

        agent = SACAgent(space_obs, space_act, SACConfig(**SB3_ARCH), 10**6, 0)
    rng = np.random.default_rng(0)
    for _ in range(SB3_ARCH["batch_size"]):
        agent.buffer.add(rng.standard_normal(obs_dim), rng.uniform(-1, 1, act_dim), 0.0,
                         rng.standard_normal(obs_dim), False, False)
    batch = agent.buffer.sample(SB3_ARCH["batch_size"])
    agent.buffer.sample = lambda n: batch  # the fixed batch: no sampling cost
    torch.set_num_threads(threads)
    with subnormals_flushed():
        for _ in range(20):
            agent.gradient_step()
        start = time.perf_counter()
        for _ in range(n_updates):
            agent.gradient_step()
        return n_updates / (time.perf_counter() - start)


def on_threads(n: int) -> str:
    """"1 thread", "2 threads": the verdicts' wording."""
    return f"{n} thread{'s' * (n > 1)}"


def learning_phase_rate(run, learning_starts: int) -> float:
    """A run's env steps/s while it learns: from the first episode end at or after
    ``learning_starts`` to the last one, by the wall times of its own metrics.csv. Every step
    in between makes one update, so this is the rate to hold against the bare loop's; the
    whole run also has set-up and the random steps before ``learning_starts``."""
    steps, wall = run.metrics["step"], run.metrics["wall_time"]
    first = int(np.flatnonzero(steps >= learning_starts)[0])
    if first == len(steps) - 1:
        raise ValueError(f"the run has no episode end after step {int(steps[first])}: run more steps")
    return float((steps[-1] - steps[first]) / (wall[-1] - wall[first]))


def throughput(args) -> None:
    from rlcourse.common.seeding import set_torch_threads

    set_torch_threads(1)
    lines, verdicts = [], []
    learning_starts = 1000
    for algo, threads in ((a, t) for a in ("td3", "sac") for t in args.threads):
        ours, learning, bare, theirs = [], [], [], []
        for rep in range(args.repeats):
            # The runner always evaluates once at the end; one episode (SB3's run has none)
            # keeps that extra work to 200 env steps.
            over = {**SB3_ARCH, "learning_starts": learning_starts, "eval_every": 10**9, "eval_episodes": 1,
                    "torch_threads": threads}
            run, _ = run_rlcourse(algo, "Pendulum-v1", args.steps, rep, over)
            # The training loop's rate (metrics.csv's clock starts after set-up), as SB3's clock covers learn() only.
            ours.append(float(run.metrics["step"][-1] / run.metrics["wall_time"][-1]))
            learning.append(learning_phase_rate(run, learning_starts))
            bare.append(bare_update_loop(algo, 3, 1, args.steps - learning_starts, threads))
            if have_sb3():
                hp = {"learning_starts": learning_starts, "batch_size": 256, "net_arch": [256, 256],
                      "train_freq": 1, "gradient_steps": 1}
                if algo == "td3":
                    hp["noise_std"] = 0.1
                *_, t_sb3 = run_sb3(algo, "Pendulum-v1", args.steps, rep, hp, threads=threads)
                theirs.append(args.steps / t_sb3)
            print(algo, threads, rep, round(ours[-1]), round(learning[-1]), round(bare[-1]),
                  round(theirs[-1]) if theirs else None, flush=True)
        line, verdict = throughput_row(algo, threads, ours, learning, bare, theirs, args.steps, learning_starts)
        lines.append(line)
        verdicts.append(verdict)
    command = (f"python -m benchmarks.continuous throughput --steps {args.steps} --repeats {args.repeats} "
               f"--threads {' '.join(map(str, args.threads))}")
    body = f"""
Pendulum-v1, SB3's architecture and batch (256-256 actor and critics, batch 256), one gradient
step per env step after {learning_starts:,} random steps, {args.steps:,} env steps per run, {args.repeats} runs each,
medians. Both libraries run on the same number of torch threads in a row (ours through
`torch_threads`). The bare loop runs the same agent's update on one fixed preallocated batch
(no env, replay sampling or logging; subnormal floats flushed to zero, as in training). "Of
ceiling while learning" is our env steps/s from step {learning_starts:,} to the end (one update per
step; from the wall times in the run's own metrics.csv) over the bare loop's updates/s: the target.
"Whole run" also charges the {learning_starts:,} random steps, counting the bare loop's random steps as
free. Both clocks cover training only, without set-up or model construction: SB3's its learn(), ours
the training loop up to the last finished episode (metrics.csv's wall time). Load average at the end:
{os.getloadavg()[0]:.1f}.

{THROUGHPUT_HEADER}
|---|---|---|---|---|---|---|---|
{chr(10).join(lines)}

{chr(10).join(verdicts)}

Reproduce: `{command}`.
"""
    write_section("TD3 and SAC throughput", body)
    print(body)


THROUGHPUT_HEADER = ("| algorithm | threads | rlcourse env steps/s | SB3 env steps/s | ratio | "
                     "bare loop updates/s | of ceiling while learning | of ceiling, whole run |")


def throughput_row(algo, threads, ours, learning, bare, theirs, steps, learning_starts) -> tuple[str, str]:
    """The table row and the verdict line of one (algorithm, threads) from its runs'
    env steps/s (ours over the whole run, ``learning`` from ``learning_starts`` on, and SB3's
    paired by repeat) and the bare loop's updates/s."""
    # While learning, one update per env step: the share of time spent on updates.
    while_learning = statistics.median(o / b for o, b in zip(learning, bare, strict=True))
    # The whole run, with the bare loop's updates/s over the same number of updates and the
    # random steps before learning_starts for free.
    bare_steps = [steps / ((steps - learning_starts) / b) for b in bare]
    whole_run = statistics.median(o / b for o, b in zip(ours, bare_steps, strict=True))
    head = f"| {algo.upper()} | {threads} | {statistics.median(ours):.0f} | "
    verdict = f"- {algo.upper()} on {on_threads(threads)}: "
    if theirs:
        ratio = statistics.median(o / t for o, t in zip(ours, theirs, strict=True))
        line = head + f"{statistics.median(theirs):.0f} | {ratio:.2f}× | "
        verdict += f"{ratio:.2f}× SB3 (target ≥ 1.3×: {'met' if ratio >= 1.3 else 'not met'}), "
    else:
        line = head + "— | — | "
    line += f"{statistics.median(bare):.0f} | {while_learning:.1%} | {whole_run:.1%} |"
    # One decimal: 84.9% must not read as the 85% it misses.
    verdict += (f"{while_learning:.1%} of the bare loop while learning (target ≥ 85%: "
                f"{'met' if while_learning >= 0.85 else 'not met'}; {whole_run:.1%} over the whole run).")
    return line, verdict


# --- overestimation -----------------------------------------------------------------------


def overestimation(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rlcourse.plotting import plot_value_estimates

    groups, gaps = {}, {}
    base = {**PENDULUM["td3"], "gamma": args.gamma, "eval_every": 2000, "value_every": 1000, "value_states": 10}
    for algo in ("ddpg", "td3"):
        runs = []
        for seed in range(args.seeds):
            run, total = run_rlcourse(algo, args.env, args.steps, seed, {**base, **dict(args.set)})
            runs.append(run)
            v = run.values
            print(algo, seed, f"{total:.0f}s", np.round(v["q_estimate"] - v["mc_return"], 1), flush=True)
        groups[algo.upper()] = runs
        # the mean gap over the second half of training, per seed
        gaps[algo] = [float(np.mean((r.values["q_estimate"] - r.values["mc_return"])[len(r.values["step"]) // 2:]))
                      for r in runs]
    fig, ax = plt.subplots(figsize=(7.5, 4.5), layout="constrained")
    plot_value_estimates(groups, ax=ax)
    ax.set_title(f"{args.env}: critic estimate Q(s, π(s)) vs Monte-Carlo value, {args.seeds} seeds, 95% CI")
    path = DOCS / "overestimation_td3.png"
    fig.savefig(path, dpi=110)
    from rlcourse import stats

    rows = []
    for algo, g in gaps.items():
        low, high = stats.bootstrap_ci(np.array(g), n_resamples=5000, seed=0)
        rows.append(f"| {algo.upper()} | {np.mean(g):+.1f} | [{low:+.1f}, {high:+.1f}] | "
                    f"{', '.join(f'{x:+.1f}' for x in g)} |")
    from rlcourse.common.values import default_horizon

    reproduce = f"--seeds {args.seeds} --steps {args.steps} --gamma {args.gamma}"
    body = f"""
Fujimoto et al. (2018), Figure 1, at a CPU budget: {args.env}, {args.steps:,} steps, {args.seeds} seeds each,
the same networks and settings (`benchmarks.continuous.PENDULUM`, γ = {args.gamma}; DDPG = TD3 with its
three changes off). Every 1,000 steps, on 10 fixed states: the critic's estimate Q₁(s, π(s)) and the
discounted Monte-Carlo return of the deterministic policy from the same restored MuJoCo states
({default_horizon(args.gamma)} steps, time limit ignored: `rlcourse.common.values`).

Why this task and γ: InvertedPendulum pays +1 per step, so every true value lies in
[0, 1/(1 − γ)] = [0, {1 / (1 - args.gamma):.0f}] and a critic that still lags behind a rising value errs *low*; an
estimate above the Monte-Carlo value is overestimation, not lag. With γ = 0.99 (the paper's)
neither critic converged within 20k steps here (both estimates stayed below the truth, DDPG's
less so); γ = {args.gamma} shortens the horizon enough for the critics to settle within the budget.
Pendulum-v1 was rejected: its rewards are negative, so a lagging critic (initialised near 0)
errs high and would look like overestimation.

Gap = estimate − Monte-Carlo value, averaged over the second half of training:

| agent | mean gap | 95% bootstrap CI | per seed |
|---|---|---|---|
{chr(10).join(rows)}

![value estimates](overestimation_td3.png)

DDPG's estimate ends above 1/(1 − γ) = {1 / (1 - args.gamma):.0f}, a value no state can have; TD3's stays below
the truth (clipped double Q errs low, as in the paper's figure).

Reproduce: `python -m benchmarks.continuous overestimation {reproduce}`.
"""
    write_section("Overestimation: DDPG vs TD3 value estimates", body)
    print(body)


# --- MuJoCo -------------------------------------------------------------------------------

# task -> (algorithm, steps, threshold, overrides). A task is an env id, or an env id and a
# ":label" for a second set of settings on the same env (its own table row).
MUJOCO_TARGETS = {
    # InvertedPendulum's 4-d state needs no 256-256 networks: the Pendulum-v1 settings reach
    # 1000 in about 20k steps at a quarter of the cost per update.
    "InvertedPendulum-v5": ("td3", 30_000, 1000.0, PENDULUM["td3"]),
    # At 256-256 and batch 256 two torch threads run an update 1.7x faster than one on a
    # 2-core machine (the products are large enough to split); see "TD3 and SAC throughput".
    # The TD3 paper starts HalfCheetah with 10,000 steps of uniformly random actions (1,000 on
    # the other tasks; Fujimoto et al. 2018, Sec. 6.1); with our default 1,000 a seed can stall
    # below 1000.
    "HalfCheetah-v5": ("td3", 100_000, 5000.0, {"torch_threads": 2, "learning_starts": 10_000}),
    # The paper's own settings (Sec. 6.1 and its appendix: 400-300 networks, Adam 1e-3 for both,
    # batch 100), which gave its curve's 5514 at 100k steps on HalfCheetah-v1.
    "HalfCheetah-v5:paper": ("td3", 100_000, 5000.0, {"torch_threads": 2, "learning_starts": 10_000,
                                                      "hidden": (400, 300), "actor_lr": 1e-3, "critic_lr": 1e-3,
                                                      "batch_size": 100}),
    "Hopper-v5": ("sac", 100_000, 1500.0, {"torch_threads": 2}),
    # RL-Zoo's SAC settings for Hopper (rl-baselines3-zoo, hyperparams/sac.yml: 10,000 random
    # steps) with SB3's initial temperature (ent_coef "auto" starts at 1); the rest is the same.
    "Hopper-v5:zoo": ("sac", 100_000, 1500.0, {"torch_threads": 2, "learning_starts": 10_000, "alpha": 1.0}),
    # The peer at the same settings: stable-baselines3's SAC with RL-Zoo's Hopper settings (10,000
    # random steps; SB3's defaults otherwise: 256-256, Adam 3e-4, batch 256, initial temperature 1),
    # evaluated like ours, to tell whether 100k steps is too few for 1500 or our SAC falls short.
    # A ":sb3" task's overrides are SB3 keyword arguments (plus torch_threads).
    "Hopper-v5:sb3": ("sac", 100_000, 1500.0, {"torch_threads": 2, "learning_starts": 10_000}),
}


# The wall-time target per seed, minutes (HalfCheetah only), by env id.
MUJOCO_WALL_LIMIT = {"HalfCheetah-v5": 15}


def env_of(task: str) -> str:
    """The env id of a MUJOCO_TARGETS key ("HalfCheetah-v5:paper" -> "HalfCheetah-v5")."""
    return task.split(":")[0]


MUJOCO_HEADER = ("| task | agent | overrides | steps | target | seeds reaching it | median first step there | "
                 "mean final eval | per seed: final eval (first step at target) | median wall per seed | measured |\n"
                 "|---|---|---|---|---|---|---|---|---|---|---|")


def median_step(crossings) -> str:
    reached = [c[0] for c in crossings if c is not None]
    return f"{statistics.median(reached):,.0f}" if reached else "—"


def earlier_rows(section: str, header: str, skip) -> list[str]:
    """Table rows of the section ``## section`` of docs/benchmarks.md under ``header`` whose
    first cell is not in ``skip``: a run of some tasks keeps the others' earlier results."""
    from benchmarks.common import RESULTS

    text = RESULTS.read_text() if RESULTS.exists() else ""
    start = text.find(f"## {section}\n")
    if start == -1 or header not in text[start:]:
        return []
    table = text[text.index(header, start) + len(header):].lstrip("\n")
    rows = []
    for line in table.splitlines():
        if not line.startswith("|"):
            break
        if line.split("|")[1].strip() not in skip:
            rows.append(line)
    return rows


def runs_sb3(task: str) -> bool:
    """Whether a MUJOCO_TARGETS task is the stable-baselines3 peer rather than rlcourse."""
    return task.endswith(":sb3")


def agent_name(task: str) -> str:
    algo = MUJOCO_TARGETS[task][0].upper()
    return f"SB3 {algo}" if runs_sb3(task) else algo


def task_overrides(task: str, jobs: int) -> dict:
    """The config overrides a seed of ``task`` runs with. Seeds run side by side (``jobs`` > 1)
    get one torch thread each, so that two of them do not oversubscribe a 2-core machine."""
    over = MUJOCO_TARGETS[task][3]
    return {**over, "torch_threads": 1} if jobs > 1 else dict(over)


def mujoco_job(task: str, seed: int, jobs: int) -> tuple:
    """One seed of a MUJOCO_TARGETS task: (final evaluation, first step and wall at the
    target or None, wall seconds of the whole run)."""
    algo, steps, threshold, _ = MUJOCO_TARGETS[task]
    if runs_sb3(task):
        hp = task_overrides(task, jobs)
        threads = hp.pop("torch_threads", 1)
        at, returns, wall, total = run_sb3(algo, env_of(task), steps, seed, hp, eval_every=5000, eval_episodes=5,
                                           threads=threads)
        return float(returns[-1]), first_crossing(at, returns, wall, threshold), total
    run, total = run_rlcourse(algo, env_of(task), steps, seed,
                              {"eval_every": 5000, "eval_episodes": 5, **task_overrides(task, jobs)})
    e = run.eval
    return float(e["eval_return"][-1]), first_crossing(e["step"], e["eval_return"], e["wall_time"], threshold), total


def mujoco(args) -> None:
    kept = earlier_rows("TD3 and SAC on MuJoCo", MUJOCO_HEADER, set(args.tasks))
    done: dict[str, dict[int, tuple]] = {}  # task -> seed -> (final eval, crossing, wall seconds)

    def finished(task, seed, result):
        done[task][seed] = result
        print(task, seed, result[0], result[1], f"{result[2]:.0f}s", flush=True)
        # After every seed: a run stopped part way (a seed takes up to half an hour) keeps
        # the seeds it finished, marked as such.
        write_section("TD3 and SAC on MuJoCo", mujoco_body(args, done, kept))

    for task in args.tasks:
        done[task] = {}
        if args.jobs == 1:
            for seed in range(args.seeds):
                finished(task, seed, mujoco_job(task, seed, 1))
            continue
        with ProcessPoolExecutor(args.jobs, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(mujoco_job, task, seed, args.jobs): seed for seed in range(args.seeds)}
            for future in as_completed(futures):
                finished(task, futures[future], future.result())
    print(mujoco_body(args, done, kept))


def mujoco_body(args, done, kept) -> str:
    """The section "TD3 and SAC on MuJoCo" for the seeds in ``done`` (written at once)."""
    rows, verdicts = [], []
    measured = f"{_dt.date.today():%Y-%m-%d}, {cpu_name()}"  # a row of another run keeps its own
    for task, by_seed in done.items():
        if not by_seed:
            continue
        _, steps, threshold, _ = MUJOCO_TARGETS[task]
        finals, crossings, totals = zip(*(by_seed[seed] for seed in sorted(by_seed)), strict=True)
        over = task_overrides(task, args.jobs)
        partial = f" (of {args.seeds} planned; the run stopped)" if len(finals) < args.seeds else ""
        per_seed = ", ".join(f"{f:.0f}" + (f" (first at {c[0]:,})" if c else "")
                             for f, c in zip(finals, crossings, strict=True))
        rows.append(f"| {task} | {agent_name(task)} | {over or 'none'} | {steps:,} | {threshold:.0f} | "
                    f"{sum(c is not None for c in crossings)}/{len(finals)}{partial} | {median_step(crossings)} | "
                    f"{np.mean(finals):.0f} | {per_seed} | {statistics.median(totals) / 60:.1f} min | {measured} |")
        verdict = (f"- {task} ({agent_name(task)}): mean final evaluation {np.mean(finals):.0f} at {steps:,} steps "
                   f"over {len(finals)} seed{'s' * (len(finals) > 1)} (target ≥ {threshold:.0f}: "
                   f"{'met' if np.mean(finals) >= threshold else 'not met'})")
        if env_of(task) in MUJOCO_WALL_LIMIT:
            limit = MUJOCO_WALL_LIMIT[env_of(task)]
            verdict += (f"; median wall time per seed {statistics.median(totals) / 60:.1f} min (target ≤ {limit} "
                        f"min: {'met' if statistics.median(totals) <= 60 * limit else 'not met'})")
        verdicts.append(verdict + ".")
    missing = [f"{task} ({agent_name(task)}, ≥ {threshold:.0f} at {steps:,} steps)"
               for task, (_, steps, threshold, _) in MUJOCO_TARGETS.items()
               if not done.get(task) and not any(r.startswith(f"| {task} |") for r in kept)]
    not_run = f"\nNot run yet: {'; '.join(missing)}.\n" if missing else ""
    earlier = (f"\nRows for {', '.join(r.split('|')[1].strip() for r in kept)} are from earlier runs of this "
               "benchmark (kept when a run covers other tasks), measured when and where their last column says.\n"
               if kept else "")
    seeds_how = ("Seeds one after another" if args.jobs == 1 else
                 f"Seeds {args.jobs} at a time, one torch thread and one core each, so their wall times include "
                 "some contention")
    command = (f"python -m benchmarks.continuous mujoco --seeds {args.seeds} --jobs {args.jobs} "
               f"--tasks {' '.join(args.tasks)}")
    return f"""
MuJoCo v5, rlcourse defaults (256-256, Adam 3e-4, batch 256, 1,000 random steps) with the
overrides in the table (torch threads: 1 unless `torch_threads` says otherwise), deterministic
evaluation every 5,000 steps (5 episodes). "Reaching it" = an evaluation at or above the target
by the step budget. A task labelled `:sb3` is stable-baselines3 with the overrides as its keyword
arguments, evaluated the same way. {seeds_how}; load average when this was written
{os.getloadavg()[0]:.1f}.

{MUJOCO_HEADER}
{chr(10).join(rows + kept)}
{not_run}{earlier}
{chr(10).join(verdicts)}

Reproduce: `{command}`.
"""


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="part", required=True)
    p = sub.add_parser("pendulum")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--sb3-seeds", type=int, default=1)
    p.add_argument("--steps", type=int, default=20_000)
    p.set_defaults(fn=pendulum)
    p = sub.add_parser("throughput")
    p.add_argument("--steps", type=int, default=3_000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to compare at")
    p.set_defaults(fn=throughput)
    p = sub.add_parser("overestimation")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--env", default="InvertedPendulum-v5")
    p.add_argument("--gamma", type=float, default=0.95)
    p.add_argument("--set", nargs="*", default=[], type=lambda kv: tuple(kv.split("=", 1)))
    p.set_defaults(fn=overestimation)
    p = sub.add_parser("mujoco")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--tasks", nargs="+", default=list(MUJOCO_TARGETS), choices=list(MUJOCO_TARGETS))
    p.add_argument("--jobs", type=int, default=1, help="seeds in parallel, one torch thread each")
    p.set_defaults(fn=mujoco)
    args = parser.parse_args(argv)
    args.fn(args)


if __name__ == "__main__":
    main()
