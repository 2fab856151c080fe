"""benchmarks.common.map_jobs: the same results, in job order, in this process or in spawned ones."""

from __future__ import annotations

import operator

from benchmarks.common import map_jobs


def test_map_jobs_keeps_job_order_in_one_process_and_in_two():
    jobs = [(2, 3), (4, 5), (6, 7)]
    assert map_jobs(operator.mul, jobs, 1) == [6, 20, 42]
    assert map_jobs(operator.mul, iter(jobs), 2) == [6, 20, 42]  # any iterable of jobs


def test_subnormals_flushed_zeroes_subnormal_results_only_inside_the_block():
    import pytest
    import torch

    from benchmarks.common import subnormals_flushed

    if not torch.set_flush_denormal(False):  # a CPU without the setting (it is off either way)
        pytest.skip("torch.set_flush_denormal is not supported on this CPU")
    tiny = torch.tensor([1e-38])  # normal; a tenth of it is subnormal (below 1.18e-38)
    assert (tiny / 10).item() > 0
    with subnormals_flushed():
        assert (tiny / 10).item() == 0.0
    assert (tiny / 10).item() > 0  # put back as training puts it back


def test_write_section_replaces_in_place_and_keeps_sections_grouped_by_topic(tmp_path, monkeypatch):
    import benchmarks.common as common

    monkeypatch.setattr(common, "RESULTS", tmp_path / "benchmarks.md")
    monkeypatch.setattr(common, "machine", lambda: "a test machine")
    for name, body in [("IMPALA scaling", "i1"), ("DQN throughput", "d1"), ("Tabular: value iteration", "t1"),
                       ("DQN and Double DQN on CartPole-v1", "d2"), ("DQN throughput", "d1 again")]:
        common.write_section(name, body)
    text = common.RESULTS.read_text()
    names = [line[3:] for line in text.splitlines() if line.startswith("## ")]
    assert names == ["Tabular: value iteration", "DQN throughput", "DQN and Double DQN on CartPole-v1",
                     "IMPALA scaling"]
    assert text.startswith("# Benchmarks\n") and "d1 again" in text and "\nd1\n" not in text
    assert text.count("_Measured ") == 4 and "on a test machine._" in text
