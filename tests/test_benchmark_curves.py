"""benchmarks.curves: one figure per env and one table row per algorithm, from real (tiny) runs."""

from __future__ import annotations


def test_curves_writes_a_row_per_algorithm_and_a_figure_per_env(tmp_path, monkeypatch):
    import benchmarks.common as common
    import benchmarks.curves as curves

    monkeypatch.setattr(common, "RESULTS", tmp_path / "benchmarks.md")
    monkeypatch.setattr(curves, "DOCS", tmp_path)
    monkeypatch.setattr(curves, "BUDGETS", {"dqn": ("CartPole-v1", 600, 200), "sac": ("Pendulum-v1", 400, 200)})
    monkeypatch.setenv("RLCOURSE_FAST", "1")
    curves.main(["--seeds", "2", "--jobs", "1", "--algos", "dqn", "sac"])
    text = common.RESULTS.read_text()
    assert "## Learning curves of each algorithm" in text
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert [row.split("|")[1].strip() for row in rows] == ["`dqn`", "`sac`"]
    assert "| CartPole-v1 | 600 |" in rows[0] and "curves_cartpole.png" in rows[0]
    assert (tmp_path / "curves_cartpole.png").stat().st_size > 1000
    assert (tmp_path / "curves_pendulum.png").stat().st_size > 1000
