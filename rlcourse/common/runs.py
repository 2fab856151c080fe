"""The run directory: everything downstream (compare, plots, lessons) reads these files.

::

    DIR/config.json      algorithm, env id, seed, steps, every hyperparameter, package versions
    DIR/metrics.csv      one row per finished training episode: step,episode_return,
                         episode_length,wall_time + algorithm columns (loss, epsilon, q_mean ...)
    DIR/eval.csv         step,eval_return,wall_time: the deterministic policy, at intervals
    DIR/values.csv       step,q_estimate,mc_return,wall_time (actor-critic agents): the critic's
                         estimate vs the Monte-Carlo return on fixed states (overestimation)
    DIR/checkpoint.pt    the latest checkpoint (written atomically), for --resume
    DIR/tensorboard/     with --tensorboard: every row above as TensorBoard scalars
    DIR/.rlcourse.lock   held while a process writes the run (a second one is refused)

``wall_time`` is seconds since the run started, summed over resumed segments.
"""

from __future__ import annotations

import csv
import datetime as _dt
import functools
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


class RunDirError(ValueError):
    """A run directory that cannot be used as asked (exists, or is not a run)."""


def package_versions() -> dict[str, str]:
    """Versions of the packages a result depends on."""
    return dict(_installed_versions())


@functools.cache
def _installed_versions() -> dict[str, str]:
    # Once per process: reading the metadata costs about 20 ms, and the modules a process has
    # imported keep their versions even if a newer one is installed meanwhile.
    from importlib import metadata

    versions = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("rlcourse", "numpy", "torch", "gymnasium", "mujoco", "scipy"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def provenance() -> dict[str, Any]:
    """Where a result comes from: package versions, the time and the command line."""
    return {"versions": package_versions(), "created": _dt.datetime.now().isoformat(timespec="seconds"),
            "command": " ".join(sys.argv)}


class CSVLog:
    """An append-only CSV file, flushed after every row so a kill loses nothing written.
    ``mirror(row)``, when given, also gets every row (the TensorBoard scalars of a run)."""

    def __init__(self, path: Path, columns: list[str], mirror=None) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self.mirror = mirror
        self.last_row: dict[str, Any] | None = None
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=self.columns, extrasaction="raise")
        if self._file.tell() == 0:  # a new or empty file
            self._writer.writeheader()
            self._file.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow({k: _fmt(row.get(k, "")) for k in self.columns})
        self._file.flush()
        self.last_row = row
        if self.mirror is not None:
            self.mirror(row)

    def close(self) -> None:
        self._file.close()


def _fmt(value: Any) -> Any:
    # repr-exact floats so that two runs with one seed give byte-identical files.
    if isinstance(value, float):
        return repr(value)
    if hasattr(value, "item"):
        return _fmt(value.item())
    return value


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _truncate_csv_after(path: Path, step: int) -> None:
    """Drop rows logged after ``step`` (they are re-logged, identically, after a resume)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        columns = reader.fieldnames or []
        rows = [r for r in reader if int(float(r["step"])) <= step]
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


FINAL_FRACTION = 0.1
"""A run's *final* return averages the training episodes that end in its last 10% of env steps."""


def trailing_returns(steps, returns, at, window: float):
    """The training return at each env step g in ``at`` (G,): the mean return of the episodes that
    ended in (g − window, g], else the return of the last one that ended before g; NaN before the
    first ended. ``steps`` (E,), increasing, are the env steps at which the episodes ended and
    ``returns`` (E,) their returns: a step function of the logged episodes, nothing interpolated."""
    steps, returns = np.asarray(steps, dtype=float), np.asarray(returns, dtype=float)
    at = np.atleast_1d(np.asarray(at, dtype=float))
    totals = np.concatenate([[0.0], np.cumsum(returns)])
    last = np.searchsorted(steps, at, side="right")  # episodes ended at or before g: [0, last)
    first = np.searchsorted(steps, at - window, side="right")  # ... and after g − window: [first, last)
    count = last - first
    window_mean = (totals[last] - totals[first]) / np.maximum(count, 1)
    last_return = returns[np.maximum(last - 1, 0)] if returns.size else np.full(at.shape, np.nan)
    values = np.where(count > 0, window_mean, last_return)
    return np.where(last > 0, values, np.nan)


def final_return(steps, returns, total_steps: int) -> float | None:
    """The *final* return of a run, as ``rlcourse train``, ``sweep`` and ``compare`` all report it:
    :func:`trailing_returns` at the last step over the last 10% of the env steps (step > 0.9 ·
    total_steps); None when no episode finished."""
    if len(steps) == 0:
        return None
    return float(trailing_returns(steps, returns, [total_steps], FINAL_FRACTION * total_steps)[0])


class RunDir:
    """Creates or resumes a run directory and owns its files. ``config`` is everything that defines
    the run (algorithm, env, seed, steps, hyperparameters); ``metric_columns`` follow the four
    standard ones of metrics.csv; without ``resume`` an existing run is an error; ``extra_logs``
    are more CSV files, name -> columns between ``step`` and ``wall_time`` (``{"values": [...]}``
    writes values.csv), each an attribute of that name; ``check_state(agent_state)`` vets a resume."""

    CHECKPOINT = "checkpoint.pt"
    LOCK = ".rlcourse.lock"

    def __init__(self, path, config: dict[str, Any], metric_columns: list[str], resume: bool = False,
                 extra_logs: dict[str, list[str]] | None = None, check_state=None, tensorboard: bool = False) -> None:
        self.path = Path(path)
        self.config_path = self.path / "config.json"
        logs = {"metrics": ["step", "episode_return", "episode_length", "wall_time", *metric_columns],
                "eval": ["step", "eval_return", "wall_time"],
                **{name: ["step", *columns, "wall_time"] for name, columns in (extra_logs or {}).items()}}
        self._lock = _lock(self.path, self.LOCK)
        try:
            self._open(config, logs, resume, check_state, tensorboard)
        except BaseException:
            self._lock.close()
            raise

    def _open(self, config, logs: dict[str, list[str]], resume, check_state, tensorboard) -> None:
        exists = self.config_path.exists()
        if exists and not resume:
            raise RunDirError(f"{self.path} already holds a run; pass --resume to continue it or choose another --out")
        if resume and exists:
            saved = json.loads(self.config_path.read_text())
            # As config.json holds them: tuples become lists.
            now = json.loads(json.dumps({k: config[k] for k in ("algo", "env_id", "seed", "hyperparameters")
                                         if k in config}))
            mismatched = [k for k in now if saved.get(k) != now[k]]
            if mismatched:
                detail = ""
                if "hyperparameters" in mismatched:
                    before, after = saved.get("hyperparameters") or {}, now["hyperparameters"]
                    changed = [f"{key}: saved {before.get(key, '(none)')!r}, now {after.get(key, '(none)')!r}"
                               for key in sorted(set(before) | set(after)) if before.get(key) != after.get(key)]
                    detail = f" ({'; '.join(changed)})"
                raise RunDirError(f"cannot resume {self.path}: {', '.join(mismatched)} differ from the saved "
                                  f"config.json{detail}; a run started by another rlcourse version must be resumed "
                                  "with that version, or start a new run in another --out")
            self.config = {**saved, "total_steps": config.get("total_steps", saved.get("total_steps"))}
        else:  # _lock made the directory
            self.config = {**config, **provenance()}
        self.checkpoint_path = self.path / self.CHECKPOINT
        self.resumed_state = None
        self.elapsed_before = 0.0
        if resume and self.checkpoint_path.exists():
            import torch

            self.resumed_state = torch.load(self.checkpoint_path, weights_only=False)
            if check_state is not None:
                # Before the logs are cut back to the checkpoint: a checkpoint the agent cannot
                # load must leave the run directory as it was.
                try:
                    check_state(self.resumed_state["agent"])
                except (KeyError, ValueError, RuntimeError, TypeError) as exc:
                    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    raise RunDirError(f"cannot resume {self.path}: its checkpoint does not fit this agent "
                                      f"({reason[:200]}); it was probably written by another rlcourse version: "
                                      "resume it with that version, or start a new run in another --out") from None
            step = int(self.resumed_state["step"])
            total = int(self.config.get("total_steps") or step)
            if step > total:
                raise RunDirError(f"cannot resume {self.path}: it has already run {step} steps, more than the "
                                  f"{total} asked for now; give --steps {step} or more")
            self.elapsed_before = float(self.resumed_state["wall_time"])
            for name in logs:
                _truncate_csv_after(self.path / f"{name}.csv", step)
        elif resume:
            # Nothing to resume from: start over, keeping no partial logs.
            for name in logs:
                (self.path / f"{name}.csv").unlink(missing_ok=True)
        self._write_config()  # after the checkpoint check: a refused resume leaves config.json as it was
        self._board = _tensorboard(self.path) if tensorboard else None
        self._logs = {}
        for name, columns in logs.items():
            mirror = None if self._board is None else functools.partial(_scalars, self._board, name)
            self._logs[name] = CSVLog(self.path / f"{name}.csv", columns, mirror)
            setattr(self, name, self._logs[name])  # run.metrics, run.eval, run.values ...
        self._start = time.perf_counter()

    def _write_config(self) -> None:
        tmp = self.config_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.config, indent=2, sort_keys=True, default=str) + "\n")
        os.replace(tmp, self.config_path)

    def wall_time(self) -> float:
        return self.elapsed_before + time.perf_counter() - self._start

    def save_checkpoint(self, state: dict[str, Any]) -> None:
        """Write ``state`` (must hold ``step``) atomically: a kill mid-write keeps the old one."""
        import torch

        state = {**state, "wall_time": self.wall_time()}
        tmp = self.checkpoint_path.with_suffix(".tmp")
        torch.save(state, tmp)
        os.replace(tmp, self.checkpoint_path)

    def finish(self, summary: dict[str, Any]) -> None:
        self.config["finished"] = True
        rows = read_csv(self.metrics.path)
        final = final_return([float(r["step"]) for r in rows], [float(r["episode_return"]) for r in rows],
                             int(self.config.get("total_steps") or 0))
        self.config["summary"] = {**summary, "final_return": final}
        self._write_config()
        self.close()

    def close(self) -> None:
        for log in self._logs.values():
            log.close()
        if self._board is not None:
            self._board.close()
            self._board = None
        self._lock.close()  # releases the lock: another process may now resume the run


def _lock(path: Path, name: str):
    """An exclusive lock on the run directory for as long as this process writes it (the OS
    drops it if the process dies), so two runs never write one folder."""
    import fcntl

    path.mkdir(parents=True, exist_ok=True)
    handle = open(path / name, "a+")  # noqa: SIM115 (held while the run is open)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise RunDirError(f"{path} is being written by {holder}; wait for it to finish, or use another --out") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"process {os.getpid()} on {platform.node()}")
    handle.flush()
    return handle


def _tensorboard(path: Path):
    """A TensorBoard writer for the run's scalars (torch's SummaryWriter, into DIR/tensorboard)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise RunDirError("--tensorboard needs the tensorboard package: pip install -e '.[tensorboard]'") from None
    return SummaryWriter(log_dir=str(path / "tensorboard"))


def _scalars(writer, name: str, row: dict[str, Any]) -> None:
    """The numbers of one CSV row as TensorBoard scalars ``<file>/<column>`` at its step."""
    for key, value in row.items():
        try:
            number = float(value)
        except (TypeError, ValueError):
            continue  # not a number (an empty cell, a text column)
        if key != "step":
            writer.add_scalar(f"{name}/{key}", number, global_step=int(row["step"]))


def load_run(path) -> dict[str, Any]:
    """Read a run directory: ``{"config": ..., "metrics": rows, "eval": rows}``."""
    path = Path(path)
    config_path = path / "config.json"
    if not config_path.exists():
        raise RunDirError(f"{path} is not a run directory (no config.json)")
    out = {"config": json.loads(config_path.read_text()), "path": path}
    for name in ("metrics", "eval", "values"):
        file = path / f"{name}.csv"
        out[name] = read_csv(file) if file.exists() else []
    return out
