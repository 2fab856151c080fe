"""rlcourse compare: metrics by hand, a known difference, the false-positive rate, hyperparameter warnings,
curves that end at the table's numbers, several groups and tasks, CLI."""

from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from rlcourse import cli
from rlcourse.common.runs import RunDir
from rlcourse.compare import (
    METRICS,
    CompareError,
    Group,
    compare,
    compare_folders,
    compare_groups,
    hyperparameter_warnings,
    learning_curve,
    load_group,
    metric_curve,
    run_score,
)
from rlcourse.dqn import DQNConfig
from rlcourse.run import Run, make_config

HYPER = make_config("dqn").to_dict()


def make_config_dict(seed, algo="dqn", env_id="CartPole-v1", total_steps=1000, **hyper):
    base = {**HYPER, "double": algo == "ddqn"}
    return {"algo": algo, "env_id": env_id, "seed": seed, "total_steps": total_steps,
            "hyperparameters": {**base, **hyper}}


def curve(level, rng, total_steps=1000, every=50):
    """Episodes ending every ``every`` steps; return rises linearly to ``level`` plus noise."""
    steps = np.arange(every, total_steps + 1, every)
    returns = level * steps / total_steps + rng.normal(0, 1, steps.size)
    return steps, returns


def write_run(path, seed, level, rng, finished=True, eval_return=None, **config_kwargs):
    config = make_config_dict(seed, **config_kwargs)
    run = RunDir(path, config, [])
    steps, returns = curve(level, rng, config["total_steps"])
    for s, r in zip(steps, returns, strict=True):
        run.metrics.write({"step": int(s), "episode_return": float(r), "episode_length": 50, "wall_time": 0.0})
    if eval_return is not None:
        run.eval.write({"step": config["total_steps"], "eval_return": float(eval_return), "wall_time": 0.0})
    if finished:
        run.finish({"steps": config["total_steps"]})
    else:
        run.close()
    return path


def write_group(folder, levels, seed0=0, **config_kwargs):
    rng = np.random.default_rng(abs(hash(str(folder))) % 2**32)
    for i, level in enumerate(levels):
        write_run(Path(folder) / f"seed_{seed0 + i}", seed0 + i, level, rng, eval_return=level, **config_kwargs)
    return Path(folder)


def memory_run(name, steps, returns, eval_steps=(), eval_returns=(), **config_kwargs):
    config = {**make_config_dict(int(name.split("_")[-1]) if name[-1].isdigit() else 0, **config_kwargs),
              "finished": True}
    return Run(Path(name), config, {"step": np.asarray(steps, float), "episode_return": np.asarray(returns, float)},
               {"step": np.asarray(eval_steps, float), "eval_return": np.asarray(eval_returns, float)})


def memory_group(name, configs, seed0=0):
    """A group of in-memory runs, one per dict of config keyword arguments."""
    runs = [memory_run(f"seed_{seed0 + i}", [500, 1000], [1.0, 2.0], **kw) for i, kw in enumerate(configs)]
    return Group(name=name, path=Path(name), runs=runs)


def test_metrics_by_hand():
    run = memory_run("seed_0", [100, 300, 920, 960, 1000], [0.0, 4.0, 6.0, 8.0, 10.0], [500, 1000], [3.0, 7.5])
    assert run_score(run, "final") == pytest.approx((6.0 + 8.0 + 10.0) / 3)  # steps > 900 of 1000
    area = 0.5 * (0 + 4) * 200 + 0.5 * (4 + 6) * 620 + 0.5 * (6 + 8) * 40 + 0.5 * (8 + 10) * 40
    assert run_score(run, "auc") == pytest.approx(area / 900)
    assert run_score(run, "eval") == 7.5
    # No episode ends in the last 10%: the last finished episode counts.
    long = memory_run("seed_0", [100, 500], [1.0, 5.0])
    assert run_score(long, "final") == 5.0
    assert run_score(memory_run("seed_0", [400], [3.0]), "auc") == 3.0
    with pytest.raises(CompareError, match="no evaluation"):
        run_score(long, "eval")
    with pytest.raises(CompareError, match="unknown metric"):
        run_score(run, "best")
    steps, smoothed = learning_curve(run, smooth=2)
    np.testing.assert_allclose(smoothed, [0.0, 2.0, 5.0, 7.0, 9.0])
    np.testing.assert_array_equal(steps, [100, 300, 920, 960, 1000])


def test_known_difference_is_found(tmp_path):
    a = write_group(tmp_path / "lr_high", [100, 104, 96, 101, 99], learning_rate=1e-3)
    b = write_group(tmp_path / "lr_low", [60, 63, 58, 61, 57], learning_rate=3e-4)
    report = tmp_path / "report"
    result = compare(a, b, metric="final", out=report, n_resamples=2000)
    assert result.a.n == result.b.n == 5
    assert result.difference == pytest.approx(result.a.mean - result.b.mean)
    assert result.difference > 30 and result.difference_ci[0] > 0
    assert result.pvalue < 1e-4
    assert result.prob_improvement == 1.0
    assert result.a.ci[0] < result.a.mean < result.a.ci[1]
    assert result.seeds_needed == 2 and result.power > 0.99
    assert result.compared == ["learning_rate: lr_high=0.001, lr_low=0.0003"] and result.warnings == []
    # The statistics are rlcourse.stats / scipy on the per-run scores.
    scores_a = [run_score(r, "final") for r in load_group(a).runs]
    scores_b = [run_score(r, "final") for r in load_group(b).runs]
    assert result.welch.pvalue == pytest.approx(scipy.stats.ttest_ind(scores_a, scores_b, equal_var=False).pvalue)
    markdown = (report / "report.md").read_text()
    assert "| lr_high | 5 |" in markdown and "Welch t" in markdown and "![learning curves](curves.png)" in markdown
    assert (report / "curves.png").stat().st_size > 10_000
    # Every metric sees it.
    for metric in METRICS:
        assert compare(a, b, metric=metric, n_resamples=500).pvalue < 1e-3


def test_same_distribution_is_not_fooled_at_the_stated_rate():
    """Henderson et al. / Colas et al.: split identical algorithms into 5 vs 5 seeds, many times."""
    rng = np.random.default_rng(2018)
    trials, alpha = 200, 0.05
    rejections = excluded_zero = 0
    p_improvement = []
    for _ in range(trials):
        groups = []
        for name in ("A", "B"):
            runs = []
            for seed in range(5):
                level = rng.normal(200, 30)  # the seed-to-seed spread of one algorithm
                steps, returns = curve(level, rng)
                runs.append(memory_run(f"seed_{seed}", steps, returns))
            groups.append(Group(name=name, path=Path(name), runs=runs))
        result = compare_groups(*groups, metric="final", n_resamples=500, seed=rng)
        rejections += result.pvalue < alpha
        excluded_zero += result.difference_ci[0] > 0 or result.difference_ci[1] < 0
        p_improvement.append(result.prob_improvement)
    rate = rejections / trials
    tolerance = 3 * np.sqrt(alpha * (1 - alpha) / trials)  # 3 binomial standard deviations
    assert abs(rate - alpha) <= tolerance, rate
    assert abs(np.mean(p_improvement) - 0.5) < 0.05
    # The percentile bootstrap with 5 seeds is known to be too liberal (Colas et al. 2018): not fewer
    # false positives than Welch, and not absurdly many.
    assert rate <= excluded_zero / trials <= 0.25


def test_hyperparameter_warnings():
    # One setting differs between the groups: that is the comparison, no warning.
    compared, warnings = hyperparameter_warnings(
        memory_group("A", [{"learning_rate": 1e-3}] * 3), memory_group("B", [{"learning_rate": 3e-4}] * 3))
    assert compared == ["learning_rate: A=0.001, B=0.0003"] and warnings == []
    # Two differ: the effect cannot be pinned on one.
    _, warnings = hyperparameter_warnings(
        memory_group("A", [{"learning_rate": 1e-3, "batch_size": 64}] * 2),
        memory_group("B", [{"learning_rate": 3e-4, "batch_size": 32}] * 2))
    assert len(warnings) == 1
    assert "2 settings" in warnings[0] and "batch_size: A=64, B=32" in warnings[0]
    assert "learning_rate: A=0.001, B=0.0003" in warnings[0]
    # A setting varies within a group: listed with its runs.
    _, warnings = hyperparameter_warnings(
        memory_group("A", [{"gamma": 0.99}, {"gamma": 0.99}, {"gamma": 0.9}]), memory_group("B", [{}] * 2, seed0=5))
    assert warnings == ["gamma varies within A: 0.99 (seed_0, seed_1); 0.9 (seed_2)"]
    # Different env or budget.
    _, warnings = hyperparameter_warnings(
        memory_group("A", [{"env_id": "CartPole-v1", "total_steps": 1000}] * 2),
        memory_group("B", [{"env_id": "Acrobot-v1", "total_steps": 2000}] * 2))
    assert any("different environments" in w and "A=CartPole-v1, B=Acrobot-v1" in w for w in warnings)
    assert any("different numbers of steps" in w and "A=1000, B=2000" in w for w in warnings)
    # dqn vs ddqn: the algorithm and the setting it fixes (double) are one comparison...
    dqn = [{"algo": "dqn", "double": False}] * 2
    compared, warnings = hyperparameter_warnings(memory_group("A", dqn),
                                                 memory_group("B", [{"algo": "ddqn", "double": True}] * 2))
    assert warnings == [] and any(c.startswith("algo: A=dqn, B=ddqn") for c in compared)
    # ... but a learning rate that changed too is a confound.
    _, warnings = hyperparameter_warnings(
        memory_group("A", dqn), memory_group("B", [{"algo": "ddqn", "double": True, "learning_rate": 1e-4}] * 2))
    assert len(warnings) == 1 and "besides the algorithm" in warnings[0] and "learning_rate" in warnings[0]
    # Settings that cannot change a result are ignored; identical settings with shared seeds are copies.
    compared, warnings = hyperparameter_warnings(
        memory_group("A", [{"checkpoint_every": 100}] * 2), memory_group("B", [{"checkpoint_every": 500}] * 2))
    assert compared == [] and len(warnings) == 1 and "copies" in warnings[0]


def test_refuses_groups_of_fewer_than_two_finished_runs(tmp_path, capsys):
    good = write_group(tmp_path / "good", [10, 11, 12])
    few = tmp_path / "few"
    rng = np.random.default_rng(0)
    write_run(few / "seed_0", 0, 10, rng)
    write_run(few / "seed_1", 1, 10, rng, finished=False)
    (few / "notes").mkdir()
    with pytest.raises(CompareError, match=r"1 finished run \(1 unfinished: seed_1"):
        load_group(few)
    assert cli.main(["compare", str(good), str(few), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rlcourse compare: error:") and "at least 2" in err and len(err.splitlines()) == 1
    # Unfinished runs are left out with a warning when enough finished ones remain.
    write_run(few / "seed_2", 2, 10, rng)
    group = load_group(few)
    assert group.seeds == [0, 2] and group.unfinished == ["seed_1"] and group.ignored == ["notes"]
    assert cli.main(["compare", str(good), str(few), "--out", str(tmp_path / "r")]) == 0
    captured = capsys.readouterr()
    assert "left out 1 unfinished run(s) of few: seed_1" in captured.err


def test_cli_exit_codes_and_output(tmp_path, capsys, monkeypatch):
    write_group(tmp_path / "a", [100, 104, 96])
    write_group(tmp_path / "b", [60, 63, 58], seed0=10, batch_size=32, gamma=0.9)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["compare", "a", "b", "--metric", "auc"]) == 0  # default report folder
    captured = capsys.readouterr()
    assert "| a − b |" in captured.out and "Metric `auc`" in captured.out
    assert "warning: the groups differ in 2 settings" in captured.err
    default_batch = DQNConfig().batch_size  # group a keeps the default
    assert f"batch_size: a={default_batch}, b=32" in captured.err and "gamma: a=0.99, b=0.9" in captured.err
    report = tmp_path / "compare_a_vs_b"
    assert (report / "curves.png").exists() and "## Warnings" in (report / "report.md").read_text()
    assert cli.main(["compare", "a", "b", "--labels", "high", "low", "--out", "r2"]) == 0
    assert "| high | 3 |" in capsys.readouterr().out
    for argv, message in [
        (["a", "missing"], "not a folder"),
        (["a", "b/seed_10"], "single run directory"),
        (["a", "a", "--labels", "x", "x"], "2 different names"),
        (["a"], "at least two folders"),
    ]:
        assert cli.main(["compare", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    no_eval = tmp_path / "no_eval"
    rng = np.random.default_rng(1)
    for seed in (0, 1):
        write_run(no_eval / f"seed_{seed}", seed, 50, rng)
    assert cli.main(["compare", "a", "no_eval", "--metric", "eval"]) == 2
    assert "no evaluation" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["compare", "a", "b", "--metric", "best"])
    assert exit_info.value.code == 2
    assert cli.COMPARE_METRICS == METRICS


def test_constant_groups_do_not_crash(tmp_path):
    runs = {name: [memory_run(f"seed_{i}", [1000], [value]) for i in range(3)] for name, value in (("A", 5), ("B", 5))}
    result = compare_groups(Group("A", Path("A"), runs["A"]), Group("B", Path("B"), runs["B"]), n_resamples=200)
    assert result.welch is None and result.seeds_needed is None and result.prob_improvement == 0.5
    assert "nothing to test" in result.to_markdown()


def test_the_curve_ends_at_the_tables_number():
    # The plotted curve of each metric is that metric had the run stopped at each step: a step
    # function of the logged episodes (no ramps between them), whose right end is the table's score.
    run = memory_run("seed_0", [100, 300, 920, 960, 1000], [0.0, 4.0, 6.0, 8.0, 10.0], [500, 1000], [3.0, 7.5])
    for metric in ("final", "auc"):
        steps, values = metric_curve(run, metric)
        assert steps[-1] == 1000 and values[-1] == pytest.approx(run_score(run, metric))
        assert np.isnan(values[steps < 100]).all()  # before the first episode ended: no data
    steps, values = metric_curve(run, "final", grid=[100, 200, 299, 300, 500, 919, 950])
    # window = 10% of 1000 steps: (g - 100, g]; none inside -> the last finished episode's return
    np.testing.assert_allclose(values, [0.0, 0.0, 0.0, 4.0, 4.0, 4.0, 6.0])
    steps, values = metric_curve(run, "auc", grid=[100, 300, 610])
    np.testing.assert_allclose(values, [0.0, 2.0, (400 + 0.5 * (4 + 5) * 310) / 510])
    steps, values = metric_curve(run, "eval")
    np.testing.assert_array_equal(steps, [500, 1000]) and np.testing.assert_array_equal(values, [3.0, 7.5])


def test_an_eval_plot_with_one_evaluation_per_run_is_not_empty(tmp_path):
    from matplotlib.figure import Figure

    from rlcourse.compare import plot_metric_curves

    groups = [Group(name, Path(name), [memory_run(f"seed_{i}", [1000], [1.0], [1000], [level + i]) for i in range(3)])
              for name, level in (("A", 10.0), ("B", 20.0))]
    ax = Figure().add_subplot()
    plot_metric_curves(groups, ax, metric="eval", n_resamples=200)
    assert len(ax.containers) == 2  # one error bar per group
    for bars, mean in zip(ax.containers, (11.0, 21.0), strict=True):
        marker, (low_cap, high_cap), _ = bars
        assert list(marker.get_xdata()) == [1000] and list(marker.get_ydata()) == [mean]  # the mean of 3 runs
        assert low_cap.get_ydata()[0] < mean < high_cap.get_ydata()[0]  # and its bootstrap CI


def test_several_groups_and_tasks_from_the_command_line(tmp_path, capsys, monkeypatch):
    # Three groups, each a folder of two sweeps (one per task); the aggregate is Agarwal et al.'s.
    levels = {"best": [100, 104, 96, 101], "worst": [60, 63, 58, 61], "middle": [80, 85, 75, 79]}
    for name, level in levels.items():
        write_group(tmp_path / name / "cartpole", level)
        write_group(tmp_path / name / "acrobot", [-x for x in level[::-1]], env_id="Acrobot-v1")
    monkeypatch.chdir(tmp_path)
    assert cli.main(["compare", "best", "worst", "middle", "--out", "report"]) == 0
    out = capsys.readouterr().out
    assert "| Acrobot-v1 | best | 4 |" in out and "| CartPole-v1 | middle | 4 |" in out
    assert "IQM normalised score" in out and "P(group > best)" in out
    for png in ("curves.png", "iqm.png", "profiles.png"):
        assert (tmp_path / "report" / png).stat().st_size > 10_000
    result = compare_folders(["best", "worst", "middle"], n_resamples=500)
    assert result.tasks == ["Acrobot-v1", "CartPole-v1"]
    # Normalised per task over every run compared there: 0 the worst run, 1 the best.
    every = np.concatenate([result.normalised[g] for g in result.groups])
    np.testing.assert_allclose(every.min(axis=0), 0.0) and np.testing.assert_allclose(every.max(axis=0), 1.0)
    for name in result.groups:
        assert result.iqm[name][0] == pytest.approx(scipy.stats.trim_mean(result.normalised[name], 0.25, axis=None))
        low, high = result.iqm[name][1]
        assert low <= result.iqm[name][0] <= high
    # best beats worst on every run pair of the CartPole task; on Acrobot the order is reversed.
    assert result.improvement["worst"] == pytest.approx(0.5 * (0.0 + 1.0))
    assert result.iqm["best"][0] > result.iqm["worst"][0] or result.iqm["best"][0] < result.iqm["worst"][0]
    # A task missing from one group, or uneven seeds per task, is one clear error.
    write_group(tmp_path / "partial" / "cartpole", [1, 2, 3, 4])
    assert cli.main(["compare", "best", "partial"]) == 2
    assert "0 finished run(s) on Acrobot-v1" in capsys.readouterr().err
    write_group(tmp_path / "uneven" / "cartpole", [1, 2, 3, 4])
    write_group(tmp_path / "uneven" / "acrobot", [1, 2], env_id="Acrobot-v1")
    assert cli.main(["compare", "best", "uneven"]) == 2
    assert "the same number of runs on each task" in capsys.readouterr().err
