"""benchmarks.common.map_jobs: the same results, in job order, in this process or in spawned ones."""

from __future__ import annotations

import operator

from benchmarks.common import map_jobs


def test_map_jobs_keeps_job_order_in_one_process_and_in_two():
    jobs = [(2, 3), (4, 5), (6, 7)]
    assert map_jobs(operator.mul, jobs, 1) == [6, 20, 42]
    assert map_jobs(operator.mul, iter(jobs), 2) == [6, 20, 42]  # any iterable of jobs
