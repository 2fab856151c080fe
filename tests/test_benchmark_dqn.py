"""The DQN benchmark's sections: the variants sweep keeps results as they finish and reuses
them; the main section runs the defaults on CartPole and Acrobot, with SB3 in the same run; verdicts
follow the numbers. Training is replaced by a stand-in with made-up outcomes."""

from __future__ import annotations

import json
import sys
import types

import benchmarks.common
import benchmarks.dqn as bd


def test_fast_variants_reuses_finished_results_and_counts_solved_seeds(tmp_path, monkeypatch):
    monkeypatch.setattr(benchmarks.common, "RESULTS", tmp_path / "benchmarks.md")
    monkeypatch.setattr(bd, "VARIANTS_LOG", tmp_path / "variants.jsonl")
    monkeypatch.setattr(bd, "FAST_VARIANTS", {"FAST": {}, "batch 128": {"batch_size": 128}})
    calls = []

    def fake_jobs(jobs, n_parallel):
        algo, env_id, steps, _, overrides = jobs[0]
        calls.append((algo, overrides.get("batch_size")))
        assert [j[3] for j in jobs] == [100, 101, 102]  # the held-out seeds
        if overrides["batch_size"] == 128 and algo == "ddqn":
            raise KeyboardInterrupt  # stopped during the last (variant, algo)
        solved = 3 if overrides["batch_size"] == 128 else 2
        return [((30_000 + seed, 10.0), 480.0) if i < solved else (None, 200.0)
                for i, (*_, seed, _) in enumerate(jobs)]

    monkeypatch.setattr(bd, "run_jobs", fake_jobs)
    argv = ["--fast-variants", "--seeds", "3", "--seed-offset", "100"]
    try:
        bd.main(argv)
    except KeyboardInterrupt:
        pass
    assert len((tmp_path / "variants.jsonl").read_text().splitlines()) == 3  # three finished, kept

    def finish(jobs, n_parallel):
        calls.append(("again", jobs[0][0]))
        return [((31_000, 10.0), 480.0)] * len(jobs)

    monkeypatch.setattr(bd, "run_jobs", finish)
    bd.main(argv)
    assert calls[-1] == ("again", "ddqn") and calls.count(("again", "dqn")) == 0  # only the missing one ran
    entries = [json.loads(line) for line in (tmp_path / "variants.jsonl").read_text().splitlines()]
    assert [(e["variant"], e["algo"]) for e in entries][-1] == ("batch 128", "ddqn")
    text = (tmp_path / "benchmarks.md").read_text()
    assert "| FAST | — | 2/3 | 30,100 | 2/3 | 30,100 |" in text
    assert "| batch 128 | {'batch_size': 128} | 3/3 | 30,101 | 3/3 | 31,000 |" in text
    assert "Variants solving at least 3/3 seeds with both agents: batch 128." in text


def test_paired_throughput_reports_the_median_paired_ratio(tmp_path, monkeypatch):
    monkeypatch.setattr(benchmarks.common, "RESULTS", tmp_path / "benchmarks.md")
    # Runs are stand-ins; SB3 itself (a benchmark-only extra) need not be installed.
    monkeypatch.setitem(sys.modules, "stable_baselines3", types.ModuleType("stable_baselines3"))
    ours = iter([10.0, 8.0, 12.0])  # seconds for 1,000 steps: 100, 125, 83 steps/s
    sb3 = iter([20.0, 10.0, 30.0])  # 50, 100, 33 steps/s; paired ratios 2.0, 1.25, 2.5
    monkeypatch.setattr(bd, "run_rlcourse", lambda *a: (None, None, None, next(ours)))
    monkeypatch.setattr(bd, "run_sb3", lambda *a: (None, None, None, next(sb3)))
    bd.main(["--throughput", "--throughput-steps", "1000"])
    text = (tmp_path / "benchmarks.md").read_text()
    assert "## DQN throughput at SB3's settings" in text
    assert "rlcourse 100 env steps/s, SB3 50 env steps/s: **2.00×**" in text and "target 1.5×: met" in text


def test_defaults_section_reports_sb3_from_the_same_run_as_a_ratio(tmp_path, monkeypatch):
    monkeypatch.setattr(benchmarks.common, "RESULTS", tmp_path / "benchmarks.md")
    monkeypatch.setitem(sys.modules, "stable_baselines3", types.ModuleType("stable_baselines3"))
    # rlcourse: dqn solves seeds 0 and 1 (10 s, 14 s), ddqn seed 0 only (20 s).
    outcome = {("dqn", 0): (25_000, 10.0), ("dqn", 1): (27_000, 14.0), ("ddqn", 0): (30_000, 20.0)}

    def fake_jobs(jobs, n_parallel):
        assert all(overrides == {} for *_, overrides in jobs)  # the defaults, nothing overridden
        assert [(algo, env_id) for algo, env_id, *_ in jobs] == [("dqn", "CartPole-v1")] * 2 + [
            ("ddqn", "CartPole-v1")] * 2 + [("dqn", "Acrobot-v1")] * 2
        return [(outcome.get((algo, seed)), 400.0) if env_id == "CartPole-v1" else (None, -90.0 - seed)
                for algo, env_id, _, seed, _ in jobs]

    # SB3: seed 0 solves at 60 s, seed 1 does not (the threshold is never reached).
    sb3_returns = iter([[500.0] * 20, [100.0] * 20])
    monkeypatch.setattr(bd, "run_jobs", fake_jobs)
    monkeypatch.setattr(bd, "run_sb3", lambda *a: (list(range(1000, 21_000, 1000)), next(sb3_returns),
                                                  [3.0 * i for i in range(1, 21)], 70.0))
    bd.main(["--seeds", "2", "--sb3-seeds", "2", "--acrobot-seeds", "2"])
    text = (tmp_path / "benchmarks.md").read_text()
    assert "## DQN and Double DQN defaults on CartPole-v1" in text
    assert "'train_freq': 4, 'learning_rate': 0.0025, 'target_update_interval': 4, 'tau': 0.05}" in text
    assert "| rlcourse `dqn` (defaults) | 2/2 | 26,000 | 12.0 s |" in text
    assert "| rlcourse `ddqn` (defaults) | 1/2 | 30,000 | 20.0 s |" in text
    assert "| stable-baselines3 DQN (RL-Zoo settings) | 1/2 | 20,000 | 60.0 s |" in text
    assert "SB3's over the defaults': `dqn` 5.0×, `ddqn` 3.0×." in text
    assert "- dqn: 2/2 seeds solved (target ≥ 9/10), median wall time 12.0 s (target ≤ 15 s: met)" in text
    assert "- ddqn: 1/2 seeds solved (target ≥ 9/10), median wall time 20.0 s (target ≤ 15 s: not met)" in text
    assert "mean of the last 20 training episodes -90, -91 (target ≥ −100: 2/2)" in text
    assert "`python -m benchmarks.dqn --seeds 2 --sb3-seeds 2 --jobs 1`" in text


def test_without_sb3_the_section_says_so_and_has_no_sb3_row(tmp_path, monkeypatch):
    monkeypatch.setattr(benchmarks.common, "RESULTS", tmp_path / "benchmarks.md")
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # not installed
    monkeypatch.setattr(bd, "run_jobs", lambda jobs, n: [((20_000, 6.0), 480.0)] * len(jobs))
    bd.main(["--seeds", "1", "--skip-acrobot"])
    text = (tmp_path / "benchmarks.md").read_text()
    assert "stable-baselines3 is not installed" in text and "stable-baselines3 DQN" not in text
    assert "Acrobot" not in text and "| rlcourse `dqn` (defaults) | 1/1 | 20,000 | 6.0 s |" in text


def test_defaults_vs_sb3_gives_a_lower_bound_when_sb3_solved_nothing():
    text = bd.defaults_vs_sb3([("dqn", 9, 10.0), ("ddqn", 0, None)], [(None, 40.0), (None, 44.0)])
    assert "solved none of its 2 seeds" in text and "median 42.0 s" in text
    assert text.endswith("at least: `dqn` ≥ 4.2×.")
