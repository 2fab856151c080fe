"""The MuJoCo benchmark's section: written after every seed, other tasks' rows kept, verdicts
from the numbers. Training is replaced by a stand-in that returns evaluations made up here."""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import types

import numpy as np
import pytest

import benchmarks.common
import benchmarks.continuous as bc

EARLIER = """# Benchmarks

## TD3 and SAC on MuJoCo

{header}
| InvertedPendulum-v5 | TD3 | {{}} | 30,000 | 1000 | 5/5 | 25,000 | 1000 | 1000 | 1.9 min | 2026-12-01, a CPU |

_Measured earlier._

## Another section

Kept as it was.
"""


@pytest.fixture
def results(tmp_path, monkeypatch):
    """A docs/benchmarks.md stand-in with an earlier MuJoCo section and another section."""
    path = tmp_path / "benchmarks.md"
    path.write_text(EARLIER.format(header=bc.MUJOCO_HEADER))
    monkeypatch.setattr(benchmarks.common, "RESULTS", path)
    return path


def test_mujoco_section_keeps_earlier_rows_and_survives_a_stopped_run(results, monkeypatch):
    finals = iter([5200.0, 4300.0])

    def fake_run(algo, task, steps, seed, overrides):
        assert (algo, task, steps, overrides["torch_threads"]) == ("td3", "HalfCheetah-v5", 100_000, 2)
        final = next(finals, None)
        if final is None:
            raise KeyboardInterrupt  # the run is stopped during the third seed
        evals = {"step": np.array([50_000, 100_000]), "eval_return": np.array([final / 2, final]),
                 "wall_time": np.array([300.0, 600.0 + seed])}
        return types.SimpleNamespace(eval=evals), 60.0 * (16 + seed)

    monkeypatch.setattr(bc, "run_rlcourse", fake_run)
    args = argparse.Namespace(tasks=["HalfCheetah-v5"], seeds=5, jobs=1)
    try:
        bc.mujoco(args)
    except KeyboardInterrupt:
        pass
    text = results.read_text()
    assert "## Another section\n\nKept as it was." in text
    section = text[text.index("## TD3 and SAC on MuJoCo"):text.index("## Another section")]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert rows[0].startswith(
        "| HalfCheetah-v5 | TD3 | {'torch_threads': 2, 'learning_starts': 10000} | 100,000 | 5000 | 1/2 (of 5 planned")
    assert f"| 4750 | 5200 (first at 100,000), 4300 | 16.5 min | {datetime.date.today():%Y-%m-%d}, " in rows[0]
    assert rows[1].startswith("| InvertedPendulum-v5 | TD3 |")  # the earlier run's row, with its own date
    assert rows[1].endswith("| 2026-12-01, a CPU |") and "measured when and where their last column says" in section
    assert ("- HalfCheetah-v5 (TD3): mean final evaluation 4750 at 100,000 steps over 2 seeds (target ≥ 5000: "
            "not met); median wall time per seed 16.5 min (target ≤ 15 min: not met).") in section
    assert ("Not run yet: HalfCheetah-v5:paper (TD3, ≥ 5000 at 100,000 steps); Hopper-v5 (SAC, ≥ 1500 at 100,000 "
            "steps); Hopper-v5:zoo (SAC, ≥ 1500 at 100,000 steps); Hopper-v5:sb3 (SB3 SAC, ≥ 1500 at 100,000 "
            "steps).") in section


def test_a_labelled_task_runs_its_env_with_its_own_settings_in_its_own_row(results, monkeypatch):
    seen = []

    def fake_run(algo, env_id, steps, seed, overrides):
        seen.append((env_id, overrides["hidden"], overrides["batch_size"]))
        evals = {"step": np.array([100_000]), "eval_return": np.array([5100.0]), "wall_time": np.array([500.0])}
        return types.SimpleNamespace(eval=evals), 600.0

    monkeypatch.setattr(bc, "run_rlcourse", fake_run)
    bc.mujoco(argparse.Namespace(tasks=["HalfCheetah-v5:paper"], seeds=2, jobs=1))
    assert seen == [("HalfCheetah-v5", (400, 300), 100)] * 2
    section = results.read_text().split("## TD3 and SAC on MuJoCo")[1]
    assert "\n| HalfCheetah-v5:paper | TD3 | {" in section
    assert ("- HalfCheetah-v5:paper (TD3): mean final evaluation 5100 at 100,000 steps over 2 seeds (target ≥ 5000: "
            "met); median wall time per seed 10.0 min (target ≤ 15 min: met).") in section
    # The plain HalfCheetah-v5 row is another task: not run yet here.
    assert "Not run yet: HalfCheetah-v5 (TD3" in section


def test_seeds_in_parallel_get_one_thread_each_and_keep_their_order(results, monkeypatch):
    seen = []

    def fake_run(algo, env_id, steps, seed, overrides):
        seen.append((algo, env_id, seed, overrides["torch_threads"]))
        final = {0: 1000.0, 1: 2000.0, 2: 1800.0}[seed]
        evals = {"step": np.array([50_000, 100_000]), "eval_return": np.array([final / 2, final]),
                 "wall_time": np.array([300.0, 600.0])}
        return types.SimpleNamespace(eval=evals), 60.0 * (10 + seed)

    monkeypatch.setattr(bc, "run_rlcourse", fake_run)
    # Threads instead of processes, so that the stand-in above is the one that runs.
    monkeypatch.setattr(bc, "ProcessPoolExecutor",
                        lambda n, mp_context: concurrent.futures.ThreadPoolExecutor(n))
    bc.mujoco(argparse.Namespace(tasks=["Hopper-v5"], seeds=3, jobs=2))
    assert sorted(seen) == [("sac", "Hopper-v5", seed, 1) for seed in range(3)]
    section = results.read_text().split("## TD3 and SAC on MuJoCo")[1]
    # Per-seed results in seed order, whatever order the seeds finished in; mean (1000+2000+1800)/3.
    assert ("| Hopper-v5 | SAC | {'torch_threads': 1} | 100,000 | 1500 | 2/3 | 100,000 | 1600 | "
            "1000, 2000 (first at 100,000), 1800 (first at 100,000) | 11.0 min |") in section
    assert "Seeds 2 at a time, one torch thread and one core each" in section
    assert "--seeds 3 --jobs 2 --tasks Hopper-v5" in section


def test_the_sb3_task_runs_the_peer_with_its_keyword_arguments_and_evaluations(results, monkeypatch):
    seen = []

    def fake_sb3(algo, env_id, steps, seed, hp, eval_every, eval_episodes, threads):
        seen.append((algo, env_id, steps, seed, hp, eval_every, eval_episodes, threads))
        return np.array([5000, 100_000]), np.array([1600.0, 1400.0 + 200 * seed]), np.array([60.0, 1500.0]), 1500.0

    def not_ours(*args):
        raise AssertionError("an :sb3 task must not train rlcourse")

    monkeypatch.setattr(bc, "run_sb3", fake_sb3)
    monkeypatch.setattr(bc, "run_rlcourse", not_ours)
    bc.mujoco(argparse.Namespace(tasks=["Hopper-v5:sb3"], seeds=2, jobs=1))
    # torch_threads is ours to set, not an SB3 keyword.
    assert seen == [("sac", "Hopper-v5", 100_000, seed, {"learning_starts": 10_000}, 5000, 5, 2) for seed in (0, 1)]
    section = results.read_text().split("## TD3 and SAC on MuJoCo")[1]
    # Seed 0 crossed 1500 at its first evaluation and ended at 1400; seed 1 ended at 1600.
    assert ("| Hopper-v5:sb3 | SB3 SAC | {'torch_threads': 2, 'learning_starts': 10000} | 100,000 | 1500 | 2/2 | "
            "5,000 | 1500 | 1400 (first at 5,000), 1600 (first at 5,000) | 25.0 min |") in section
    assert ("- Hopper-v5:sb3 (SB3 SAC): mean final evaluation 1500 at 100,000 steps over 2 seeds (target ≥ 1500: "
            "met).") in section


def test_pendulum_verdict_follows_the_numbers():
    td3 = [(9000, 27.0), (6000, 17.0), (8000, 23.0), (6000, 17.0), (7000, 19.9)]
    sac = [(5000, 22.1), None, None, (4000, 70.0), None]  # 2/5, and too slow
    text = bc.pendulum_verdict({"td3": td3, "sac": sac}, {"td3": [(17000, 194.4)], "sac": [None]}, 20_000, busy=False)
    assert "TD3 reaches −200 by 20k steps in 5/5 seeds (target ≥ 4/5), median wall time 19.9 s (target ≤ 60 s): met" \
        in text
    assert "SAC reaches −200 by 20k steps in 2/5 seeds (target ≥ 4/5), median wall time 46.0 s" in text
    assert "SAC" in text and text.count("**not met**") == 1
    assert "9.8× (TD3)" in text and "no SB3 seed reached −200" in text
    assert text.endswith("The run had the machine to itself.")
    busy = bc.pendulum_verdict({"td3": td3}, {}, 20_000, busy=True)
    assert "SB3" not in busy and busy.endswith("upper bounds.")
    # The seed target scales with the seeds run: 3 seeds need 3 (⌈0.8·3⌉).
    assert "in 2/3 seeds (target ≥ 3/3)" in bc.pendulum_verdict({"td3": td3[:2] + [None]}, {}, 20_000, busy=False)


def test_throughput_row_pairs_ratios_by_repeat_and_scales_the_bare_loop_to_env_steps():
    # Ratios 1.5, 1.65, 1.5 (median 1.5). While learning, 180, 170, 190 env steps/s against the
    # bare loop's 200 updates/s are 90%, 85%, 95% (median 90%). Over the whole run, the bare
    # loop's 1,000 updates plus 1,000 free random steps make 400 env steps/s, so 300, 330, 360
    # are 75%, 82.5%, 90% of it.
    line, verdict = bc.throughput_row("td3", 1, [300, 330, 360], [180, 170, 190], [200, 200, 200],
                                      [200, 200, 240], 2000, 1000)
    assert line == "| TD3 | 1 | 330 | 200 | 1.50× | 200 | 90.0% | 82.5% |"
    assert line.count("|") == bc.THROUGHPUT_HEADER.count("|")  # one cell per column
    assert verdict == ("- TD3 on 1 thread: 1.50× SB3 (target ≥ 1.3×: met), 90.0% of the bare loop while "
                       "learning (target ≥ 85%: met; 82.5% over the whole run).")
    # 1.25× misses the 1.3× target.
    assert "1.25× SB3 (target ≥ 1.3×: not met)" in bc.throughput_row(
        "td3", 1, [250], [180], [200], [200], 2000, 1000)[1]
    line, verdict = bc.throughput_row("sac", 2, [400], [150], [300], [], 2000, 1000)
    assert line == "| SAC | 2 | 400 | — | — | 300 | 50.0% | 66.7% |" and "SB3" not in verdict
    # 169.8 of 200 is 84.9%: shown so, not rounded up to the 85% it misses.
    assert "84.9% of the bare loop while learning (target ≥ 85%: not met" in bc.throughput_row(
        "td3", 1, [339.6], [169.8], [200], [], 2000, 1000)[1]


def test_learning_phase_rate_times_the_steps_between_episode_ends_after_learning_starts():
    # Episodes of 200 steps; learning starts at 1,000. From the row at step 1,000 (wall 4 s) to
    # the row at 2,000 (wall 9 s): 1,000 steps in 5 s.
    metrics = {"step": np.array([200, 400, 600, 800, 1000, 1200, 1400, 1600, 1800, 2000]),
               "wall_time": np.array([0.8, 1.6, 2.4, 3.2, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])}
    run = types.SimpleNamespace(metrics=metrics)
    assert bc.learning_phase_rate(run, 1000) == 200.0
    # Learning from 900: the first episode end at or after it is still step 1,000.
    assert bc.learning_phase_rate(run, 900) == 200.0
    with pytest.raises(ValueError, match="no episode end after step 2000"):
        bc.learning_phase_rate(run, 1900)


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_bare_update_loop_runs_the_agents_update_on_one_fixed_batch(algo, monkeypatch):
    import torch

    from rlcourse.sac import SACAgent
    from rlcourse.td3 import TD3Agent

    cls = {"td3": TD3Agent, "sac": SACAgent}[algo]
    step, batches = cls.gradient_step, []

    def counted(self):
        batches.append(self.buffer.sample(self.config.batch_size))
        step(self)

    monkeypatch.setattr(cls, "gradient_step", counted)
    threads = torch.get_num_threads()
    try:
        rate = bc.bare_update_loop(algo, 3, 1, n_updates=5)
    finally:
        torch.set_num_threads(threads)
    assert np.isfinite(rate) and rate > 0
    # 20 untimed updates, then the 5 timed, all on the same batch of SB3's size.
    assert len(batches) == 25 and all(b is batches[0] for b in batches) and len(batches[0].obs) == 256
