"""What RL users expect from a training tool: evaluations in view, TensorBoard, evaluating a
run, tuned settings per environment, rerunning from a record, safe run directories, and
output with no surprises."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import rlcourse
from rlcourse.cli import main
from rlcourse.common.evaluation import evaluate_policy as returns_of
from rlcourse.common.runs import RunDir, RunDirError, read_csv
from rlcourse.common.session import show_progress
from rlcourse.compare import run_score
from rlcourse.run import MIN_EVALUATIONS, TrainError, load_agent, make_config
from rlcourse.sweep import sweep

TINY = ["learning_starts=100", "hidden=16,16", "batch_size=16"]


def train_tiny(out: Path, steps: int = 600, **kwargs) -> rlcourse.Run:
    return rlcourse.train("dqn", "CartPole-v1", steps, seed=3, out=out, overrides=TINY, progress=False, **kwargs)


def test_a_short_run_still_gets_a_few_evaluations_and_the_bar_shows_the_latest(tmp_path: Path) -> None:
    run = train_tiny(tmp_path / "run")
    rows = read_csv(tmp_path / "run" / "eval.csv")
    assert len(rows) >= MIN_EVALUATIONS and rows[-1]["step"] == "600"
    assert run.config["eval_every"] == 600 // MIN_EVALUATIONS  # recorded: the interval it used

    class Bar:
        shown: dict = {}

        def set_postfix(self, values, refresh):
            Bar.shown = dict(values)

    class Log:
        last_row = {"step": 5, "eval_return": 123.456}

    class Run:
        eval = Log()

    show_progress(Bar(), Run(), [10.0, 20.0], lag="1.5")
    assert Bar.shown == {"recent_return": "15.0", "eval_return": "123.5", "lag": "1.5"}


def test_tensorboard_gets_the_same_scalars_as_the_csv_files(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train_tiny(tmp_path / "run", tensorboard=True)
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard"))
    events.Reload()
    evals = read_csv(tmp_path / "run" / "eval.csv")
    board = [(e.step, e.value) for e in events.Scalars("eval/eval_return")]
    assert board == [(int(r["step"]), pytest.approx(float(r["eval_return"]))) for r in evals]
    metrics = read_csv(tmp_path / "run" / "metrics.csv")
    returns = [e.value for e in events.Scalars("metrics/episode_return")]
    assert returns == pytest.approx([float(r["episode_return"]) for r in metrics])


def test_evaluate_a_run_from_python_and_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    train_tiny(tmp_path / "run")
    result = rlcourse.evaluate_policy(tmp_path / "run", "CartPole-v1", n_episodes=4, seed=1)
    agent = load_agent(tmp_path / "run")
    env = gym.make("CartPole-v1")
    assert np.array_equal(result.returns, returns_of(env, agent.greedy, 4, 1))  # the same episodes
    low, high = result.ci()
    assert low <= result.mean <= high
    always_left = rlcourse.evaluate_policy(lambda obs: 0, "CartPole-v1", n_episodes=3)
    assert always_left.returns.max() < 20  # a bad policy, evaluated as well
    mine = gym.make("CartPole-v1")
    on_instance = rlcourse.evaluate_policy(agent, mine, n_episodes=4, seed=1)
    assert np.array_equal(on_instance.returns, result.returns)
    mine.reset(seed=0)  # the caller's env is not closed or stepped by the evaluation
    assert main(["evaluate", str(tmp_path / "run"), "--episodes", "4", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert f"mean return {result.mean:.2f} over 4 episodes (95% CI {low:.2f} to {high:.2f}" in out
    assert main(["evaluate", str(tmp_path / "nothing")]) == 2


def test_tuned_settings_apply_below_set_and_are_recorded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert make_config("td3", None, "Pendulum-v1").hidden == (64, 64)
    assert make_config("td3", None, "HalfCheetah-v5").hidden == make_config("td3").hidden == (256, 256)
    assert make_config("td3", ["hidden=32,32"], "Pendulum-v1").hidden == (32, 32)  # --set wins
    short = ["learning_starts=100", "buffer_size=1000"]
    run = rlcourse.train("sac", "Pendulum-v1", 200, out=tmp_path / "tuned", progress=False, overrides=short)
    assert run.config["tuned"]["settings"]["hidden"] == [64, 64]
    assert "benchmarks.continuous" in run.config["tuned"]["source"]
    assert run.config["hyperparameters"]["hidden"] == [64, 64]
    plain = rlcourse.train("sac", "Pendulum-v1", 200, out=tmp_path / "plain", progress=False, overrides=short,
                           tuned=False)
    assert "tuned" not in plain.config and plain.config["hyperparameters"]["hidden"] == [256, 256]
    assert main(["train", "td3", "--show-config", "--env", "Pendulum-v1"]) == 0
    assert "tuned for Pendulum-v1" in capsys.readouterr().out


def test_a_run_is_rerun_from_its_own_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first = train_tiny(tmp_path / "a")
    assert main(["train", "--config", str(tmp_path / "a" / "config.json"), "--out", str(tmp_path / "b"),
                 "--no-progress"]) == 0
    again = rlcourse.Run.load(tmp_path / "b")
    assert again.config["hyperparameters"] == first.config["hyperparameters"]
    assert (again.config["algo"], again.config["seed"], again.config["total_steps"]) == ("dqn", 3, 600)
    assert np.array_equal(again.metrics["episode_return"], first.metrics["episode_return"])
    hyper = tmp_path / "h.yaml"
    hyper.write_text("algo: dqn\nenv: CartPole-v1\nsteps: 300\nseed: 5\nlearning_starts: 100\nhidden: [16, 16]\n")
    assert main(["train", "--config", str(hyper), "--out", str(tmp_path / "c"), "--no-progress",
                 "--set", "batch_size=8"]) == 0
    made = rlcourse.Run.load(tmp_path / "c").config
    assert (made["seed"], made["total_steps"], made["hyperparameters"]["hidden"]) == (5, 300, [16, 16])
    assert made["hyperparameters"]["batch_size"] == 8 and made["hyperparameters"]["learning_starts"] == 100
    capsys.readouterr()


def test_one_run_directory_is_written_by_one_process(tmp_path: Path) -> None:
    config = {"algo": "x", "env_id": "y", "seed": 0, "total_steps": 10, "hyperparameters": {}}
    held = RunDir(tmp_path / "run", config, [])
    with pytest.raises(RunDirError, match="is being written by process"):
        RunDir(tmp_path / "run", config, [], resume=True)
    held.close()
    RunDir(tmp_path / "run", config, [], resume=True).close()  # free again
    code = ("import sys\nfrom rlcourse.common.runs import RunDir, RunDirError\n"
            "try:\n    RunDir(sys.argv[1], {'algo': 'x', 'env_id': 'y', 'seed': 0, 'total_steps': 10, "
            "'hyperparameters': {}}, [], resume=True)\nexcept RunDirError as e:\n    print(e)\n")
    holder = RunDir(tmp_path / "run", config, [], resume=True)
    try:
        other = subprocess.run([sys.executable, "-c", code, str(tmp_path / "run")], capture_output=True, text=True,
                               timeout=120)
    finally:
        holder.close()
    assert "is being written by process" in other.stdout, other.stderr


def test_resume_says_what_is_wrong(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "dqn", "--env", "CartPole-v1", "--steps", "100", "--out", str(tmp_path / "none"),
                 "--resume", "--no-progress"]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()
    train_tiny(tmp_path / "run", steps=500)
    with pytest.raises(RunDirError, match="has already run 500 steps, more than the 300 asked for"):
        rlcourse.train("dqn", "CartPole-v1", 300, seed=3, out=tmp_path / "run", overrides=TINY, progress=False,
                       resume=True)


def test_a_wrapped_env_is_recorded_with_its_wrappers(tmp_path: Path) -> None:
    env = gym.wrappers.RecordEpisodeStatistics(gym.make("CartPole-v1"))
    run = rlcourse.train("dqn", env, 300, out=tmp_path / "run", overrides=TINY, progress=False)
    recorded = run.config["env"]
    assert recorded["id"] == "CartPole-v1" and recorded["wrappers"][0] == "RecordEpisodeStatistics"
    assert "CartPoleEnv" in recorded["class"]


def test_bad_seeds_and_spaces_are_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exited:
        main(["train", "dqn", "--env", "CartPole-v1", "--steps", "100", "--out", str(tmp_path / "r"), "--seed", "-1"])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert "--seed: must be 0 or more, got -1" in err and "Traceback" not in err
    with pytest.raises(TrainError, match="seed must be a non-negative integer"):
        rlcourse.train("dqn", "CartPole-v1", 100, seed=-1, out=tmp_path / "r2", progress=False)
    with pytest.raises(TrainError, match="dqn cannot train on Pendulum-v1"):
        sweep("dqn", "Pendulum-v1", "0-2", tmp_path / "sweep", steps=50, progress=False)
    assert not (tmp_path / "sweep").exists()


def test_a_sweep_reports_each_seed_once_with_rounded_numbers(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "rlcourse.cli", "sweep", "dqn", "--env", "CartPole-v1", "--seeds",
                           "0-1", "--steps", "300", "--out", str(tmp_path / "s"), *sum((["--set", t] for t in TINY),
                                                                                          [])],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    both = done.stdout + done.stderr
    assert both.count("seed 0: finished") == 1 and both.count("seed 1: finished") == 1, both
    assert "None" not in done.stdout
    line = next(x for x in done.stdout.splitlines() if "seed 0: finished" in x)
    shown = line.split("final return: ")[1].rstrip(")")
    assert len(shown.split(".")[1]) == 2  # rounded
    # "final" is one number: the sweep's line, config.json and compare's metric agree.
    run = rlcourse.Run.load(tmp_path / "s" / "seed_0")
    assert float(shown) == pytest.approx(run.config["summary"]["final_return"], abs=0.005)
    assert run_score(run, "final") == run.config["summary"]["final_return"]


def test_the_train_summary_is_rounded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "dqn", "--env", "CartPole-v1", "--steps", "300", "--out", str(tmp_path / "r"),
                 "--no-progress", *sum((["--set", t] for t in TINY), [])]) == 0
    out = capsys.readouterr().out
    summary = out.splitlines()[0]
    assert "None" not in summary and "last evaluation return:" in summary
    final = json.loads((tmp_path / "r" / "config.json").read_text())["summary"]["final_return"]
    assert f"final return (training episodes of the last 10% of steps, as compare's `final`): {final:.2f}" in summary
    numbers = [float(x) for x in __import__("re").findall(r"-?\d+\.\d+", summary)]
    assert numbers and all(len(str(x).split(".")[1]) <= 2 for x in numbers), summary
    assert json.loads((tmp_path / "r" / "config.json").read_text())["finished"]


@pytest.mark.parametrize("fast", ["0", "1"])
def test_lessons_show_a_notebook_progress_bar_and_nothing_on_stderr(fast: str, monkeypatch) -> None:
    # The lessons wrap their training loops in rlcourse.progress: in JupyterLab a widget (display
    # data, never the stderr that grading penalises); in fast mode (CI, grading) nothing at all.
    nbformat = pytest.importorskip("nbformat")
    from nbclient import NotebookClient

    monkeypatch.setenv("RLCOURSE_FAST", fast)
    notebook = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
        "from rlcourse import progress\nfor seed in progress(range(3), desc='runs'):\n    pass")])
    NotebookClient(notebook, timeout=120, kernel_name="python3").execute()
    outputs = notebook.cells[0].outputs
    assert not [o for o in outputs if o.get("name") == "stderr"], outputs
    widgets = [o for o in outputs if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert len(widgets) == (1 if fast == "0" else 0) and len(outputs) == len(widgets), outputs


def test_every_lesson_that_trains_shows_its_progress() -> None:
    # A lesson cell that trains several runs iterates over them with rlcourse.progress.
    root = Path(__file__).resolve().parent.parent
    for path in sorted(root.glob("solutions/*/*.ipynb")):
        cells = ["".join(c["source"]) for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"]
        training = [s for s in cells if "progress=False" in s and "for " in s]
        for source in training:
            assert "progress(" in source.replace("progress=False", ""), f"{path.name}: {source[:200]}"
