"""The ``rlcourse`` command line: one entry point, one subcommand per task.

To add a subcommand, write ``_register_<name>(subparsers)``, which adds its parser with
``set_defaults(run=...)`` (``run`` takes the parsed arguments and returns the exit code), and
append it to :data:`SUBCOMMANDS`. Heavy imports (nbgrader, torch) belong inside ``run`` so that
``rlcourse --help`` stays instant.

Exit codes: 0 success; 1 the command ran and found a problem (``release --check`` out of
date, a source notebook nbgrader refuses); 2 bad input (unknown lesson, missing folder).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import yaml

from autograder.config import DEFAULT_CELL_TIMEOUT, DEFAULT_STUDENT_TIMEOUT, default_course_root
from rlcourse import __version__
from rlcourse.common.config import ConfigError
from rlcourse.common.runs import RunDirError, load_run
from rlcourse.datasets import DatasetError, collect_dataset, describe, load_dataset
from rlcourse.evaluate import evaluate_policy
from rlcourse.run import ALGORITHMS, TrainError, config_class, load_agent, make_config, train
from rlcourse.sweep import SweepError, SweepInterrupted, sweep
from rlcourse.tuned import tuned_settings
from rlcourse.video import record_policy

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class CommandError(Exception):
    """A failure to report as one line (no traceback), with its exit code."""

    def __init__(self, message: str, code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.code = code


@contextmanager
def _one_line_errors(usage=(), failed=()) -> Iterator[None]:
    """Exceptions of the ``usage`` types (bad input: exit 2) and of the ``failed`` types (exit 1)
    become a :class:`CommandError`: their message on one line, no traceback."""
    try:
        yield
    except usage as exc:
        raise CommandError(str(exc), EXIT_USAGE) from None
    except failed as exc:
        raise CommandError(str(exc), EXIT_FAILED) from None


@contextmanager
def _course_errors(*failed: type[Exception]) -> Iterator[None]:
    """autograder's errors: a UsageError is bad input, any other CourseError (or ``failed``) a failure."""
    from autograder.course import CourseError, UsageError

    with _one_line_errors(usage=UsageError, failed=(CourseError, *failed)):
        yield


def _require(args: argparse.Namespace, *names: str) -> None:
    """Bad input unless each option in ``names`` has a value. Checked here, not by argparse: train's
    --config may supply them, and --show-config needs none."""
    missing = [f"--{name}" for name in names if getattr(args, name) is None]
    if missing:
        raise CommandError(f"missing {', '.join(missing)}", EXIT_USAGE)


def _int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: a whole number, ``minimum`` or more."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be {minimum} or more, got {value}")
        return value

    return parse


def _course_root_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--course-root", type=Path, default=None, metavar="DIR",
                        help="course folder holding solutions/ and lessons/ (default: $RLCOURSE_COURSE_ROOT, else "
                        "the current folder when it holds solutions/, else this repository); the command says which "
                        "it used")


def _say_course_root(args: argparse.Namespace) -> None:
    root = Path(args.course_root).resolve() if args.course_root is not None else default_course_root()
    print(f"course: {root}")


def _print_grading_files(out_dir: Path) -> None:
    print(f"grades:   {out_dir / 'grades.csv'}\ntotals:   {out_dir / 'totals.csv'}\nfeedback: {out_dir / 'feedback'}/")


def _register_release(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "release", help="regenerate lessons/ from solutions/ (nbgrader generate_assignment)",
        description="Regenerate the student notebooks lessons/<id>/<id>.ipynb from the nbgrader source notebooks "
        "solutions/<id>/<id>.ipynb: solutions become stubs, hidden tests are removed. Output is deterministic, so "
        "committed lessons/ can be checked against a fresh release (--check).")
    p.add_argument("lesson", nargs="?", metavar="LESSON", help="lesson id (default: every lesson)")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 and list the lessons whose lessons/ copy is out of date")
    _course_root_argument(p)
    p.set_defaults(run=_run_release)


def _run_release(args: argparse.Namespace) -> int:
    from autograder.release import release_lessons

    with _course_errors():
        _say_course_root(args)
        report = release_lessons(args.course_root, args.lesson, check=args.check)
    for message in report.errors.values():
        print(f"rlcourse release: error: {message}", file=sys.stderr)
    if report.outdated:  # only with --check, which writes nothing
        print("out of date (run `rlcourse release`): " + ", ".join(report.outdated))
        return EXIT_FAILED
    for name in report.written:
        print(f"released {name}")
    if report.unchanged:
        print(f"{'up to date' if args.check else 'unchanged'}: {', '.join(report.unchanged)}")
    if not (args.check or report.written or report.unchanged or report.errors):
        print("no lessons found")
    return EXIT_FAILED if report.errors else EXIT_OK


def _register_feedback(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "feedback", help="after grading by hand in the formgrader: rebuild feedback, grades.csv and totals.csv",
        description="Rebuild OUT/feedback/<student>.html, OUT/grades.csv and OUT/totals.csv from OUT's "
        "records and its gradebook, grading nothing: the scores and comments entered by hand in the "
        "formgrader (`nbgrader formgrader`, run in OUT) are then in every student's feedback and in "
        "the totals (status graded_by_hand). Rerunning `rlcourse grade` does the same.")
    p.add_argument("lesson", metavar="LESSON", help="lesson id, e.g. 01_value_iteration")
    p.add_argument("--out", type=Path, required=True, metavar="OUT", help="the results folder of `rlcourse grade`")
    p.set_defaults(run=_run_feedback)


def _run_feedback(args: argparse.Namespace) -> int:
    from autograder.grade import refresh_feedback

    with _course_errors():
        report = refresh_feedback(args.lesson, args.out)
    by_hand = sum(1 for r in report.rows if r["status"] == "graded_by_hand")
    print(f"{report.lesson}: feedback rebuilt for {len(report.results)} students ({by_hand} answers graded by hand)")
    _print_grading_files(report.out_dir)
    return EXIT_OK


def _register_grade(subparsers: argparse._SubParsersAction) -> None:
    # the cores this process may use (no affinity on macOS and Windows)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    p = subparsers.add_parser(
        "grade", help="autograde a lesson's submissions; write grades.csv and feedback",
        description="Grade every student of one lesson: student code runs in a sandbox (--sandbox) and "
        "is scored outside it against the lesson's grading spec (autograder/lessons/LESSON.py); lessons "
        "without a spec are graded by plain nbgrader (autograde + generate_feedback). SUBMISSIONS holds "
        "one folder per student, named by student id, with LESSON.ipynb inside (nbgrader's "
        "submitted/<student>/<lesson>/ layout works too), or is a Canvas, Moodle or Gradescope download, "
        "or a zip of any of these (extracted into OUT/submissions, refusing '..', absolute paths and links, "
        "capped in size and file count). Writes OUT/grades.csv (student_id,question,score,max_score,status), "
        "OUT/totals.csv (one row per student), OUT/feedback/<student_id>.html and the nbgrader gradebook "
        "OUT/gradebook.db. Rerunning with the same OUT regrades only changed submissions and puts scores "
        "entered by hand in the formgrader into the feedback (as `rlcourse feedback` does).",
        epilog="Exit status is 0 once grading finished, even when some submissions could not "
        "be graded (their rows say why: missing_notebook, malformed_notebook, link_refused, too_large, "
        "timeout, error...; docs/instructors.md lists them), 2 when SUBMISSIONS holds no submission.")
    p.add_argument("lesson", metavar="LESSON", help="lesson id, e.g. 01_value_iteration")
    p.add_argument("submissions", type=Path, metavar="SUBMISSIONS", help="folder of student folders, or a zip of them")
    p.add_argument("--out", type=Path, required=True, metavar="OUT", help="results folder")
    p.add_argument("--jobs", type=_int_at_least(1), default=cores, metavar="N",
                   help="students graded in parallel (default: the usable cores, here %(default)s)")
    p.add_argument(
        "--sandbox", choices=("auto", "bwrap", "none"), default="auto",
        help="isolation of student code, for lessons with a grading spec (others run in plain nbgrader): bwrap = "
        "bubblewrap namespaces (only a scratch folder writable; solutions/, the gradebook and other submissions "
        "invisible; no network), an error if bwrap is missing; none = no namespaces, only rlimits, a process group, "
        "another uid when run as root and no network where the kernel allows, with course files readable to student "
        "code; auto (default) = bwrap when it works, else none with a warning")
    p.add_argument("--timeout", type=_int_at_least(1), default=DEFAULT_CELL_TIMEOUT, metavar="SECONDS",
                   help=f"limit per notebook cell (default {DEFAULT_CELL_TIMEOUT})")
    p.add_argument("--student-timeout", type=_int_at_least(1), default=DEFAULT_STUDENT_TIMEOUT, metavar="SECONDS",
                   help=f"limit for one student's whole grading (default {DEFAULT_STUDENT_TIMEOUT})")
    p.add_argument("--force", action="store_true",
                   help="regrade unchanged submissions too; if the lesson source changed since OUT was graded, "
                   "start OUT afresh (discards manual grades stored there)")
    p.add_argument(
        "--backend", choices=("local", "ray"), default="local",
        help="local (default): worker processes on this machine; ray: the same workers as Ray actors on "
        "the cluster named by RAY_ADDRESS (e.g. auto), else a local Ray. On a multi-node cluster the "
        "course folder and OUT must be on a filesystem shared by all nodes, at the same paths")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _course_root_argument(p)
    p.set_defaults(run=_run_grade)


def _run_grade(args: argparse.Namespace) -> int:
    from autograder.grade import grade_lesson
    from autograder.intake import printable

    with _course_errors():
        _say_course_root(args)
        report = grade_lesson(args.lesson, args.submissions, args.out, jobs=args.jobs, cell_timeout=args.timeout,
                              student_timeout=args.student_timeout, course_root=args.course_root, force=args.force,
                              progress=not args.no_progress and sys.stderr.isatty(), sandbox=args.sandbox,
                              backend=args.backend)
    graded = [r for r in report.results.values() if r.status == "graded"]
    print(f"{report.lesson}: {len(report.results)} students, {len(graded)} graded, "
          f"{len(report.results) - len(graded)} not gradable, {len(report.skipped)} unchanged since the last run")
    # Student ids, names and messages are the students' text: never raw on a terminal.
    if report.ignored:
        print(f"  ignored (not student folders): {', '.join(printable(n) for n in report.ignored)}")
    for result in sorted(report.results.values(), key=lambda r: r.student_id):
        if result.status != "graded" or result.message:
            print(f"  {printable(result.student_id)}: {result.status}: {printable(result.message, 600)}")
    _print_grading_files(report.out_dir)
    return EXIT_OK


def _register_train(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help="train a reference agent; writes a run directory",
        description="Train ALGO on a gymnasium environment and write the run directory DIR: config.json "
        "(hyperparameters, seed, package versions), metrics.csv (one row per training episode), eval.csv "
        "(deterministic policy at intervals) and a checkpoint, which Ctrl-C saves too (--resume continues from it). "
        "With --dataset FILE the agent learns offline, from the dataset only (bcq needs one; ddpg and td3 accept "
        "one): --steps and every interval count gradient updates, the env only measures the policy, and metrics.csv "
        "holds one monitoring episode of the current policy per log_every updates.",
        epilog="Hyperparameters of an algorithm: rlcourse train ALGO --show-config. "
        "Datasets: rlcourse dataset collect --help")
    p.add_argument("algo", metavar="ALGO", nargs="?", help=", ".join(ALGORITHMS) + " (or from --config)")
    p.add_argument("--env", metavar="ENV", help="gymnasium env id, e.g. CartPole-v1")
    p.add_argument("--steps", type=_int_at_least(1), metavar="N",
                   help="environment steps to train for; with --dataset, gradient updates")
    p.add_argument("--seed", type=_int_at_least(0), default=None, metavar="S",
                   help="seed for everything (default 0, or the --config file's)")
    p.add_argument("--out", type=Path, metavar="DIR", help="run directory to create (or resume)")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="rerun a run from its record: a run's config.json (algorithm, env, steps, seed and every "
                   "hyperparameter), or a YAML/JSON file of hyperparameters (with algo, env, steps, seed if it "
                   "has them); --env, --steps, --seed and --set given as well take precedence")
    p.add_argument("--tensorboard", action="store_true",
                   help="also log every metric as TensorBoard scalars into DIR/tensorboard (needs tensorboard)")
    p.add_argument("--no-tuned", action="store_true",
                   help="ignore the settings tuned for this env (rlcourse.tuned; --show-config --env ENV shows them)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a hyperparameter; repeatable, e.g. --set learning_rate=1e-3")
    p.add_argument("--randomize", action="append", default=[], metavar="NAME=LOW:HIGH[:log]",
                   help="domain randomisation, for envs with physical parameters (rlcourse/CartPoleVariable-v0, "
                   "rlcourse/PendulumVariable-v0): draw NAME from [LOW, HIGH] at every episode, uniformly or with "
                   ":log log-uniformly; repeatable or comma-separated, e.g. --randomize masspole=0.05:1.0,length="
                   "0.25:1.0:log; --set randomize=... is the same. config.json records it under env.kwargs")
    p.add_argument("--resume", action="store_true", help="continue the interrupted run in DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--video", action="store_true",
                   help="at the end, render one episode of the greedy policy to DIR/video.gif")
    p.add_argument("--dataset", type=Path, metavar="FILE",
                   help="learn offline from this dataset only (rlcourse dataset collect); for bcq, ddpg, td3")
    p.add_argument("--backend", choices=("local", "ray"),
                   help="impala only: actors as local processes (default) or Ray actors (a local Ray, or the "
                   "cluster of --set ray_address=auto); same as --set backend=...")
    p.add_argument("--show-config", action="store_true", help="print ALGO's hyperparameters and exit")
    p.set_defaults(run=_run_train, base_hyperparameters=None, env_kwargs=None)


def _run_train(args: argparse.Namespace) -> int:
    if args.config is not None:
        _apply_config_file(args)
    if args.algo is None:
        raise CommandError("missing ALGO (or --config FILE that names one)", EXIT_USAGE)
    if args.algo not in ALGORITHMS:
        raise CommandError(f"unknown algorithm {args.algo!r}; choose one of: {', '.join(ALGORITHMS)}", EXIT_USAGE)
    if args.show_config:
        print(f"{args.algo} hyperparameters (name = default):")
        print(config_class(args.algo).help_text())
        tuned = tuned_settings(args.algo, args.env) if not args.no_tuned else None
        if tuned is not None:
            settings, source = tuned
            print(f"tuned for {args.env} (applied below --set; chosen by {source}):")
            print("\n".join(f"  {k} = {v!r}" for k, v in settings.items()))
        elif args.env:
            print(f"no tuned settings for {args.algo} on {args.env}: the defaults above apply")
        return EXIT_OK
    _require(args, "env", "steps", "out")
    if args.resume and not (args.out / "config.json").is_file():
        raise CommandError(f"nothing to resume in {args.out}: it holds no run (drop --resume to start one)",
                           EXIT_USAGE)
    args.seed = 0 if args.seed is None else args.seed
    if args.backend is not None:
        if args.algo != "impala":
            raise CommandError(f"--backend is for impala's actors; {args.algo} runs in one process "
                               "(rlcourse sweep --backend ray spreads seeds over Ray)", EXIT_USAGE)
        args.overrides = [*args.overrides, f"backend={args.backend}"]
    # --set randomize=... is --randomize: it configures the env, not the algorithm
    randomize = [*args.randomize, *(o.split("=", 1)[1] for o in args.overrides if _is_randomize(o))]
    args.overrides = [o for o in args.overrides if not _is_randomize(o)]
    with _one_line_errors(usage=(TrainError, ConfigError, RunDirError)):
        # --config's hyperparameters, then --set on top; bad input fails here, before any work
        config = make_config(args.algo, args.base_hyperparameters, None if args.no_tuned else args.env)
        config = config.with_overrides(args.overrides)
        overrides = args.overrides
        if args.base_hyperparameters:
            overrides = {k: getattr(config, k) for k in config.field_names()}
        env_kwargs = _env_kwargs(args.env_kwargs, randomize)
        if args.resume:
            _check_resumed_env(args.out, args.env, env_kwargs)
        env = _training_env(args.env, env_kwargs)
        run = train(args.algo, env, args.steps, seed=args.seed, out=args.out, overrides=overrides,
                    resume=args.resume, progress=not args.no_progress, video=args.video, dataset=args.dataset,
                    tensorboard=args.tensorboard, tuned=not args.no_tuned)
    summary = run.config.get("summary", {})
    last_eval = f"{run.eval['eval_return'][-1]:.2f}" if run.eval else "none"
    trained = f"{args.algo} on {run.config['env_id']} seed {args.seed}"
    if summary.get("offline"):
        print(f"{trained}: {summary.get('updates')} gradient updates from {run.config['dataset']['transitions']} "
              f"transitions of {args.dataset}, last evaluation return: {last_eval}")
    else:
        final = summary.get("final_return")
        final = f"{final:.2f}" if isinstance(final, (int, float)) else "none (no episode finished)"
        print(f"{trained}: {summary.get('steps')} steps, {summary.get('episodes')} episodes; final return (training "
              f"episodes of the last 10% of steps, as compare's `final`): {final}; last evaluation return: {last_eval}")
    print(f"run directory: {run.path}")
    if args.video:
        print(f"video: {run.path / 'video.gif'}")
    return EXIT_OK


def _is_randomize(override: str) -> bool:
    return override.partition("=")[0].strip() == "randomize"


def _env_kwargs(recorded: dict | None, randomize: list[str]) -> dict:
    """The env's keyword arguments: those recorded in --config's run (if any), with --randomize's
    ranges (checked, in the [low, high, scale] spelling that config.json keeps) replacing its ranges."""
    from rlcourse.envs.randomization import parse_ranges

    kwargs = dict(recorded or {})
    try:
        if randomize:
            kwargs["randomize"] = parse_ranges(randomize)
        if "randomize" in kwargs:
            kwargs["randomize"] = {name: r.as_list() for name, r in parse_ranges(kwargs["randomize"]).items()}
    except ValueError as exc:
        raise TrainError(f"--randomize: {exc}") from None
    return kwargs


def _recorded_env_kwargs(config: dict) -> dict:
    """The keyword arguments a run's env was made with (config.json's env.kwargs; none for an env id)."""
    env = config.get("env")
    kwargs = dict(env.get("kwargs") or {}) if isinstance(env, dict) else {}
    kwargs.pop("render_mode", None)  # how it was shown, not what it was
    return kwargs


def _training_env(env_id: str, kwargs: dict):
    """``env_id`` itself, or the env made from it with ``kwargs`` (its spec, and so config.json, keeps them)."""
    if not kwargs:
        return env_id
    import gymnasium as gym

    import rlcourse.envs  # noqa: F401  (registers the rlcourse/ ids)

    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise TrainError(f"unknown environment {env_id!r}: {exc}") from None
    except ValueError as exc:  # a range the env refused (an unknown parameter)
        raise TrainError(f"--randomize: {exc}") from None
    except TypeError:  # the env's constructor refused a keyword
        hint = (" (--randomize needs an env with physical parameters: rlcourse/CartPoleVariable-v0 or "
                "rlcourse/PendulumVariable-v0)" if "randomize" in kwargs else "")
        raise TrainError(f"{env_id} does not take the keyword arguments {', '.join(kwargs)}{hint}") from None


def _check_resumed_env(out: Path, env_id: str, kwargs: dict) -> None:
    """A resumed run must go on in the env it started in, randomisation included."""
    config_path = out / "config.json"
    if not config_path.is_file():
        return
    saved = json.loads(config_path.read_text())
    saved_kwargs = _env_kwargs(_recorded_env_kwargs(saved), [])
    if saved.get("env_id") == env_id and json.loads(json.dumps(kwargs)) != saved_kwargs:
        raise TrainError(f"cannot resume {out}: it started on {env_id} with {saved_kwargs or 'no keyword arguments'}"
                         f", not {kwargs or 'none'}; pass the same --randomize, or resume with --config "
                         f"{config_path} --resume")


def _apply_config_file(args: argparse.Namespace) -> None:
    """Fill ALGO, --env, --steps and --seed (where not given) and the base hyperparameters from --config:
    a run's config.json, or a YAML/JSON mapping of hyperparameters, maybe with algo, env, steps, seed."""
    path = args.config
    try:
        text = path.read_text(encoding="utf-8")
        data = yaml.safe_load(text) if path.suffix in (".yaml", ".yml") else json.loads(text)
    except Exception as exc:  # OSError, json's ValueError, yaml.YAMLError
        raise CommandError(f"cannot read --config {path}: {exc}", EXIT_USAGE) from None
    if not isinstance(data, dict):
        raise CommandError(f"--config {path} must hold a mapping (a run's config.json or hyperparameters)",
                           EXIT_USAGE)
    record = {k: data[k] for k in ("algo", "env", "env_id", "steps", "total_steps", "seed") if k in data}
    hyperparameters = data.get("hyperparameters")
    if hyperparameters is None:  # a file of hyperparameters, maybe with algo, env, steps, seed
        hyperparameters = {k: v for k, v in data.items() if k not in record}
    if args.algo is not None and record.get("algo") not in (None, args.algo):
        raise CommandError(f"--config {path} is a run of {record['algo']}, not {args.algo}", EXIT_USAGE)
    args.algo = args.algo or record.get("algo")
    recorded_env = record.get("env_id") or (record["env"] if isinstance(record.get("env"), str) else None)
    if args.env in (None, recorded_env):  # the run's env as it was made (randomisation included)
        args.env_kwargs = _recorded_env_kwargs(data)
    args.env = args.env or recorded_env
    args.steps = args.steps or record.get("total_steps") or record.get("steps")
    if args.seed is None and record.get("seed") is not None:
        args.seed = int(record["seed"])
    args.base_hyperparameters = dict(hyperparameters)


def _register_evaluate(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate", help="evaluate a trained run's greedy policy: mean return with a 95%% CI",
        description="Load the agent of run directory RUN (its config.json and checkpoint), run its greedy policy for "
        "--episodes episodes with fixed seeds and print the mean return with a 95% bootstrap confidence interval. "
        "With --across, do so at every point of a grid of physical parameters and write RUN/across_NAME.csv "
        "(NAME, mean_return, ci_low, ci_high, min_return, max_return, episodes) and RUN/across_NAME.png.",
        epilog="Exit status: 0 when evaluated, 2 for bad input (no such run, an unknown parameter, a malformed grid).")
    p.add_argument("run_dir", type=Path, metavar="RUN", help="a run directory of rlcourse train")
    p.add_argument("--episodes", type=_int_at_least(1), default=10, metavar="N", help="episodes (default 10)")
    p.add_argument("--env", metavar="ENV",
                   help="env id to evaluate on (default: the run's); another one needs the same spaces, e.g. a "
                   "variant with other physics")
    p.add_argument("--seed", type=_int_at_least(0), default=0, metavar="S",
                   help="seed of the evaluation episodes (default 0)")
    p.add_argument("--video", action="store_true", help="also render one episode to RUN/evaluate.gif")
    p.add_argument("--across", action="append", default=[], metavar="NAME=LOW:HIGH:N",
                   help="evaluate at N values of the physical parameter NAME from LOW to HIGH (NAME=LOW:HIGH:N:log: "
                   "log-spaced; NAME=V1,V2,...: these values), the others as the run's env has them; repeatable "
                   "(every combination). CartPole-v1 and Pendulum-v1 runs are evaluated on their variants "
                   "rlcourse/CartPoleVariable-v0 and rlcourse/PendulumVariable-v0, a randomised run at fixed points")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (with --across)")
    p.set_defaults(run=_run_evaluate)


def _run_evaluate(args: argparse.Namespace) -> int:
    if args.across:
        return _run_evaluate_across(args)
    with _one_line_errors(usage=(TrainError, RunDirError, ValueError)):
        env = args.env or load_run(args.run_dir)["config"]["env_id"]
        agent = load_agent(args.run_dir, env)
        result = evaluate_policy(agent, env, args.episodes, args.seed)
    print(result.summary())
    if args.video:
        shown = record_policy(agent.greedy, env, args.run_dir / "evaluate.gif", seed=args.seed)
        print(f"video: {shown['path']} ({shown['frames']} frames, return {shown['return']:.2f})")
    return EXIT_OK


def _run_evaluate_across(args: argparse.Namespace) -> int:
    from rlcourse.evaluate import evaluate_across, parse_grid

    if args.video:
        raise CommandError("--video shows one env; run it without --across", EXIT_USAGE)
    with _one_line_errors(usage=(TrainError, RunDirError, ValueError)):
        grid = parse_grid(args.across)  # a malformed grid fails before the run is read
        config = load_run(args.run_dir)["config"]
        env, kwargs = (args.env, {}) if args.env else (config["env_id"], _recorded_env_kwargs(config))
        result = evaluate_across(args.run_dir, grid, env, args.episodes, args.seed, env_kwargs=kwargs,
                                 progress=not args.no_progress)
    stem = "across_" + "_".join(re.sub(r"[^\w.-]+", "-", name) for name in grid)
    csv_path = result.write_csv(args.run_dir / f"{stem}.csv")
    png_path = args.run_dir / f"{stem}.png"
    result.plot(png_path)
    print(f"{result.env_id}, {args.episodes} episodes per point:\n{result.summary()}")
    print(f"table: {csv_path}\nplot:  {png_path}")
    return EXIT_OK


def _register_dataset(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "dataset", help="collect or inspect a fixed dataset of transitions for offline (batch) RL",
        description="Fixed datasets of transitions for offline RL (rlcourse train bcq|ddpg|td3 --dataset FILE).")
    actions = p.add_subparsers(dest="dataset_action", metavar="ACTION", required=True)
    c = actions.add_parser(
        "collect", help="run a behaviour policy and save its transitions to one .npz file",
        description="Step ENV --steps times with a behaviour policy and save the transitions (obs, actions, rewards, "
        "next_obs, terminated, truncated; the real final observation on truncation) to FILE, with their provenance "
        "(policy and its run, noise, steps, seed, env, package versions) inside it and in FILE.json. The behaviour "
        "policy is the greedy policy of a trained continuous-action agent (a run directory of rlcourse train) or "
        "uniform random actions, each action perturbed as --noise and --random-prob say (--noise 0.3 --random-prob "
        "0.3: the 'imperfect demonstrations' of Fujimoto et al. 2019).",
        epilog="Exit status: 0 when saved, 2 for bad input (no such run, an existing FILE, noise < 0, P outside "
        "[0, 1]). Train on it: rlcourse train bcq --env ENV --dataset FILE --steps UPDATES --out DIR")
    c.add_argument("--policy", metavar="RUN_DIR|random", help="a run directory (its greedy policy) or 'random'")
    c.add_argument("--env", metavar="ENV", help="gymnasium env id (default: the run directory's env)")
    c.add_argument("--steps", type=_int_at_least(1), metavar="N", help="transitions to collect")
    c.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                   help="std of the Gaussian action noise, fraction of each dimension's half-range (default 0)")
    c.add_argument("--random-prob", type=float, default=0.0, metavar="P",
                   help="probability of a uniformly random action instead (default 0)")
    c.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the env and the noise (default 0)")
    c.add_argument("--out", type=Path, metavar="FILE", help="the .npz file to write (must not exist)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    c.set_defaults(run=_run_dataset_collect)
    i = actions.add_parser("info", help="print a dataset's size and provenance",
                           description="Print the size, behaviour policy, noise, seed and returns of a dataset file.")
    i.add_argument("file", type=Path, metavar="FILE")
    i.set_defaults(run=_run_dataset_info)


def _run_dataset_collect(args: argparse.Namespace) -> int:
    _require(args, "policy", "steps", "out")
    env = args.env
    if env is None:
        config = Path(args.policy) / "config.json"
        if args.policy == "random":
            raise CommandError("missing --env (a random policy needs one)", EXIT_USAGE)
        if not config.is_file():
            raise CommandError(f"--policy must be a run directory (with config.json) or 'random', got "
                               f"{args.policy!r}", EXIT_USAGE)
        env = json.loads(config.read_text()).get("env_id")
    with _one_line_errors(usage=DatasetError):
        dataset = collect_dataset(args.policy, env, args.steps, noise=args.noise, random_prob=args.random_prob,
                                  seed=args.seed, out=args.out, progress=not args.no_progress)
    print(describe(dataset, args.out))
    return EXIT_OK


def _run_dataset_info(args: argparse.Namespace) -> int:
    with _one_line_errors(usage=DatasetError):
        print(describe(load_dataset(args.file), args.file))
    return EXIT_OK


def _register_sweep(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sweep", help="train one algorithm over many seeds; one run directory per seed",
        description="Train ALGO on ENV once per seed, each run in DIR/seed_<seed>/ (the run directory of "
        "`rlcourse train`). Resumable: rerunning the same command skips finished seeds, resumes interrupted "
        "ones from their checkpoint and starts the missing ones. A seed that fails is reported with its error "
        "and the others carry on. Ctrl-C asks the running seeds to save a checkpoint and stop.",
        epilog="Exit status: 0 when every seed has a finished run, 1 when some seed failed, 2 for bad input, "
        "130 when interrupted. Compare two sweeps with `rlcourse compare DIR_A DIR_B`.")
    p.add_argument("algo", metavar="ALGO", help="an algorithm of `rlcourse train` (dqn, ddqn, ...)")
    p.add_argument("--env", required=True, metavar="ENV", help="gymnasium env id, e.g. CartPole-v1")
    p.add_argument("--seeds", required=True, metavar="SEEDS",
                   help="0-9 (both ends included), 0,2,5, 3, or a mix such as 0-4,10")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="sweep folder (one subfolder per seed)")
    p.add_argument("--steps", type=_int_at_least(1), metavar="N",
                   help="environment steps per seed (default: the budget of the runs already in DIR)")
    p.add_argument("--jobs", type=_int_at_least(1), default=None, metavar="N",
                   help="seeds trained at once: local default 1 (in this process), N > 1 a pool of N worker "
                   "processes; ray default: as many as the cluster's CPUs allow")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local processes (default) or Ray (local, or the cluster in $RAY_ADDRESS; needs ray)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a hyperparameter for every seed; repeatable, e.g. --set learning_rate=1e-3")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or per-seed status lines")
    p.set_defaults(run=_run_sweep)


def _print_sweep(result) -> None:
    for seed_result in result.results:
        print(f"  {seed_result.describe()}")
    print(f"{result.counts()}; runs in {result.out}")


def _run_sweep(args: argparse.Namespace) -> int:
    progress = False if args.no_progress else (True if sys.stderr.isatty() else "lines")
    try:
        with _one_line_errors(usage=(SweepError, TrainError, ConfigError, RunDirError)):
            result = sweep(args.algo, args.env, args.seeds, args.out, steps=args.steps, jobs=args.jobs,
                           backend=args.backend, overrides=args.overrides, progress=progress)
    except SweepInterrupted as exc:  # what was saved; main() then reports the interrupt
        _print_sweep(exc.result)
        raise
    _print_sweep(result)
    return EXIT_OK if not result.failed else EXIT_FAILED


COMPARE_METRICS = ("final", "auc", "eval")  # rlcourse.compare.METRICS, kept here so --help stays instant


def _register_compare(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "compare", help="compare groups of runs (sweeps): table, Welch test, CIs, power; IQM and profiles over tasks",
        description="Compare the finished runs in DIR_A, DIR_B, ... (folders of run directories, such as the "
        "--out of `rlcourse sweep`, or folders of such folders, one per task), one score per run. Two groups "
        "on one task: per group n, mean, std, 95% bootstrap CI; between them the difference and its CI, Welch "
        "t and p, P(A > B), power, seeds needed for 80% power; a warning when the groups differ in more than "
        "one setting. More groups, or runs on several tasks: per task and group the same table, and over "
        "tasks the IQM with a stratified bootstrap CI and P(group > DIR_A), with performance profiles. The "
        "report goes to REPORT_DIR/report.md with its plots (curves.png: the metric against env steps).",
        epilog="Metrics: final = mean training episode return over the last 10% of env steps (what `rlcourse train` "
        "and `sweep` print as the final return); auc = average of the training-return curve over the steps (normalised "
        "area under it); eval = the last evaluation return of the deterministic policy. Exit status: 0 when compared, "
        "2 for bad input (a group with fewer than 2 finished runs, a missing folder).")
    p.add_argument("dirs", type=Path, nargs="+", metavar="DIR", help="folders of runs, one per group (two or more)")
    p.add_argument("--metric", choices=COMPARE_METRICS, default="final", help="per-run score (default final)")
    p.add_argument("--out", type=Path, default=None, metavar="REPORT_DIR",
                   help="where report.md and the plots go (default: ./compare_<A>_vs_<B>...)")
    p.add_argument("--labels", nargs="+", default=None, metavar="NAME",
                   help="names of the groups in the report, one per folder (default: the folder names)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the bootstrap (default 0)")
    p.set_defaults(run=_run_compare)


def _run_compare(args: argparse.Namespace) -> int:
    from rlcourse.compare import CompareError, Comparison, compare_folders, group_labels

    if len(args.dirs) < 2:
        raise CommandError("compare needs at least two folders of runs (one per group)", EXIT_USAGE)
    with _one_line_errors(usage=CompareError):
        names = group_labels(args.dirs, args.labels)
        slugs = (re.sub(r"[^\w.-]+", "-", n).strip("-") or "group" for n in names)
        out = args.out or Path("compare_" + "_vs_".join(slugs))
        result = compare_folders(args.dirs, metric=args.metric, out=out, labels=names, seed=args.seed)
    for warning in result.warnings:
        print(f"rlcourse compare: warning: {warning}", file=sys.stderr)
    markdown = result.to_markdown(include_warnings=False) if isinstance(result, Comparison) else result.to_markdown()
    print(markdown, end="")  # a Comparison's warnings went to stderr, not into its table
    print(f"\nreport: {out / 'report.md'}\nplots:  {', '.join(str(p) for p in sorted(out.glob('*.png')))}")
    return EXIT_OK


def _register_check(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "check", help="students: run a lesson notebook's visible checks the way the grader does",
        description="Run the visible checks of NOTEBOOK (your lessons/<id>/<id>.ipynb, or a copy named <id>.ipynb) the "
        "way `rlcourse grade` runs them: the lesson's setup and test cells with your answer cells, in a fresh process "
        "with the grader's limits and small budgets (experiment cells are not run). Prints per question its points, "
        "passed/FAILED and the check's message. Needs the released lessons/ only, not solutions/.",
        epilog="Exit status: 0 when the checks ran (even if some failed), 1 when the notebook could not be "
        "run at all, 2 for bad input (missing file, not a notebook, unknown lesson). The hidden tests of "
        "the grader use other inputs: passing the visible checks is necessary, not sufficient.")
    p.add_argument("notebook", type=Path, metavar="NOTEBOOK",
                   help="e.g. lessons/01_value_iteration/01_value_iteration.ipynb")
    p.add_argument("--sandbox", choices=("auto", "bwrap", "none"), default="none",
                   help="isolation as in `rlcourse grade --sandbox` (default none: it is your own code)")
    p.add_argument("--timeout", type=_int_at_least(1), default=DEFAULT_CELL_TIMEOUT, metavar="SECONDS",
                   help=f"limit per cell, as the grader's (default {DEFAULT_CELL_TIMEOUT})")
    _course_root_argument(p)
    p.set_defaults(run=_run_check)


def _run_check(args: argparse.Namespace) -> int:
    from autograder.check import check_notebook

    with _course_errors(RuntimeError):  # a RuntimeError: the harness could not run the notebook at all
        report = check_notebook(args.notebook, course_root=args.course_root, sandbox=args.sandbox,
                                cell_timeout=args.timeout)
    print(report.summary())
    return EXIT_OK


SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _register_release, _register_grade, _register_feedback, _register_train, _register_evaluate, _register_dataset,
    _register_sweep, _register_compare, _register_check,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rlcourse", description="rlcourse: reinforcement-learning courseware. Instructors release lessons "
        "and grade submissions; everyone can train and compare the reference agents.",
        epilog="Run `rlcourse COMMAND --help` for the options of a command.")
    parser.add_argument("--version", action="version", version=f"rlcourse {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for register in SUBCOMMANDS:
        register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point (``rlcourse = rlcourse.cli:main``); returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args))
    except CommandError as exc:
        print(f"rlcourse {args.command}: error: {exc}", file=sys.stderr)
        return exc.code
    except BrokenPipeError:  # output piped into `head` and closed early
        return EXIT_OK
    except KeyboardInterrupt as exc:
        detail = f" ({exc})" if str(exc) else ""
        print(f"rlcourse {args.command}: interrupted{detail}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
