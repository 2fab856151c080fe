"""The IMPALA throughput benchmark's verdicts, from a table of medians written here."""

from benchmarks.impala import throughput_verdict


def test_throughput_verdict_compares_with_a2c_and_names_configurations_that_never_got_there():
    results = {  # name -> (steady frames/s, seeds reaching 475, median wall time to 475)
        "IMPALA, 1 actor": (21_000.0, 0, None),
        "IMPALA, 2 actors": (18_000.0, 0, None),
        "IMPALA, 2 actors, fast": (17_000.0, 4, 3.0),
        "IMPALA, 2 actors, slow": (17_500.0, 5, 9.5),
        "A2C (same batch)": (12_000.0, 5, 8.0),
    }
    lines = throughput_verdict(results).splitlines()
    assert lines == [
        "- Frames/s with 2 actors (defaults) over A2C's, steady: 1.50× (target ≥ 1.5×).",
        "- IMPALA, 2 actors: did not reach 475 within the run.",
        "- Median wall time to 475, IMPALA, 2 actors, fast: 3.0 s against A2C's 8.0 s (lower; reached on 4 seeds).",
        "- Median wall time to 475, IMPALA, 2 actors, slow: 9.5 s against A2C's 8.0 s (not lower; reached on 5 seeds).",
    ]


def test_actor_frames_per_s_runs_the_real_actor_loop():
    from benchmarks.impala import actor_frames_per_s

    assert actor_frames_per_s(envs=2, frames=64) > 0
