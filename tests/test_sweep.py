"""rlcourse sweep: seed syntax, a real parallel sweep, skip and resume, failures, crashes, Ctrl-C, Ray."""

import json
import os
import signal
import sys
import threading
import time

import gymnasium as gym
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

from rlcourse.cli import main
from rlcourse.dqn import DQNAgent
from rlcourse.sweep import SweepError, SweepInterrupted, _last_logged_step, parse_seeds, seed_dir, sweep

TINY = {"learning_starts": 100, "train_freq": 50, "gradient_steps": 10, "hidden": (32,), "buffer_size": 2000,
        "batch_size": 32, "eval_every": 500, "eval_episodes": 2, "checkpoint_every": 500}
TINY_SET = [f"{k}={v[0] if isinstance(v, tuple) else v}" for k, v in TINY.items()]


class _TestCartPole(CartPoleEnv):
    """CartPole whose training env fails on seed 1 (a Python error) and kills its process on seed 2.

    With RLCOURSE_TEST_SLOW set, every step sleeps, so a test can interrupt training midway.
    Workers find it as ``test_sweep:RLCourseTestCartPole-v0`` (gymnasium imports this module).
    """

    def reset(self, *, seed=None, options=None):
        if seed == 1:
            raise RuntimeError("seed 1 is cursed")
        if seed == 2:
            os._exit(3)  # a hard crash: no Python error, no result
        return super().reset(seed=seed, options=options)

    def step(self, action):
        if os.environ.get("RLCOURSE_TEST_SLOW"):
            time.sleep(0.005)
        return super().step(action)


gym.register("RLCourseTestCartPole-v0", entry_point=_TestCartPole, max_episode_steps=500)
TEST_ENV = "test_sweep:RLCourseTestCartPole-v0"


def finished(path) -> bool:
    return json.loads((path / "config.json").read_text()).get("finished") is True


def test_parse_seeds():
    assert parse_seeds("0-9") == list(range(10))
    assert parse_seeds("0,2,5") == [0, 2, 5]
    assert parse_seeds("3") == [3]
    assert parse_seeds(" 0-2, 7 ,1") == [0, 1, 2, 7]  # duplicates dropped, order kept
    assert parse_seeds(4) == [4]
    assert parse_seeds(range(3)) == [0, 1, 2]
    for bad, match in [("", "like 0-9"), ("a", "like 0-9"), ("5-2", "backwards"), ("-1", "like 0-9"),
                       ("1.5", "like 0-9"), ([True], "integers"), ([-2], "non-negative"), ([], "no seeds")]:
        with pytest.raises(SweepError, match=match):
            parse_seeds(bad)


def test_real_sweep_with_two_workers_then_rerun_skips(tmp_path, capsys):
    out = tmp_path / "dqn"
    args = ["sweep", "dqn", "--env", "CartPole-v1", "--seeds", "0-1", "--out", str(out), "--jobs", "2"]
    sets = [x for item in TINY_SET for x in ("--set", item)]
    assert main([*args, "--steps", "1000", *sets]) == 0
    captured = capsys.readouterr()
    assert "2 finished" in captured.out
    # Not a terminal: a progress line per seed as it ends, no bar redrawn with carriage returns;
    # each seed's result once, in the listing.
    assert "seeds] seed 0 finished" in captured.err and "[2/2 seeds]" in captured.err
    assert "\r" not in captured.err
    assert captured.out.count("seed 0: finished in") == 1 and captured.out.count("seed 1: finished in") == 1
    for seed in (0, 1):
        path = seed_dir(out, seed)
        assert finished(path)
        config = json.loads((path / "config.json").read_text())
        assert config["seed"] == seed and config["total_steps"] == 1000
        assert config["hyperparameters"]["hidden"] == [32]
        assert _last_logged_step(path) > 900
    first = (seed_dir(out, 0) / "metrics.csv").read_text()
    # Rerun without --steps: the budget comes from the runs there; nothing is retrained.
    assert main([*args, *sets]) == 0
    assert "2 skipped" in capsys.readouterr().out
    assert (seed_dir(out, 0) / "metrics.csv").read_text() == first
    # The seeds ran with different seeds: different data.
    assert (seed_dir(out, 1) / "metrics.csv").read_text() != first


def test_interrupted_seed_resumes_and_ctrl_c_in_process(tmp_path, monkeypatch):
    out = tmp_path / "s"
    original = DQNAgent.update

    def interrupt_once(self, step):
        original(self, step)
        if step == 600:  # a real SIGINT, as from Ctrl-C, mid-run
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(DQNAgent, "update", interrupt_once)
    with pytest.raises(SweepInterrupted) as info:
        sweep("dqn", "CartPole-v1", "0,1", out, steps=1000, overrides=TINY, progress=False)
    monkeypatch.setattr(DQNAgent, "update", original)
    statuses = [r.status for r in info.value.result.results]
    assert statuses == ["interrupted", "pending"]
    assert "at step 600" in info.value.result.results[0].describe()
    path = seed_dir(out, 0)
    assert (path / "checkpoint.pt").exists() and not finished(path)
    assert not seed_dir(out, 1).exists()
    before = (path / "metrics.csv").read_text().splitlines()

    result = sweep("dqn", "CartPole-v1", "0,1", out, overrides=TINY, progress=False)  # steps from the run there
    assert [(r.status, r.resumed) for r in result.results] == [("finished", True), ("finished", False)]
    assert result.ok and finished(path) and finished(seed_dir(out, 1))
    after = (path / "metrics.csv").read_text().splitlines()
    assert after[: len(before)] == before and len(after) > len(before)  # continued, not restarted
    assert _last_logged_step(path) > 900


def test_conflicting_run_is_not_overwritten_and_bad_input_is_one_line(tmp_path, capsys):
    out = tmp_path / "s"
    sweep("dqn", "CartPole-v1", "0", out, steps=300, overrides=TINY, progress=False)
    before = (seed_dir(out, 0) / "config.json").read_text()
    # Same folder, another learning rate: seed 0 conflicts (and is kept), seed 1 is trained.
    result = sweep("dqn", "CartPole-v1", "0-1", out, steps=300, overrides={**TINY, "learning_rate": 1e-4},
                   progress=False)
    assert [r.status for r in result.results] == ["failed", "finished"]
    assert "learning_rate" in result.results[0].error and "another --out" in result.results[0].error
    assert (seed_dir(out, 0) / "config.json").read_text() == before
    assert main(["sweep", "dqn", "--env", "CartPole-v1", "--seeds", "0", "--out", str(out), "--steps", "400",
                 "--no-progress", *[x for item in TINY_SET for x in ("--set", item)]]) == 1  # a failed seed
    assert "total_steps" in capsys.readouterr().out

    new = tmp_path / "new"
    for argv, message in [
        (["--env", "CartPole-v1", "--seeds", "0", "--out", str(new)], "--steps is required"),
        (["--env", "NoSuchEnv-v0", "--seeds", "0", "--out", str(new), "--steps", "10"], "unknown environment"),
        (["--env", "CartPole-v1", "--seeds", "3-1", "--out", str(new), "--steps", "10"], "backwards"),
        (["--env", "CartPole-v1", "--seeds", "0", "--out", str(new), "--steps", "10", "--set", "lr=1"],
         "unknown hyperparameter"),
        (["--env", "CartPole-v1", "--seeds", "0", "--out", str(seed_dir(out, 0)), "--steps", "10"],
         "single run directory"),
    ]:
        assert main(["sweep", "dqn", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    assert main(["sweep", "nope", "--env", "CartPole-v1", "--seeds", "0", "--out", str(new), "--steps", "10"]) == 2
    assert "unknown algorithm" in capsys.readouterr().err
    assert not new.exists()
    with pytest.raises(SweepError, match="env id"):
        sweep("dqn", gym.make("CartPole-v1"), "0", new, steps=10)


def test_failing_seed_and_crashing_worker_do_not_stop_the_others(tmp_path):
    overrides = {**TINY, "learning_starts": 1000, "eval_episodes": 1}
    result = sweep("dqn", TEST_ENV, "0-2", tmp_path, steps=300, jobs=2, overrides=overrides, progress=False)
    by_seed = {r.seed: r for r in result.results}
    assert by_seed[0].status == "finished" and finished(seed_dir(tmp_path, 0))
    assert by_seed[1].status == "failed" and by_seed[1].error == "RuntimeError: seed 1 is cursed"
    assert "seed 1 is cursed" in by_seed[1].traceback
    assert by_seed[2].status == "failed" and "worker process died" in by_seed[2].error
    assert not result.ok and [r.seed for r in result.failed] == [1, 2]


def test_ctrl_c_during_a_pool_sweep_checkpoints_then_rerun_resumes(tmp_path, monkeypatch):
    monkeypatch.setenv("RLCOURSE_TEST_SLOW", "1")  # workers get the parent's environment
    out = tmp_path / "s"

    def interrupt_once_training():
        # Generous: on a loaded 2-core CI machine the workers can be slow to start.
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if all(_last_logged_step(seed_dir(out, s)) > 0 for s in (0, 3)):
                os.kill(os.getpid(), signal.SIGINT)  # to this process only: the sweep forwards it
                return
            time.sleep(0.05)

    # Ctrl-C reaches this process as it would from a user's terminal: through the default
    # handler. Without this the test depends on how pytest was started: a shell without job
    # control starts a background command (`make test &`) with SIGINT ignored, Python keeps
    # SIG_IGN, and the sweep never sees the interrupt, unless an earlier nbclient test in the
    # same worker happened to reset it (asyncio's remove_signal_handler installs the default).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    thread = threading.Thread(target=interrupt_once_training, daemon=True)
    thread.start()
    try:
        result = sweep("dqn", TEST_ENV, "0,3,4", out, steps=1500, jobs=2, overrides=TINY, progress=False)
    except SweepInterrupted as exc:
        interrupted = exc
    else:
        logged = [_last_logged_step(seed_dir(out, s)) for s in (0, 3, 4)]
        pytest.fail(f"the sweep finished without the Ctrl-C: {[r.status for r in result.results]}, "
                    f"watcher alive {thread.is_alive()}, logged steps {logged}")
    finally:
        signal.signal(signal.SIGINT, previous)
    thread.join()
    # Seed 4 was queued (a worker may have prefetched it): it must not start after Ctrl-C.
    assert [r.status for r in interrupted.result.results] == ["interrupted", "interrupted", "pending"]
    for seed in (0, 3):
        assert (seed_dir(out, seed) / "checkpoint.pt").exists() and not finished(seed_dir(out, seed))
    assert not seed_dir(out, 4).exists()
    monkeypatch.delenv("RLCOURSE_TEST_SLOW")
    result = sweep("dqn", TEST_ENV, "0,3,4", out, steps=1500, overrides=TINY, progress=False)
    assert [(r.status, r.resumed) for r in result.results] == [("finished", True), ("finished", True),
                                                               ("finished", False)]


def test_ray_backend_without_ray_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` fail, as when it is not installed
    with pytest.raises(SweepError, match="pip install"):
        sweep("dqn", "CartPole-v1", "0", tmp_path / "s", steps=10, backend="ray", progress=False)
    assert not (tmp_path / "s").exists()


def test_ray_backend(tmp_path, capfd):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, ignore_reinit_error=True)
    try:
        result = sweep("dqn", "CartPole-v1", "0-1", tmp_path, steps=300, backend="ray", overrides=TINY,
                       progress=False)
        assert result.ok, [r.error for r in result.results]
        assert all(finished(seed_dir(tmp_path, s)) for s in (0, 1))
        again = sweep("dqn", "CartPole-v1", "0-1", tmp_path, backend="ray", overrides=TINY, progress=False)
        assert [r.status for r in again.results] == ["skipped", "skipped"]
        # From the command line: each seed's result once, whatever Ray forwards from its workers.
        capfd.readouterr()
        sets = [x for item in TINY_SET for x in ("--set", item)]
        assert main(["sweep", "dqn", "--env", "CartPole-v1", "--seeds", "2-3", "--steps", "300", "--out",
                     str(tmp_path), "--backend", "ray", *sets]) == 0
        captured = capfd.readouterr()
        both = captured.out + captured.err
        assert both.count("seed 2: finished") == 1 and both.count("seed 3: finished") == 1, both
    finally:
        ray.shutdown()
