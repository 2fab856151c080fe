"""Seed sweeps: one algorithm, one environment, many seeds, one run directory per seed
(``DIR/seed_0/``, ``DIR/seed_1/``, ...: config.json, metrics.csv, eval.csv, checkpoint.pt), trained
in this process, in a pool of worker processes (one torch thread each) or as Ray tasks.

A sweep is resumable: rerunning it skips the seeds whose ``config.json`` says ``finished``,
resumes the interrupted ones from their last checkpoint and starts the missing ones. A seed
folder that holds a run with a different algorithm, environment, step budget or
hyperparameters is never overwritten: that seed fails with a message saying what differs.
Ctrl-C asks every running seed to save a checkpoint and stop (a second Ctrl-C kills them at once).
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import multiprocessing as mp
import os
import re
import signal
import sys
import time
import traceback
from collections.abc import Iterable
from concurrent.futures import ALL_COMPLETED, FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

from rlcourse.common.session import progress_bar
from rlcourse.run import TrainError, agent_class, make_config, train

__all__ = ["SeedResult", "SweepError", "SweepInterrupted", "SweepResult", "parse_seeds", "seed_dir", "sweep"]

BACKENDS = ("local", "ray")
# Seconds to wait, after Ctrl-C, for running seeds to save a checkpoint before killing them.
STOP_GRACE_SECONDS = 30.0
_POLL_SECONDS = 1.0
_NO_RAY = "--backend ray needs Ray, which is not installed: pip install 'ray[default]' (or use --backend local)"
_SEED_SYNTAX = "seeds must be like 0-9, 0,2,5 or 3"
_WORKER_DIED = ("its worker process died without a Python error (out of memory? a crash in native code?); "
                "train this seed alone with `rlcourse train` to see why")


class SweepError(ValueError):
    """Bad input to :func:`sweep` (seeds, backend, jobs, a missing --steps, an unknown env)."""


def seed_dir(out, seed: int) -> Path:
    """The run directory of ``seed`` in the sweep folder ``out``: ``out/seed_<seed>``."""
    return Path(out) / f"seed_{int(seed)}"


def parse_seeds(seeds: str | int | Iterable[int]) -> list[int]:
    """Seeds from ``"0-9"`` (both ends included), ``"0,2,5"``, ``"3"``, a mix (``"0-4,10"``), an int or an
    iterable of ints. Duplicates are dropped, order is kept."""
    if isinstance(seeds, str):
        values = []
        for part in (p.strip() for p in seeds.split(",")):
            match = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
            if not match:
                raise SweepError(f"{_SEED_SYNTAX} (non-negative integers), got {seeds!r}")
            low, high = int(match[1]), int(match[2] or match[1])
            if high < low:
                raise SweepError(f"seed range {part!r} runs backwards; write {high}-{low}")
            values.extend(range(low, high + 1))
    elif isinstance(seeds, int) and not isinstance(seeds, bool):
        values = [seeds]
    else:
        try:
            values = list(seeds)  # True is an int, but no seed: it fails here, as not iterable
        except TypeError:
            raise SweepError(f"{_SEED_SYNTAX}, got {seeds!r}") from None
        for s in values:
            if isinstance(s, bool) or not isinstance(s, int):
                raise SweepError(f"seeds must be integers, got {s!r}")
    if not values:
        raise SweepError("no seeds given; pass e.g. 0-9")
    if any(s < 0 for s in values):
        raise SweepError(f"seeds must be non-negative, got {min(values)}")
    return list(dict.fromkeys(int(s) for s in values))


@dataclass
class SeedResult:
    """What happened to one seed, whose run directory is ``path``.

    ``status``: ``finished`` (trained to the end now), ``skipped`` (already finished), ``failed``,
    ``interrupted`` (stopped by Ctrl-C; rerun to resume) or ``pending`` (not started because the sweep
    was interrupted). ``error``: one line for failed and interrupted seeds; ``traceback``: the full one
    of a seed that raised. ``resumed``: training continued from a checkpoint left by an earlier,
    interrupted sweep. ``summary``: config.json's summary (steps, episodes, final return) when
    finished. ``seconds``: wall time of this attempt.
    """

    seed: int
    path: Path
    status: str
    resumed: bool = False
    error: str | None = None
    traceback: str | None = field(default=None, repr=False)
    summary: dict[str, Any] | None = None
    seconds: float | None = None

    def describe(self) -> str:
        """One line for the terminal: ``seed 3: finished in 12.1 s (...)``."""
        if self.status == "finished":
            final = (self.summary or {}).get("final_return")
            detail = f" (final return: {final:.2f})" if isinstance(final, float) else ""
            resumed = " after resuming" if self.resumed else ""
            return f"seed {self.seed}: finished{resumed} in {self.seconds or 0:.1f} s{detail}"
        if self.status == "skipped":
            return f"seed {self.seed}: already finished, skipped"
        if self.status == "failed":
            return f"seed {self.seed}: FAILED: {self.error}"
        if self.status == "interrupted":
            at = re.search(r"at step \d+", self.error or "")
            where = f" {at[0]}, checkpoint saved" if at else ""
            return f"seed {self.seed}: interrupted{where}; rerun the sweep to resume it"
        return f"seed {self.seed}: not started"


@dataclass
class SweepResult:
    """The sweep folder ``out`` and one :class:`SeedResult` per seed, in the order asked for."""

    out: Path
    results: list[SeedResult]

    def with_status(self, *statuses: str) -> list[SeedResult]:
        return [r for r in self.results if r.status in statuses]

    @property
    def failed(self) -> list[SeedResult]:
        return self.with_status("failed")

    @property
    def ok(self) -> bool:
        """Every seed has a finished run directory."""
        return all(r.status in ("finished", "skipped") for r in self.results)

    def counts(self) -> str:
        order = ("finished", "skipped", "failed", "interrupted", "pending")
        return ", ".join(f"{len(self.with_status(s))} {s}" for s in order if self.with_status(s))


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep; ``result`` says which seeds were saved. Rerun the sweep to resume."""

    def __init__(self, result: SweepResult) -> None:
        self.result = result
        super().__init__(f"sweep stopped: {result.counts()}; rerun the same command to resume")


def _mismatch(saved: dict[str, Any], expected: dict[str, Any]) -> list[str]:
    """What differs between a run's config.json and the sweep: ``key (theirs there, ours asked)``."""
    out = []
    for key, value in expected.items():
        if key == "hyperparameters":
            theirs = saved.get(key) or {}
            diff = sorted(k for k in set(theirs) | set(value) if theirs.get(k, "<absent>") != value.get(k, "<absent>"))
            out.extend(f"{k} ({theirs.get(k, '<absent>')!r} there, {value.get(k, '<absent>')!r} asked)" for k in diff)
        elif saved.get(key) != value:
            out.append(f"{key} ({saved.get(key)!r} there, {value!r} asked)")
    return out


def _check_positive(name: str, value) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise SweepError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _resolve_steps(steps: int | None, out: Path) -> int:
    if steps is not None:
        return _check_positive("steps", steps)
    found = set()
    for config_file in out.glob("seed_*/config.json"):
        with contextlib.suppress(OSError, ValueError):  # an unreadable run does not count
            found.add(json.loads(config_file.read_text()).get("total_steps"))
    found.discard(None)
    if len(found) == 1:
        return int(found.pop())
    if not found:
        raise SweepError(f"--steps is required: {out} holds no runs to take the step budget from")
    raise SweepError(f"--steps is required: the runs in {out} have different budgets ({sorted(found)})")


def _check_env(algo: str, env: str, config, steps: int) -> None:
    """The env exists and ``algo`` can train on its spaces (the agent is built once, here), before any seed
    folder is made: a discrete-action algorithm on a continuous task fails as one error, not once per seed."""
    try:
        made = gym.make(env)
    except (gym.error.Error, ModuleNotFoundError) as exc:
        raise TrainError(f"unknown environment {env!r}: {exc}") from None
    try:
        agent_class(algo)(made.observation_space, made.action_space, config, int(steps), 0)
    except ValueError as exc:
        raise TrainError(f"{algo} cannot train on {env}: {exc}") from None
    finally:
        made.close()


# The state of a pool worker process.
_STOP_REQUESTED = False
_EVENTS = None  # a multiprocessing SimpleQueue in pool workers: (seed, pid) as each seed starts


def _note_stop(signum, frame) -> None:
    global _STOP_REQUESTED
    _STOP_REQUESTED = True


def _limit_threads() -> None:
    """One torch (and BLAS) thread per worker: N workers on N cores, no oversubscription."""
    for name in ("RLCOURSE_TORCH_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _init_worker(events, environ: dict[str, str], cwd: str, path: list[str]) -> None:
    """Pool-worker initializer. A forkserver child inherits the state of the fork server (started once,
    maybe long ago), so the parent's current environment, cwd and sys.path are reapplied. Ctrl-C is
    noted, not fatal; during training the loop's own SIGINT handler takes over (checkpoint, then stop)."""
    global _EVENTS
    _EVENTS = events
    os.environ.clear()
    os.environ.update(environ)
    os.chdir(cwd)
    sys.path[:] = path
    _limit_threads()
    signal.signal(signal.SIGINT, _note_stop)


def _run_seed(task: dict[str, Any]) -> dict[str, Any]:
    """Train one seed (resuming its run directory if there is one); never raises. Returns the keyword
    arguments of its :class:`SeedResult`, less ``path`` and ``resumed``."""
    global _STOP_REQUESTED
    seed = task["seed"]
    if _STOP_REQUESTED:
        return {"seed": seed, "status": "pending"}
    if _EVENTS is not None:
        _EVENTS.put((seed, os.getpid()))
    start = time.perf_counter()
    try:
        run = train(task["algo"], task["env"], task["steps"], seed=seed, out=task["path"],
                    overrides=task["overrides"], resume=True, progress=task["progress"])
        result = {"status": "finished", "summary": run.config.get("summary")}
    except KeyboardInterrupt as exc:
        if _EVENTS is not None:  # a pool worker (it ends with its pool): a seed queued on it must not start,
            _STOP_REQUESTED = True  # though the run loop, not _note_stop, took the SIGINT
        result = {"status": "interrupted", "error": str(exc) or "stopped before its first checkpoint"}
    except Exception as exc:  # noqa: BLE001 - a failing seed is reported, the others carry on
        result = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    return {"seed": seed, **result, "seconds": time.perf_counter() - start}


def _run_seed_ray(task: dict[str, Any]) -> dict[str, Any]:
    _limit_threads()
    return _run_seed(task)


def _last_logged_step(path: Path) -> int:
    """Env step of the last row of ``path/metrics.csv`` (0 when none): progress of a running seed."""
    try:
        with open(path / "metrics.csv", "rb") as f:
            size = f.seek(0, os.SEEK_END)
            f.seek(max(0, size - 4096))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return 0
    for line in reversed(lines[1:] if size <= 4096 else lines):  # the header, or a cut first line, is no row
        try:
            return int(float(line.split(",", 1)[0]))
        except ValueError:
            continue
    return 0


def _signal_all(pids: Iterable[int], sig: int) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, sig)


class _Executor:
    """Trains the planned seeds on one backend, with the progress of :func:`sweep`'s ``progress`` (``mode``);
    ``outcomes`` (seed -> ``_run_seed``'s dict) fills as they end."""

    def __init__(self, tasks: list[dict], outcomes: dict[int, dict], steps: int, total: int, mode: bool | str,
                 desc: str) -> None:
        self.tasks, self.outcomes, self.steps, self.total = tasks, outcomes, steps, total
        self.paths = {t["seed"]: Path(t["path"]) for t in tasks}
        self.started: set[int] = set()  # on Ctrl-C these are interrupted, the others pending
        self.show_bar, self.show_lines = mode is True, bool(mode)
        self.bar = progress_bar(total, len(outcomes), self.show_bar, desc, unit="seed")  # some settled already

    def record(self, outcome: dict) -> None:
        if outcome["status"] == "pending":  # a stopping worker did not start it
            return
        self.outcomes[outcome["seed"]] = outcome
        self.bar.update(1)
        if not self.show_bar:  # a log, not a terminal: how far the sweep is (results come in the listing)
            self.line(f"[{len(self.outcomes)}/{self.total} seeds] seed {outcome['seed']} {outcome['status']}")

    def line(self, text: str) -> None:
        if self.show_lines:
            self.bar.write(text, file=sys.stderr)

    def show_running(self, seeds: Iterable[int]) -> None:
        if self.show_bar:
            running = sorted(s for s in seeds if s not in self.outcomes)
            parts = [f"{s}:{min(100, 100 * _last_logged_step(self.paths[s]) // self.steps)}%" for s in running]
            self.bar.set_postfix_str(("running seeds " + " ".join(parts)) if parts else "", refresh=True)

    def in_process(self) -> None:
        """Local, jobs=1: one seed after another in this process, so that environments registered in a
        notebook work (the run loop handles Ctrl-C)."""
        for task in self.tasks:
            self.started.add(task["seed"])
            outcome = _run_seed({**task, "progress": self.show_bar})  # on a terminal, the seed's own bar too
            self.record(outcome)
            if outcome["status"] == "interrupted":
                raise KeyboardInterrupt

    def local_pool(self, jobs: int) -> None:
        """Local, jobs>1: a pool of worker processes. A worker that dies outright (out of memory, a native
        crash) breaks the pool, so the unfinished seeds are rerun in a fresh one, those that were running
        one at a time, until the one that kills its worker is found and reported."""
        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        if ctx.get_start_method() == "forkserver":
            # Workers fork from a server that has imported torch already: fast starts. (torch._dynamo
            # is what the first optimizer imports, ~2 s; the fork server skips a module that fails.)
            ctx.set_forkserver_preload(["torch", "torch._dynamo", "rlcourse.run", "rlcourse.dqn"])
        suspects: set[int] = set()  # seeds running when a worker died, not yet cleared
        remaining = list(self.tasks)
        while remaining:
            isolated = [t for t in remaining if t["seed"] in suspects]
            batch = isolated[:1] if isolated else remaining
            running_at_break = self._pool_pass(ctx, batch, min(jobs, len(batch)))
            if running_at_break is not None and len(batch) == 1:  # alone in its pool: the culprit
                self.record({"seed": batch[0]["seed"], "status": "failed", "error": _WORKER_DIED})
            elif running_at_break is not None:
                stuck = running_at_break or [t["seed"] for t in batch if t["seed"] not in self.outcomes]
                suspects.update(stuck)
                self.line(f"a worker process died while seeds {', '.join(map(str, sorted(stuck)))} were running; "
                          "rerunning them one at a time to find which one")
            suspects -= set(self.outcomes)
            remaining = [t for t in remaining if t["seed"] not in self.outcomes]

    def _pool_pass(self, ctx, tasks: list[dict], workers: int) -> list[int] | None:
        """Run ``tasks`` in one pool. Returns None, or the seeds that were running when a worker died."""
        events = ctx.SimpleQueue()
        executor = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                       initargs=(events, dict(os.environ), os.getcwd(), list(sys.path)))
        futures = {executor.submit(_run_seed, task): task["seed"] for task in tasks}
        pending = set(futures)  # not yet collected
        running: dict[int, int] = {}  # seed -> worker pid, for the seeds started and not yet done
        broken = False

        def note_started() -> None:
            while not events.empty():
                seed, pid = events.get()
                running[seed] = pid
                self.started.add(seed)

        def collect(timeout: float, until=FIRST_COMPLETED) -> None:
            """Wait up to ``timeout`` for seeds to end; record the ended ones."""
            nonlocal broken
            done, _ = wait(pending, timeout=timeout, return_when=until)
            note_started()
            for future in done:
                pending.discard(future)
                if future.cancelled():
                    continue
                if isinstance(future.exception(), BrokenProcessPool):
                    broken = True
                else:
                    running.pop(futures[future], None)
                    self.record(future.result())

        interrupted = False
        try:
            while pending:
                collect(_POLL_SECONDS)
                self.show_running(running)
            if broken:
                note_started()
                return [s for s in running if s not in self.outcomes]
            return None
        except KeyboardInterrupt:
            interrupted = True
            # Ctrl-C: cancel the queued seeds, ask the running ones to checkpoint (SIGINT), kill stragglers.
            for future in futures:
                future.cancel()
            self.line(f"stopping: asking the running seeds to save a checkpoint (up to {STOP_GRACE_SECONDS:.0f} s; "
                      "Ctrl-C again to kill them now)")
            deadline = time.monotonic() + STOP_GRACE_SECONDS
            with contextlib.suppress(KeyboardInterrupt):  # a second Ctrl-C: no more waiting
                while pending and time.monotonic() < deadline:
                    note_started()
                    # Repeated: a worker still setting up its run has not installed the loop's handler yet.
                    _signal_all(running.values(), signal.SIGINT)
                    collect(_POLL_SECONDS, until=ALL_COMPLETED)
            collect(0)
            _signal_all(running.values(), signal.SIGKILL)
            raise
        finally:
            executor.shutdown(wait=not interrupted, cancel_futures=True)
            if not interrupted:
                events.close()
            self.show_running(())

    def ray(self, jobs: int | None) -> None:
        """Ray tasks, one CPU each, on the cluster named by RAY_ADDRESS, else a local Ray. On a multi-node
        cluster the sweep folder must be on a filesystem every node sees, and rlcourse installed on the nodes."""
        try:
            import ray
        except ImportError:
            raise SweepError(_NO_RAY) from None
        if not ray.is_initialized():
            ray.init(ignore_reinit_error=True)  # RAY_ADDRESS names an existing cluster; else a local one
        remote = ray.remote(num_cpus=1, max_retries=1)(_run_seed_ray)
        queue = list(self.tasks)
        inflight: dict[Any, int] = {}  # object ref -> seed
        limit = jobs or len(self.tasks)

        def settle(ref) -> None:
            seed = inflight.pop(ref)
            try:
                self.record(ray.get(ref))
            except ray.exceptions.TaskCancelledError:
                self.record({"seed": seed, "status": "interrupted", "error": "cancelled by Ctrl-C"})
            except ray.exceptions.RayError as exc:
                first = (str(exc).strip().splitlines() or [""])[0]
                self.record({"seed": seed, "status": "failed", "error": f"{type(exc).__name__}: {first}"})

        try:
            while queue or inflight:
                while queue and len(inflight) < limit:
                    task = queue.pop(0)
                    inflight[remote.remote(task)] = task["seed"]
                    self.started.add(task["seed"])
                ready, _ = ray.wait(list(inflight), num_returns=1, timeout=_POLL_SECONDS)
                for ref in ready:
                    settle(ref)
                self.show_running(inflight.values())
        except KeyboardInterrupt:
            self.line("stopping: cancelling the running Ray tasks (each saves a checkpoint first)")
            for ref in inflight:
                ray.cancel(ref)  # force=False raises KeyboardInterrupt in the task, whose loop checkpoints
            ready = []
            with contextlib.suppress(KeyboardInterrupt):  # a second Ctrl-C: no more waiting
                ready, _ = ray.wait(list(inflight), num_returns=len(inflight), timeout=STOP_GRACE_SECONDS)
            for ref in ready:
                settle(ref)
            for ref in list(inflight):
                ray.cancel(ref, force=True)
            raise
        finally:
            self.show_running(())


def sweep(algo: str, env: str, seeds: str | int | Iterable[int], out, steps: int | None = None, jobs: int | None = None,
          backend: str = "local", overrides=None, progress: bool | str = True) -> SweepResult:
    """Train ``algo`` on ``env`` once per seed, each run in ``out/seed_<seed>/``; resumable.

    Args:
        algo: one of ``rlcourse.run.ALGORITHMS``.
        env: a gymnasium env id (workers build their own env from it; ``"module:Env-v0"``
            imports ``module`` first, which is how a worker finds an env you registered).
        seeds: ``"0-9"``, ``"0,2,5"``, ``3`` or an iterable of ints.
        out: the sweep folder (created if needed).
        steps: env steps per seed; may be left out when ``out`` already holds runs (their budget).
        jobs: seeds trained at once. Local default 1 (in this process); Ray default: all the cluster's CPUs allow.
        backend: ``"local"`` or ``"ray"``.
        overrides: hyperparameters, ``["key=value", ...]`` or a dict, the same for every seed.
        progress: on stderr. True (a terminal): a bar over seeds with how far each running one is
            (with ``jobs=1`` also the seed's own training bar); ``"lines"`` (a log): a line per seed
            as it ends; False: quiet. Both print the notices that cannot wait (Ctrl-C, a dead worker).

    Returns:
        :class:`SweepResult`. A failed seed does not raise: check ``result.failed`` (or ``result.ok``).

    Raises:
        SweepError, rlcourse.run.TrainError, rlcourse.common.config.ConfigError: bad input, before any training.
        SweepInterrupted: Ctrl-C; running seeds saved a checkpoint, rerun to resume.
    """
    seeds = parse_seeds(seeds)
    if not isinstance(env, str):
        raise SweepError(f"env must be a gymnasium env id (a string) so that every worker can build it, got "
                         f"{type(env).__name__}")
    if backend not in BACKENDS:
        raise SweepError(f"unknown backend {backend!r}; choose one of: {', '.join(BACKENDS)}")
    if backend == "ray" and importlib.util.find_spec("ray") is None:
        raise SweepError(_NO_RAY)
    jobs = None if jobs is None else _check_positive("jobs", jobs)
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out} is a file; --out must be a folder for the seeds' run directories")
    if (out / "config.json").exists():
        raise SweepError(f"{out} is a single run directory; give the sweep its own folder")
    config = make_config(algo, overrides, env)  # with its tuned settings, as train() makes it
    steps = _resolve_steps(steps, out)
    # The hyperparameters as a run's config.json holds them (JSON), to compare with the runs already there.
    hyperparameters = json.loads(json.dumps(config.to_dict(), default=str))
    expected = {"algo": algo, "env_id": env, "total_steps": steps, "hyperparameters": hyperparameters}

    outcomes: dict[int, dict] = {}  # seed -> _run_seed's dict, for the seeds settled (now or before)
    tasks: list[dict] = []
    resumed: set[int] = set()
    for seed in seeds:
        path = seed_dir(out, seed)
        config_file = path / "config.json"
        try:
            saved = json.loads(config_file.read_text()) if config_file.exists() else None
        except (OSError, ValueError) as exc:
            outcomes[seed] = {"seed": seed, "status": "failed", "error": f"cannot read {config_file}: {exc}"}
            continue
        if saved is not None:
            differs = _mismatch(saved, expected)
            if differs:
                state = "finished" if saved.get("finished") else "interrupted"
                outcomes[seed] = {"seed": seed, "status": "failed",
                                  "error": f"{path} holds a {state} run with a different {'; '.join(differs)}; "
                                           "use another --out (or delete that folder)"}
                continue
            if saved.get("finished"):
                outcomes[seed] = {"seed": seed, "status": "skipped", "summary": saved.get("summary")}
                continue
            if (path / "checkpoint.pt").exists():
                resumed.add(seed)
        tasks.append({"algo": algo, "env": env, "steps": steps, "seed": seed, "path": str(path),
                      "overrides": overrides, "progress": False})
    if tasks:
        _check_env(algo, env, config, steps)
        out.mkdir(parents=True, exist_ok=True)

    def final() -> SweepResult:
        return SweepResult(out=out, results=[
            SeedResult(path=seed_dir(out, s), resumed=s in resumed, **outcomes.get(s, {"seed": s, "status": "pending"}))
            for s in seeds
        ])

    executor = _Executor(tasks, outcomes, steps, len(seeds), progress,
                         desc=f"{algo} {env} {len(seeds)} seed{'s' if len(seeds) > 1 else ''}")
    try:
        if tasks and backend == "ray":
            executor.ray(jobs)
        elif tasks and (jobs or 1) > 1:
            executor.local_pool(jobs)
        else:
            executor.in_process()
    except KeyboardInterrupt:
        for seed in executor.started - set(outcomes):  # killed after the grace period: last periodic checkpoint
            outcomes[seed] = {"seed": seed, "status": "interrupted", "error": "stopped"}
        raise SweepInterrupted(final()) from None
    finally:
        executor.bar.close()
    return final()
