"""benchmarks.sim_to_real: the CSV lesson 11 loads, the section, and the statistics behind its claim."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats


def _rows(scores: dict) -> list[dict]:
    """CSV rows from {policy: {value or "real_robot": [return of seed 0, seed 1, ...]}}."""
    from benchmarks.sim_to_real import PARAMETER, ROBOT_PARAMETER

    return [{"policy": policy, "seed": seed, "parameter": ROBOT_PARAMETER if key == ROBOT_PARAMETER else PARAMETER,
             "value": None if key == ROBOT_PARAMETER else key, "mean_return": ret, "episodes": 4}
            for policy, by_value in scores.items() for key, returns in by_value.items()
            for seed, ret in enumerate(returns)]


def test_summarize_agrees_with_a_hand_computation():
    from benchmarks.sim_to_real import summarize

    scores = {  # three seeds, three half-lengths and the robot
        "nominal": {0.1: [100.0, 60.0, 80.0], 0.5: [500.0, 500.0, 480.0], 1.0: [20.0, 40.0, 300.0],
                    "real_robot": [30.0, 20.0, 40.0]},
        "randomized": {0.1: [400.0, 450.0, 500.0], 0.5: [500.0, 450.0, 490.0], 1.0: [480.0, 500.0, 420.0],
                       "real_robot": [300.0, 500.0, 100.0]},
    }
    s = summarize(_rows(scores), nominal=0.5, n_resamples=2000, seed=3)
    assert s["values"] == [0.1, 0.5, 1.0]
    # per-seed worst cases: nominal 20 (at 1.0), 40 (at 1.0), 80 (at 0.1); randomized 400, 450, 420 (at 0.1, 0.1, 1.0)
    assert s["worst"]["nominal"] == {0: (20.0, 1.0), 1: (40.0, 1.0), 2: (80.0, 0.1)}
    assert s["worst"]["randomized"] == {0: (400.0, 0.1), 1: (450.0, 0.1), 2: (420.0, 1.0)}
    difference, (low, high) = s["worst_diff"]
    assert difference == pytest.approx((400 + 450 + 420) / 3 - (20 + 40 + 80) / 3)
    # the same percentile bootstrap, written out with scipy: each policy's seeds resampled on their own
    expected = scipy.stats.bootstrap(
        (np.array([400.0, 450.0, 420.0]), np.array([20.0, 40.0, 80.0])),
        lambda a, b, axis=-1: a.mean(axis=axis) - b.mean(axis=axis), vectorized=True, paired=False,
        n_resamples=2000, method="percentile", **{_rng_keyword(): np.random.default_rng(3)}).confidence_interval
    assert (low, high) == pytest.approx((expected.low, expected.high))
    # bounds of a percentile interval of a difference of means: between the extreme resampled differences
    assert 400 - 80 <= low < difference < high <= 450 - 20
    price, (price_low, price_high) = s["price"]
    assert price == pytest.approx(1480 / 3 - 1440 / 3)
    assert price_low <= price <= price_high
    mean, (ci_low, ci_high) = s["table"]["nominal"][1.0]
    assert mean == pytest.approx(120.0) and 20.0 <= ci_low < 120.0 < ci_high <= 300.0
    assert s["table"]["randomized"]["real_robot"][0] == pytest.approx(300.0)
    # the nominal mean is lowest at 0.1 (80) against 493.3 at 0.5: it loses 1 − 80/493.3 there
    loss, where = s["loss"]
    assert where == 0.1 and loss == pytest.approx(1 - 80 / (1480 / 3))


def _rng_keyword() -> str:
    import inspect

    return "rng" if "rng" in inspect.signature(scipy.stats.bootstrap).parameters else "random_state"


def test_csv_round_trips_with_an_empty_value_on_the_robot_rows(tmp_path):
    from benchmarks.sim_to_real import COLUMNS, read_csv, write_csv

    rows = _rows({"nominal": {0.1: [12.5, 500.0], "real_robot": [31.0, 29.0]},
                  "randomized": {0.1: [480.0, 500.0], "real_robot": [250.0, 120.0]}})
    path = write_csv(tmp_path / "data" / "across.csv", rows, "python -m benchmarks.sim_to_real --seeds 2")
    lines = path.read_text().splitlines()
    assert lines[0] == "# made by: python -m benchmarks.sim_to_real --seeds 2"
    assert lines[1] == ",".join(COLUMNS)
    assert "nominal,0,real_robot,,31.00,4" in lines
    assert read_csv(path) == rows


def test_quick_run_writes_the_csv_the_figure_and_the_section(tmp_path):
    from benchmarks import sim_to_real

    sim_to_real.main(["--quick", "--jobs", "1", "--docs", str(tmp_path)])
    csv_path = tmp_path / "data" / "sim_to_real_across.csv"
    lines = csv_path.read_text().splitlines()
    assert lines[0].startswith("# made by: python -m benchmarks.sim_to_real")
    assert lines[1] == "policy,seed,parameter,value,mean_return,episodes"
    rows = sim_to_real.read_csv(csv_path)
    grid = sim_to_real.grid(3)
    assert 0.5 in grid and len(rows) == 2 * 2 * (len(grid) + 1)  # policies × seeds × (grid + robot)
    assert {(r["policy"], r["seed"]) for r in rows} == {(p, s) for p in ("nominal", "randomized") for s in (0, 1)}
    robot = [r for r in rows if r["parameter"] == "real_robot"]
    assert len(robot) == 4 and all(r["value"] is None for r in robot)
    assert all(0 <= r["mean_return"] <= 500 for r in rows)
    assert csv_path.stat().st_size < 50_000
    assert (tmp_path / "sim_to_real_robustness.png").stat().st_size > 1000
    text = (tmp_path / "benchmarks.md").read_text()
    section = text.split(f"## {sim_to_real.SECTION}\n", 1)[1]
    assert "| half-length (m) | nominal | randomized |" in section and "| real robot |" in section
    assert "| 0.5 (nominal) |" in section
    assert "Worst case, randomized − nominal" in section and "Price of robustness" in section
    assert "](sim_to_real_robustness.png)" in section and "](data/sim_to_real_across.csv)" in section
    assert "_Measured " in section  # machine and date, by benchmarks.common.write_section


def test_the_recipe_is_rlcourse_tuned_entry_and_names_this_section():
    from benchmarks.sim_to_real import ENV, SECTION
    from rlcourse.tuned import tuned_settings

    settings, source = tuned_settings("ppo", ENV)
    assert settings["normalize_observations"] is True and SECTION in source
