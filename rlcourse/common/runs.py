"""The run directory: everything downstream (compare, plots, lessons) reads these files.

::

    DIR/config.json      algorithm, env id, seed, steps, every hyperparameter, package versions
    DIR/metrics.csv      one row per finished training episode: step,episode_return,
                         episode_length,wall_time + algorithm columns (loss, epsilon, q_mean ...)
    DIR/eval.csv         step,eval_return,wall_time: the deterministic policy, at intervals
    DIR/values.csv       step,q_estimate,mc_return,wall_time (actor-critic agents): the critic's
                         estimate vs the Monte-Carlo return on fixed states (overestimation)
    DIR/checkpoint.pt    the latest checkpoint (written atomically), for --resume

``wall_time`` is seconds since the run started, summed over resumed segments.
"""

from __future__ import annotations

import csv
import datetime as _dt
import functools
import io
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

TIMING_COLUMNS = ("wall_time",)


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


class CSVLog:
    """An append-only CSV file, flushed after every row so a kill loses nothing written."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=self.columns, extrasaction="raise")
        if new:
            self._writer.writeheader()
            self._file.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow({k: _fmt(row.get(k, "")) for k in self.columns})
        self._file.flush()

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
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(buffer.getvalue())
    os.replace(tmp, path)


class RunDir:
    """Creates or resumes a run directory and owns its files.

    Args:
        path: the directory.
        config: everything that defines the run (algorithm, env, seed, steps, hyperparameters).
        metric_columns: columns of metrics.csv after the four standard ones.
        resume: continue an interrupted run; without it an existing run is an error.
        extra_logs: more CSV files, name -> columns between ``step`` and ``wall_time``
            (e.g. ``{"values": ["q_estimate", "mc_return"]}`` writes values.csv); each is an
            attribute of the same name.
    """

    CHECKPOINT = "checkpoint.pt"

    def __init__(self, path, config: dict[str, Any], metric_columns: list[str], resume: bool = False,
                 extra_logs: dict[str, list[str]] | None = None, check_state=None) -> None:
        self.path = Path(path)
        extra_logs = dict(extra_logs or {})
        self.config_path = self.path / "config.json"
        exists = self.config_path.exists()
        if exists and not resume:
            raise RunDirError(
                f"{self.path} already holds a run; pass --resume to continue it or choose another --out"
            )
        if resume and exists:
            saved = json.loads(self.config_path.read_text())
            mismatched = [
                k for k in ("algo", "env_id", "seed", "hyperparameters")
                if k in config and saved.get(k) != json.loads(json.dumps(config[k]))
            ]
            if mismatched:
                detail = ""
                if "hyperparameters" in mismatched:
                    before = saved.get("hyperparameters") or {}
                    now = json.loads(json.dumps(config["hyperparameters"]))
                    changed = [f"{key}: saved {before.get(key, '(none)')!r}, now {now.get(key, '(none)')!r}"
                               for key in sorted(set(before) | set(now)) if before.get(key) != now.get(key)]
                    detail = f" ({'; '.join(changed)})"
                raise RunDirError(
                    f"cannot resume {self.path}: {', '.join(mismatched)} differ from the saved config.json"
                    f"{detail}; a run started by another rlcourse version must be resumed with that version, "
                    "or start a new run in another --out"
                )
            self.config = saved
            self.config["total_steps"] = config.get("total_steps", saved.get("total_steps"))
        else:
            self.path.mkdir(parents=True, exist_ok=True)
            self.config = {
                **config,
                "versions": package_versions(),
                "created": _dt.datetime.now().isoformat(timespec="seconds"),
                "command": " ".join(sys.argv),
            }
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
                    raise RunDirError(
                        f"cannot resume {self.path}: its checkpoint does not fit this agent ({reason[:200]}); "
                        "it was probably written by another rlcourse version: resume it with that version, "
                        "or start a new run in another --out"
                    ) from None
            step = int(self.resumed_state["step"])
            self.elapsed_before = float(self.resumed_state["wall_time"])
            for name in ("metrics", "eval", *extra_logs):
                _truncate_csv_after(self.path / f"{name}.csv", step)
        elif resume:
            # Nothing to resume from: start over, keeping no partial logs.
            for name in ("metrics", "eval", *extra_logs):
                (self.path / f"{name}.csv").unlink(missing_ok=True)
        self._write_config()  # after the checkpoint check: a refused resume leaves config.json as it was
        self.metrics = CSVLog(
            self.path / "metrics.csv", ["step", "episode_return", "episode_length", "wall_time", *metric_columns]
        )
        self.eval = CSVLog(self.path / "eval.csv", ["step", "eval_return", "wall_time"])
        self._extra = {name: CSVLog(self.path / f"{name}.csv", ["step", *columns, "wall_time"])
                       for name, columns in extra_logs.items()}
        for name, log in self._extra.items():
            setattr(self, name, log)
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
        self.config["summary"] = summary
        self._write_config()
        self.close()

    def close(self) -> None:
        for log in (self.metrics, self.eval, *self._extra.values()):
            log.close()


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
