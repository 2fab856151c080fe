"""Sim-to-real: does a domain-randomised PPO policy hold up where the nominal one fails?

Per seed, two PPO policies with the same settings and budget: *nominal*, trained on
``rlcourse/CartPoleVariable-v0`` as built (CartPole-v1: pole half-length 0.5 m), and *randomized*,
trained with the half-length drawn anew at every reset (``randomize={"length": RANGE}``, as
``rlcourse train ppo --env rlcourse/CartPoleVariable-v0 --randomize length=...``). Both use
rlcourse.tuned's settings for that env id. Every policy is evaluated greedily with fixed episode
seeds (:func:`rlcourse.evaluate.evaluate_across`, seed 0) at each half-length of a log-spaced grid
over the range (plus the nominal 0.5) and on the "real robot" ``rlcourse/CartPoleReal-v0``.

The claim checked: the randomised policy's worst case over the grid is above the
nominal policy's, with a 95% bootstrap CI of the difference (over seeds) that excludes 0, while
the nominal policy loses at least half its return somewhere in the range. Also reported: the
price of robustness, the nominal policy's return minus the randomised one's at half-length 0.5.

The recipe (rlcourse.tuned's entry for the env id and the budget), chosen on seeds 10–19, not the
seeds reported: with RL Zoo's CartPole-v1 settings (rlcourse.tuned's for CartPole-v1), 100,000 steps
left 3 of 5 randomised policies balancing the pole but letting the cart run off the track (returns
of 110–280 at every length); standardised observations and γ = 0.99 made them balance and stay on
the track, and 200,000 steps rather than 100,000 kept every one of 10 screening seeds at 365 or
more everywhere. The same settings make most *nominal* policies hold 500 over half-lengths 0.1–1.0 m
too, so a range ending at 1.0 m shows little gap for them: the range is 0.1–4.0 m, where the nominal
policy falls within a few dozen steps at the long end. (With RL Zoo's settings the nominal policy
falls at 1.0 m already.)

    python -m benchmarks.sim_to_real [--seeds 5] [--steps 200000] [--episodes 20] [--jobs 2]
    python -m benchmarks.sim_to_real --quick --docs /tmp/s2r   # seconds: a smoke test of the pipeline

Writes docs/data/sim_to_real_across.csv (what lesson 11 plots; its first line is the command that
made it), docs/sim_to_real_robustness.png and the section "Sim-to-real: ..." of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import csv
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

import benchmarks.common as common

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
CSV_NAME = Path("data") / "sim_to_real_across.csv"
FIGURE_NAME = "sim_to_real_robustness.png"
SECTION = "Sim-to-real: PPO on cart-poles of varied pole length, nominal vs domain-randomised"

ENV = "rlcourse/CartPoleVariable-v0"
ROBOT = "rlcourse/CartPoleReal-v0"
PARAMETER = "length"  # the pole's half-length (m), gymnasium's name
NOMINAL = 0.5  # CartPole-v1's half-length
RANGE = (0.1, 4.0, "log")  # randomised over in training, and the evaluation grid's span
GRID_POINTS = 9  # log-spaced over RANGE; the nominal value is added
POLICIES = ("nominal", "randomized")
COLUMNS = ("policy", "seed", "parameter", "value", "mean_return", "episodes")
ROBOT_PARAMETER = "real_robot"
LOSS_FRACTION = 0.5  # the nominal policy must lose at least this share of its return somewhere
CI_RESAMPLES = 10_000
CI_SEED = 0


def grid(points: int = GRID_POINTS, span: Sequence = RANGE) -> list[float]:
    """``points`` log-spaced half-lengths over ``span`` and the nominal one, sorted, rounded to 4 digits."""
    return sorted({*np.round(np.geomspace(span[0], span[1], points), 4).tolist(), NOMINAL})


def train_and_evaluate(policy: str, seed: int, steps: int, episodes: int, values: Sequence[float]) -> dict:
    """Train one policy (``policy`` in POLICIES) and evaluate it on the grid and the robot; its CSV rows."""
    import gymnasium as gym

    import rlcourse
    from rlcourse.evaluate import evaluate_across, evaluate_policy
    from rlcourse.run import load_agent

    kwargs = {"randomize": {PARAMETER: list(RANGE)}} if policy == "randomized" else {}
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"bench-s2r-{policy}-") as out:
        rlcourse.train("ppo", gym.make(ENV, **kwargs), steps, seed=seed, out=out, progress=False)
        agent = load_agent(out, ENV)
    trained = time.perf_counter()
    across = evaluate_across(agent, {PARAMETER: list(values)}, env=ENV, n_episodes=episodes, seed=0)
    robot = evaluate_policy(agent, ROBOT, n_episodes=episodes, seed=0)
    rows = [{"policy": policy, "seed": seed, "parameter": PARAMETER, "value": point[PARAMETER],
             "mean_return": evaluation.mean, "episodes": episodes}
            for point, evaluation in zip(across.points, across.evaluations, strict=True)]
    rows.append({"policy": policy, "seed": seed, "parameter": ROBOT_PARAMETER, "value": None,
                 "mean_return": robot.mean, "episodes": episodes})
    return {"rows": rows, "train_s": trained - start, "eval_s": time.perf_counter() - trained}


# --- the CSV ------------------------------------------------------------------------------------------


def write_csv(path: Path, rows: Iterable[Mapping], command: str) -> Path:
    """The rows, COLUMNS in order, after a first line ``# made by: COMMAND``; an empty value for the robot."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        f.write(f"# made by: {command}\n")
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(COLUMNS)
        for row in rows:
            value = "" if row["value"] is None else f"{float(row['value']):.4g}"
            writer.writerow([row["policy"], int(row["seed"]), row["parameter"], value,
                             f"{float(row['mean_return']):.2f}", int(row["episodes"])])
    return path


def read_csv(path: Path) -> list[dict]:
    """The rows of :func:`write_csv`'s file, typed (``value`` None on the robot's rows); comment lines skipped."""
    with Path(path).open(newline="") as f:
        reader = csv.DictReader(line for line in f if not line.startswith("#"))
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise ValueError(f"{path}: columns {reader.fieldnames}, expected {list(COLUMNS)}")
        return [{"policy": r["policy"], "seed": int(r["seed"]), "parameter": r["parameter"],
                 "value": float(r["value"]) if r["value"] else None, "mean_return": float(r["mean_return"]),
                 "episodes": int(r["episodes"])} for r in reader]


# --- the statistics --------------------------------------------------------------------------------------


def summarize(rows: Sequence[Mapping], nominal: float = NOMINAL, n_resamples: int = CI_RESAMPLES,
              seed: int = CI_SEED) -> dict:
    """Everything the section reports, from the CSV's rows.

    ``table[policy][value]`` (a grid value, or ROBOT_PARAMETER): (mean over seeds of the per-seed mean
    return, 95% percentile-bootstrap CI of that mean, rlcourse.stats.bootstrap_ci); ``worst[policy]``:
    {seed: (worst per-seed mean return over the grid, the value where it is)}; ``worst_diff``: the mean
    randomised worst case minus the mean nominal one and its 95% CI (rlcourse.stats.bootstrap_diff_ci,
    seeds resampled within each policy); ``price``: the same for nominal minus randomised at ``nominal``;
    ``loss``: the nominal policy's smallest mean return over the grid as a share of its mean at
    ``nominal``, lost (1 − min/at-nominal), and where."""
    from rlcourse import stats

    def ci(x) -> tuple[float, float]:
        x = np.asarray(x, dtype=float)
        return (float(x[0]), float(x[0])) if x.size < 2 else stats.bootstrap_ci(x, n_resamples=n_resamples,
                                                                                 seed=seed)

    def diff_ci(a, b) -> tuple[float, float]:
        return stats.bootstrap_diff_ci(a, b, n_resamples=n_resamples, seed=seed)

    per: dict[str, dict[object, dict[int, float]]] = {p: {} for p in POLICIES}
    for row in rows:
        key = ROBOT_PARAMETER if row["parameter"] == ROBOT_PARAMETER else float(row["value"])
        per[row["policy"]].setdefault(key, {})[int(row["seed"])] = float(row["mean_return"])
    values = sorted(v for v in per["nominal"] if v != ROBOT_PARAMETER)
    table = {p: {key: (float(np.mean(list(by_seed.values()))), ci(list(by_seed.values())))
                 for key, by_seed in per[p].items()} for p in POLICIES}
    worst = {}
    for p in POLICIES:
        seeds = sorted(per[p][values[0]])
        worst[p] = {s: min((per[p][v][s], v) for v in values) for s in seeds}
    worst_scores = {p: np.array([w[0] for w in worst[p].values()]) for p in POLICIES}
    difference = float(worst_scores["randomized"].mean() - worst_scores["nominal"].mean())
    at_nominal = {p: np.array([per[p][nominal][s] for s in sorted(per[p][nominal])]) for p in POLICIES}
    price = float(at_nominal["nominal"].mean() - at_nominal["randomized"].mean())
    curve = {v: table["nominal"][v][0] for v in values}
    lowest = min(values, key=curve.get)
    return {
        "values": values, "table": table, "worst": worst,
        "worst_diff": (difference, diff_ci(worst_scores["randomized"], worst_scores["nominal"])),
        "price": (price, diff_ci(at_nominal["nominal"], at_nominal["randomized"])),
        "loss": (1.0 - curve[lowest] / curve[nominal] if curve[nominal] else 0.0, lowest),
    }


# --- the figure and the section ------------------------------------------------------------------------


def plot(rows: Sequence[Mapping], summary: dict, path: Path, title: str) -> Path:
    """Return against half-length (log x), mean over seeds with its 95% CI band and thin per-seed lines, for
    both policies; beside it, the robot: per-seed returns, mean and CI."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.4), layout="constrained")
    ax, robot_ax = fig.subplots(1, 2, width_ratios=(3.2, 1), sharey=True)
    values = summary["values"]
    for i, policy in enumerate(POLICIES):
        color = f"C{i}"
        for s in sorted({int(r["seed"]) for r in rows if r["policy"] == policy}):
            mine = sorted((float(r["value"]), float(r["mean_return"])) for r in rows
                          if r["policy"] == policy and r["seed"] == s and r["parameter"] == PARAMETER)
            ax.plot(*zip(*mine, strict=True), color=color, alpha=0.25, linewidth=0.8)
        means = [summary["table"][policy][v][0] for v in values]
        ax.plot(values, means, "o-", color=color, linewidth=2, label=f"{policy} (mean over seeds)")
        ax.fill_between(values, [summary["table"][policy][v][1][0] for v in values],
                        [summary["table"][policy][v][1][1] for v in values], color=color, alpha=0.2, linewidth=0)
        robot = [float(r["mean_return"]) for r in rows if r["policy"] == policy and r["parameter"] == ROBOT_PARAMETER]
        mean, (low, high) = summary["table"][policy][ROBOT_PARAMETER]
        robot_ax.scatter(np.full(len(robot), i) + np.linspace(-0.12, 0.12, len(robot)), robot, color=color,
                         alpha=0.5, s=14)
        robot_ax.errorbar([i], [mean], yerr=[[mean - low], [high - mean]], fmt="s", color=color, capsize=6,
                          markersize=8)
    ax.plot([], [], color="grey", alpha=0.5, linewidth=0.8, label="one seed each (thin)")
    ax.fill_between([], [], [], color="grey", alpha=0.2, linewidth=0, label="95% bootstrap CI over seeds")
    ax.axvline(NOMINAL, color="grey", linestyle="--", label=f"nominal half-length {NOMINAL:g} m")
    ax.set_xscale("log")
    ax.set_xticks(values, [f"{v:.3g}" for v in values], minor=False)
    ax.minorticks_off()
    episodes = int(rows[0]["episodes"])
    ax.set(xlabel="pole half-length (m), log scale", ylabel=f"mean return ({episodes} greedy episodes per seed)",
           title=title)
    ax.set_ylim(0, 520)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    robot_ax.set_xticks(range(len(POLICIES)), POLICIES)
    robot_ax.set_xlim(-0.6, len(POLICIES) - 0.4)
    robot_ax.set_title("'real robot'\n(rlcourse/CartPoleReal-v0)")
    robot_ax.grid(alpha=0.3, axis="y")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def _interval(mean: float, ci: tuple[float, float]) -> str:
    return f"{mean:.0f} [{ci[0]:.0f}, {ci[1]:.0f}]"


def section(summary: dict, settings: dict, command: str, csv_link: str, figure_link: str) -> str:
    """The section's markdown (write_section adds the machine and the date)."""
    table, values = summary["table"], summary["values"]
    n_seeds = len(summary["worst"]["nominal"])
    rows = [f"| {v:.4g}{' (nominal)' if v == NOMINAL else ''} | {_interval(*table['nominal'][v])} | "
            f"{_interval(*table['randomized'][v])} |" for v in values]
    rows.append(f"| real robot | {_interval(*table['nominal'][ROBOT_PARAMETER])} | "
                f"{_interval(*table['randomized'][ROBOT_PARAMETER])} |")
    worst_rows = [f"| {s} | {summary['worst']['nominal'][s][0]:.0f} at {summary['worst']['nominal'][s][1]:.4g} | "
                  f"{summary['worst']['randomized'][s][0]:.0f} at {summary['worst']['randomized'][s][1]:.4g} |"
                  for s in sorted(summary["worst"]["nominal"])]
    difference, (low, high) = summary["worst_diff"]
    price, (price_low, price_high) = summary["price"]
    loss, where = summary["loss"]
    verdict = ("the CI excludes 0: the claim holds" if low > 0 else
               "the CI does not exclude 0: the claim is not shown")
    lost = loss >= LOSS_FRACTION
    scale = "log-uniform" if RANGE[2] == "log" else "uniform"
    processes = f"{settings['jobs']} process{'es' if settings['jobs'] > 1 else ''}"
    return f"""
PPO on `{ENV}`, {settings['steps']:,} env steps per policy, seeds 0–{n_seeds - 1}, the same settings
for both policies: rlcourse.tuned's for this env id, {settings['recipe']}.
*nominal*: trained at half-length {NOMINAL:g} m (CartPole-v1's pole). *randomized*: trained with the
half-length drawn at every reset, {scale} over {RANGE[0]:g}–{RANGE[1]:g} m
(`--randomize {PARAMETER}={RANGE[0]:g}:{RANGE[1]:g}{':log' if RANGE[2] == 'log' else ''}`). Each policy is
evaluated greedily, {settings['episodes']} episodes per point from fixed seeds (the same initial states
at every point), at each half-length of the grid and on the "real robot" `{ROBOT}` (other masses,
length and force, friction, a one-step actuation delay, sensor noise). Cells: mean over seeds of the
per-seed mean return [95% percentile-bootstrap CI over seeds] (rlcourse.stats, {CI_RESAMPLES:,} resamples).

| half-length (m) | nominal | randomized |
|---|---|---|
{chr(10).join(rows)}

Worst case over the grid, per seed (mean return, at half-length):

| seed | nominal | randomized |
|---|---|---|
{chr(10).join(worst_rows)}

- **Worst case, randomized − nominal: {difference:+.0f} (95% CI {low:+.0f} to {high:+.0f})**, seeds
  resampled within each policy: {verdict}.
- The nominal policy's mean return falls to {1 - loss:.0%} of its value at {NOMINAL:g} m at half-length
  {where:.4g} m (a loss of {loss:.0%}; the lesson needs ≥ {LOSS_FRACTION:.0%}: {'met' if lost else 'not met'}).
- **Price of robustness** at the nominal {NOMINAL:g} m, nominal − randomized:
  {price:+.0f} (95% CI {price_low:+.0f} to {price_high:+.0f}).
- Compute: {settings['train_cpu_s'] / 60:.1f} process-minutes of training and {settings['eval_cpu_s'] / 60:.1f}
  of evaluation; {settings['wall_s'] / 60:.1f} min wall time with {processes}, one torch thread each.

![return against pole half-length]({figure_link})

Data, one row per policy, seed and grid point and a `real_robot` row per policy and seed:
[{csv_link}]({csv_link}). Reproduce: `{command}`.
"""


@contextmanager
def results_file(path: Path):
    """benchmarks.common.write_section writes to ``path`` for the duration."""
    saved = common.RESULTS
    common.RESULTS = path
    try:
        yield
    finally:
        common.RESULTS = saved


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="seeds per policy (0..N-1; default 5)")
    parser.add_argument("--steps", type=int, default=200_000, help="env steps per policy (default 200,000)")
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per grid point (default 20)")
    parser.add_argument("--points", type=int, default=GRID_POINTS, help="log-spaced grid points (nominal added)")
    parser.add_argument("--jobs", type=int, default=2, choices=(1, 2), help="parallel processes (at most 2)")
    parser.add_argument("--quick", action="store_true",
                        help="2 seeds, 1,000 steps, 2 episodes, 3 grid points: seconds, for the test; writes "
                             "under --docs (default benchmarks/_out/sim_to_real_quick), never into docs/")
    parser.add_argument("--docs", type=Path, default=None,
                        help="folder for benchmarks.md, the figure and data/ (default docs/)")
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds, args.steps, args.episodes, args.points = 2, 1_000, 2, 3
    if args.seeds < 2:
        parser.error("--seeds must be at least 2 (a CI over seeds needs two)")
    docs = args.docs or (ROOT / "benchmarks" / "_out" / "sim_to_real_quick" if args.quick else DOCS)
    command = ("python -m benchmarks.sim_to_real --quick" if args.quick else
               f"python -m benchmarks.sim_to_real --seeds {args.seeds} --steps {args.steps} "
               f"--episodes {args.episodes} --points {args.points} --jobs {args.jobs}")

    from rlcourse.tuned import tuned_settings

    values = grid(args.points)
    jobs = [(policy, seed, args.steps, args.episodes, values) for seed in range(args.seeds) for policy in POLICIES]
    start = time.perf_counter()
    results = common.map_jobs(train_and_evaluate, jobs, args.jobs)
    wall = time.perf_counter() - start
    rows = [row for result in results for row in result["rows"]]
    csv_path = write_csv(docs / CSV_NAME, rows, command)
    rows = read_csv(csv_path)  # the section and the figure report what the CSV holds
    summary = summarize(rows)
    plot(rows, summary, docs / FIGURE_NAME,
                  f"PPO, {args.steps:,} steps, {args.seeds} seeds: return across pole half-length")
    tuned = tuned_settings("ppo", ENV)
    recipe = ", ".join(f"{k} {v}" for k, v in tuned[0].items()) if tuned else "PPO defaults"
    settings = {"steps": args.steps, "episodes": args.episodes, "jobs": args.jobs, "wall_s": wall, "recipe": recipe,
                "train_cpu_s": sum(r["train_s"] for r in results), "eval_cpu_s": sum(r["eval_s"] for r in results)}
    body = section(summary, settings, command, CSV_NAME.as_posix(), FIGURE_NAME)
    with results_file(docs / "benchmarks.md"):
        common.write_section(SECTION, body)
    print(body)


if __name__ == "__main__":
    main()
