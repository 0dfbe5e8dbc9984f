"""One run directory: create or resume it, lock it, log, checkpoint and export.

Every training loop goes through a :class:`Run`:

.. code-block:: python

    run = Run.open(cfg, CHECKPOINT_FORMAT, columns=reward.columns)
    run.restore(agent, reward)                   # no-op for a new run
    for it in run.iterations():                  # the iteration budget and the step budget
        with it.phase("collect"):
            batch = collect_episodes(...)
        ...
        run.log(it, batch, stats)                # one row: progress.csv and progress.jsonl
        run.checkpoint(it, agent, reward)        # atomic checkpoint.pt
    run.close(export_policy=True)                # policy.pt, lock released

What the directory guarantees:

- **one writer**: an exclusive lock (``.lock``, :func:`fcntl.flock`) is held for the
  run's lifetime; a second run into the same directory fails at once with an error
  naming the holder. The operating system releases the lock when the process ends, so
  a run killed with ``kill -9`` can be resumed at once;
- **atomic state**: ``checkpoint.pt`` and ``config.json`` are replaced atomically; the
  row of an iteration is appended to both logs *before* its checkpoint is written;
- **resume is exact**: ``--resume`` restores the checkpoint and truncates both logs to
  its iteration, taking the rows from whichever log is intact (JSONL first, as it holds
  the exact values; CSV otherwise) and refusing logs that contradict the checkpoint;
  stale temporaries of interrupted writes are removed;
- **no silent mix-up**: an existing run is never overwritten without ``--restart``, a
  resumed config must match the checkpoint's (except the run-control fields), and
  ``--resume`` with logs but no checkpoint is an error;
- **provenance**: every start appends the code revision, library versions and command
  line to ``provenance.json`` (:mod:`occmatch_train.provenance`), and ``config.json``
  records the command beside the config (:func:`occmatch_train.run_state.config_json`).

With ``tensorboard`` set in the config, every logged row is also written as TensorBoard
scalars (one tag per progress column, the iteration as the step) to ``tensorboard/`` in
the run directory: a resumed run discards the scalars past its checkpoint, and a run that
turns it on when resumed first writes the rows it already has.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import os
import shutil
import socket
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .checkpoint import (
    EXPERT_FORMAT,
    NO_SPACE,
    atomic_write_bytes,
    load_checkpoint,
    load_state_dict_checked,
    parse_config,
    remove_stale_temporaries,
    require_keys,
    require_number,
    save_checkpoint,
)
from .cli import config_from_json, config_to_json
from .config import TENSORBOARD_MISSING
from .provenance import PROVENANCE_FILE, record_session
from .rollout import EpisodeBatch
from .run_state import CONFIG_FILE, config_json, has_rows, holds_run, log_readings, split_command

try:  # POSIX
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

__all__ = [
    "CORE_COLUMNS",
    "OFFLINE_COLUMNS",
    "Iteration",
    "Run",
    "RunDirectoryError",
    "RunLockedError",
    "columns_of",
    "tensorboard_writer",
]

#: Columns every run logs, in order; a reward model's columns follow ``length_mean``.
CORE_COLUMNS = (
    "iteration",
    "env_steps",
    "episodes",
    "return_mean",
    "return_std",
    "return_min",
    "return_max",
    "length_mean",
    "kl",
    "step_fraction",
    "entropy",
    "value_loss",
    "explained_variance",
    "time_collect_s",
    "time_reward_s",
    "time_update_s",
    "time_iteration_s",
    "wall_s",
)

#: Files a run writes; ``--restart`` removes exactly these.
RUN_FILES = (
    "checkpoint.pt",
    "progress.csv",
    "progress.jsonl",
    "config.json",
    "policy.pt",
    "expert_set.npz",
    "evaluation.json",
    "eval.json",
    "sinkhorn.png",
    PROVENANCE_FILE,
)


class RunLockedError(ValueError, RuntimeError):
    """Another process holds the run directory's lock.

    A ValueError (as well as the RuntimeError it always was), so that the command line
    reports it as one line with exit status 2.
    """


class RunDirectoryError(ValueError):
    """The run directory cannot be created or written (a file in its path, no
    permission, a full disk); the message names the path and the cause, and, for a
    write that failed during training, what ``--resume`` will continue from."""


def tensorboard_writer(log_dir, *, purge_step: int | None = None):
    """A TensorBoard event writer into ``log_dir``.

    Parameters
    ----------
    log_dir : path-like
        Created if missing.
    purge_step : int, optional
        TensorBoard discards the scalars of earlier event files in ``log_dir`` from this
        step on (a resumed run rewrites them).

    Returns
    -------
    torch.utils.tensorboard.SummaryWriter

    Raises
    ------
    ModuleNotFoundError
        If the ``tensorboard`` package is not installed (one line saying what to install).
    """
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:  # torch's writer needs the tensorboard package
        raise ModuleNotFoundError(TENSORBOARD_MISSING) from exc
    return SummaryWriter(log_dir=str(log_dir), purge_step=purge_step)


#: The core columns of a run without environment interaction (behavioural cloning).
OFFLINE_COLUMNS = ("iteration", "time_update_s", "time_iteration_s", "wall_s")


def columns_of(reward_columns: tuple[str, ...], core: tuple[str, ...] = CORE_COLUMNS):
    """The progress columns of a run whose model logs ``reward_columns``.

    Parameters
    ----------
    reward_columns : tuple of str
    core : tuple of str, default CORE_COLUMNS
        The run's own columns; the model's follow ``length_mean`` (or ``iteration``).

    Returns
    -------
    tuple of str
    """
    k = core.index("length_mean" if "length_mean" in core else "iteration") + 1
    return (*core[:k], *reward_columns, *core[k:])


#: Console lines: the key quantities of a run shown in its compact line, by column, with
#: their header labels (every column is in progress.csv and progress.jsonl).
KEY_COLUMNS = {
    "sinkhorn_fixed": "metric",
    "sinkhorn_learned": "learned",
    "critic_loss": "critic",
    "disc_loss": "disc",
    "train_nll": "train_nll",
    "val_nll": "val_nll",
}
#: The header is printed again every this many lines.
HEADER_EVERY = 20
#: No console line is longer.
LINE_WIDTH = 120


def _short_count(n: int) -> str:
    """``1234567`` as ``1.23M``, ``98765`` as ``98.8k``."""
    n = int(n)
    if n >= 1_000_000:
        return f"{n / 1e6:.2f}M"
    if n >= 1_000:
        return f"{n / 1e3:.1f}k"
    return str(n)


def _same_file(f, path: Path) -> bool:
    """Whether the open file ``f`` is the file at ``path`` (not one removed since)."""
    try:
        a, b = os.fstat(f.fileno()), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.6g}"


def _as_row(row: dict, columns: tuple[str, ...]) -> dict:
    out = {c: row.get(c, math.nan) for c in columns}
    for c in ("iteration", "env_steps", "episodes"):
        if c in out:  # a run without rollouts (BC) logs no steps or episodes
            out[c] = int(out[c])
    return out


@dataclasses.dataclass
class Iteration:
    """One iteration of a loop: its index and the wall time of its phases.

    Attributes
    ----------
    index : int
    times : dict of str to float
        Seconds per phase (``collect``, ``reward``, ``update``), filled by :meth:`phase`.
    """

    index: int
    times: dict = dataclasses.field(default_factory=dict)

    @contextmanager
    def phase(self, name: str):
        """Time the block as phase ``name`` (logged as ``time_<name>_s``)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0

    def __index__(self) -> int:
        return self.index


class Run:
    """A locked run directory with its config, logs and checkpoint (see the module doc).

    Use :meth:`open`; the attributes are read-only for the loop.

    Attributes
    ----------
    dir : pathlib.Path
    config : dataclass instance
    rows : list of dict
        The progress rows so far (restored ones included).
    start : int
        The first iteration this process runs.
    env_steps : int
    wall_s : float
        Training time so far, summed over iterations.
    finished : bool
        The resumed run had already reached its iteration or step budget.
    """

    def __init__(self, run_dir: Path, config, fmt: str, columns: tuple[str, ...]):
        self.dir = run_dir
        self.config = config
        self.format = fmt
        self.columns = columns
        self.rows: list[dict] = []
        self.start = 0
        self.env_steps = 0
        self.wall_s = 0.0
        self.finished = False
        self._state: dict | None = None
        self._path: Path | None = None
        self._lock = None
        self._bar = None
        self._printed = 0
        self._last_printed = None
        self._tb = None
        self._log_sizes: dict[str, int] = {}  # the logs' sizes at the last checkpoint
        self._checkpointed: int | None = None  # the iteration of the last checkpoint
        self.core = CORE_COLUMNS
        self.label = f"{config.COMMAND} {config.env_id}"

    # ------------------------------------------------------------------ opening

    @classmethod
    def open(cls, config, fmt: str, *, columns: tuple[str, ...] = (), core=CORE_COLUMNS) -> Run:
        """Create, restart or resume the run directory of ``config``.

        Parameters
        ----------
        config : TrainConfig
            Its ``run_dir``, ``resume`` and ``restart`` fields decide what happens.
        fmt : str
            The checkpoint format string; a resumed checkpoint must carry it.
        columns : tuple of str
            The reward model's progress columns (see :func:`columns_of`).
        core : tuple of str, default CORE_COLUMNS
            The run's own columns (:data:`OFFLINE_COLUMNS` for a run without rollouts,
            which logs with :meth:`log_values`).

        Returns
        -------
        Run

        Raises
        ------
        ValueError
            ``run_dir`` is a file; the run exists and neither ``resume`` nor ``restart``
            was given; ``resume`` finds logs but no checkpoint; the checkpoint is of
            another format or config; the logs contradict the checkpoint.
        RunLockedError
            Another process is running in the directory.
        """
        config.validate()
        explicit = bool(config.run_dir)
        run_dir = Path(config.run_dir) if explicit else config.default_run_dir()
        if not explicit and not config.resume and not config.restart:
            run_dir = _free_name(run_dir)
        if run_dir.exists() and not run_dir.is_dir():
            raise ValueError(f"run_dir {str(run_dir)!r} exists and is not a directory")
        run = cls(run_dir, config, fmt, columns_of(columns, core))
        run.core = core
        _make_directory(run_dir)
        run._acquire_lock()
        try:
            try:
                run._prepare()
            except OSError as exc:
                which = f" ({Path(exc.filename).name})" if exc.filename else ""
                raise RunDirectoryError(
                    f"run_dir {str(run_dir)!r} cannot be written{which}: {_cause(exc)}"
                ) from None
            if getattr(config, "tensorboard", False):
                run._open_tensorboard()
        except BaseException:
            run._release_lock()
            raise
        run._mark_logs()
        return run

    def _open_tensorboard(self) -> None:
        """Open the TensorBoard writer; write the restored rows if it is new."""
        tb_dir = self.dir / "tensorboard"
        fresh = not tb_dir.is_dir()
        self._tb = tensorboard_writer(tb_dir, purge_step=None if fresh else self.start)
        if fresh:
            for row in self.rows:
                self._write_scalars(row)

    def _write_scalars(self, row: dict) -> None:
        step = int(row["iteration"])
        for c in self.columns:
            if c != "iteration":
                self._tb.add_scalar(c, float(row[c]), global_step=step)
        self._tb.flush()

    def _acquire_lock(self) -> None:
        if fcntl is None:  # pragma: no cover
            return
        path = self.dir / ".lock"
        for _ in range(10):
            try:
                f = open(path, "a+")  # held for the run's lifetime
            except OSError as exc:
                raise RunDirectoryError(
                    f"run_dir {str(self.dir)!r} cannot be written (its lock file .lock): "
                    f"{_cause(exc)}"
                ) from None
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.seek(0)
                holder = f.read().strip() or "another process"
                f.close()
                raise RunLockedError(
                    f"run_dir {str(self.dir)!r} is in use by {holder}; wait for it to finish "
                    "or choose another run_dir"
                ) from None
            if _same_file(f, path):
                break
            f.close()  # the holder removed it on its way out: lock the new file
        else:  # pragma: no cover (ten removals in a row)
            raise RunLockedError(f"run_dir {str(self.dir)!r}: its .lock keeps changing")
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()} on {socket.gethostname()} since {time.ctime()}\n")
        f.flush()
        self._lock = f

    def _release_lock(self) -> None:
        """Remove ``.lock`` (still holding it, so no other run has it) and release it."""
        if self._lock is not None:
            path = self.dir / ".lock"
            with contextlib.suppress(OSError):
                if _same_file(self._lock, path):
                    path.unlink()
            self._lock.close()
            self._lock = None

    def _prepare(self) -> None:
        cfg = self.config
        remove_stale_temporaries(self.dir)
        ckpt = self.dir / "checkpoint.pt"
        has_logs = has_rows(self.dir)
        if cfg.restart:
            for name in RUN_FILES:
                (self.dir / name).unlink(missing_ok=True)
            shutil.rmtree(self.dir / "snapshots", ignore_errors=True)
            shutil.rmtree(self.dir / "tensorboard", ignore_errors=True)
        elif not cfg.resume and (ckpt.exists() or has_logs):
            raise ValueError(
                f"run_dir {str(self.dir)!r} already holds a run; pass --resume to continue "
                "it, --restart to start it over, or choose another run_dir"
            )
        elif cfg.resume and not ckpt.exists() and has_logs:
            raise ValueError(
                f"run_dir {str(self.dir)!r} has progress logs but no checkpoint.pt to resume "
                "from; pass --restart to start the run over"
            )
        elif cfg.resume and ckpt.exists():
            state = self._checkpoint_of_this_command(ckpt)
            self._check_saved_config()
            self._load(ckpt, state)
        if not self.rows:
            header = ",".join(self.columns) + "\n"
            atomic_write_bytes(self.dir / "progress.csv", header.encode())
            atomic_write_bytes(self.dir / "progress.jsonl", b"")
        atomic_write_bytes(self.dir / CONFIG_FILE, (config_json(cfg) + "\n").encode())
        record_session(self.dir, self.start)
        self.finished = self.start > 0 and self._budget_reached()
        if self.finished:
            self._say(
                f"{self.dir} is finished ({self.start} iterations, {self.env_steps:,} "
                "environment steps); pass a larger --iterations (or --max-env-steps) "
                "with --resume to extend it"
            )

    def _check_saved_config(self) -> None:
        """Refuse to resume over a ``config.json`` that is not this command's config.

        Resuming rewrites ``config.json`` from the given config; one that cannot be read
        as a config (truncated, not JSON, edited into another command's) says the
        directory was damaged, and is an error rather than silently replaced.
        """
        path = self.dir / CONFIG_FILE
        if not path.exists() and not path.is_symlink():
            return  # (absent: written from the config)
        try:
            text = path.read_bytes().decode("utf-8")
            config_from_json(type(self.config), self._config_fields(text))
        except (OSError, UnicodeDecodeError, ValueError, TypeError) as exc:
            cause = _cause(exc) if isinstance(exc, OSError) else " ".join(str(exc).split())
            raise ValueError(
                f"run_dir {str(self.dir)!r}: config.json is corrupt ({cause}); --resume does "
                "not replace it: restore it, or delete it to resume with the checkpoint's "
                "config, or pass --restart to start the run over"
            ) from None

    def _config_fields(self, text: str) -> str:
        """The fields of a saved ``config.json`` as JSON, its recorded command removed
        (a ValueError where it records another command than this run's)."""
        try:
            values = json.loads(text)
        except json.JSONDecodeError:
            return text  # (config_from_json says what is wrong with it)
        if not isinstance(values, dict):
            return text
        command, fields = split_command(values)
        if command is not None and command != self.config.COMMAND:
            theirs, ours = repr(command), repr(self.config.COMMAND)
            raise ValueError(f"it is the config of a {theirs} run, not of {ours}")
        return json.dumps(fields)

    def _checkpoint_of_this_command(self, path: Path) -> dict:
        """The checkpoint's state, refused first if it is another command's (a BC run
        resumed by ``gail`` is named as such, before its config is read as GAIL's)."""
        state = load_checkpoint(path)
        if state.get("format") != self.format:
            raise ValueError(
                f"{str(path)!r} is a {state.get('format')!r} checkpoint, not {self.format!r}"
            )
        return state

    def _load(self, path: Path, state: dict) -> None:
        cfg = self.config
        require_keys(state, ("config", "iteration", "env_steps", "wall_s"), path)
        saved = parse_config(state, path, functools.partial(config_from_json, type(cfg)))
        diffs = [
            f"{f.name}: checkpoint {getattr(saved, f.name)!r} vs given {getattr(cfg, f.name)!r}"
            for f in dataclasses.fields(cfg)
            if f.name not in cfg.RUN_CONTROL and getattr(saved, f.name) != getattr(cfg, f.name)
        ]
        if diffs:
            raise ValueError("resume config differs from the checkpoint's: " + "; ".join(diffs))
        self._state, self._path = state, path
        self.start = require_number(state, "iteration", path, minimum=0) + 1
        self._checkpointed = self.start - 1
        self.env_steps = require_number(state, "env_steps", path, minimum=0)
        self.wall_s = float(require_number(state, "wall_s", path, float, minimum=0))
        self.rows = self._intact_rows(self.start)
        self._rewrite_logs()

    def _intact_rows(self, n: int) -> list[dict]:
        """The first ``n`` rows from the first log that holds them all, consistently.

        A column that no row holds (one added to the schema since the run started) reads
        nan in those rows; a column that some rows hold and others lack is a mismatch.
        """
        problems = []
        for name, rows, problem in log_readings(self.dir):
            if problem is None:
                rows = [r for r in rows if r.get("iteration", math.inf) < n]
                added = set(self.columns).difference(*rows) if rows else set()
                ok = [int(r["iteration"]) for r in rows] == list(range(n)) and all(
                    set(self.columns) - added <= set(r) for r in rows
                )
                steps_ok = n == 0 or "env_steps" not in self.columns
                steps_ok = steps_ok or int(rows[-1]["env_steps"]) == self.env_steps
                if ok and steps_ok:
                    return [_as_row(r, self.columns) for r in rows]
                problem = f"{name} does not hold iterations 0..{n - 1} ending at the checkpoint"
            problems.append(problem)
        raise ValueError(
            f"run_dir {str(self.dir)!r}: the logs do not match checkpoint.pt (iteration "
            f"{n - 1}): {'; '.join(problems)}; pass --restart to start the run over"
        )

    def _rewrite_logs(self) -> None:
        csv_text = ",".join(self.columns) + "\n"
        csv_text += "".join(",".join(_fmt(r[k]) for k in self.columns) + "\n" for r in self.rows)
        atomic_write_bytes(self.dir / "progress.csv", csv_text.encode())
        jsonl = "".join(json.dumps(r) + "\n" for r in self.rows)
        atomic_write_bytes(self.dir / "progress.jsonl", jsonl.encode())

    def restore(self, *components, normalizer=None) -> int:
        """Load the resumed checkpoint's state into ``components`` (no-op for a new run).

        Parameters
        ----------
        *components : objects with ``load_state_dict(payload)``
            Each reads its own keys of the checkpoint payload (an agent, a reward model).
        normalizer : RunningNormalizer, optional
            Restored from the payload's ``normalizer`` entry.

        Returns
        -------
        int
            The first iteration to run.
        """
        if self._state is not None:
            for c in components:
                c.load_state_dict(self._state, self._path)
            if normalizer is not None:
                require_keys(self._state, ("normalizer",), self._path)
                state = self._state["normalizer"]
                load_state_dict_checked(normalizer, state, "normalizer", self._path)
            self._state = None
        return self.start

    # ------------------------------------------------------------------ the loop

    def _budget_reached(self) -> bool:
        cfg = self.config
        if self.start >= cfg.n_iterations():
            return True
        if getattr(cfg, "max_env_steps", None) is None:
            return False
        last = 0
        if self.rows:
            prev = self.rows[-2]["env_steps"] if len(self.rows) > 1 else 0
            last = self.rows[-1]["env_steps"] - prev
        return self.env_steps + max(last, cfg.steps_per_iteration) > cfg.max_env_steps

    def iterations(self) -> Iterator[Iteration]:
        """The iterations still to run, within the iteration and step budgets.

        An iteration is not started when its batch (estimated by the previous batch's
        size, at least ``steps_per_iteration``) would take ``env_steps`` past
        ``max_env_steps``.

        Yields
        ------
        Iteration
        """
        cfg = self.config
        n = cfg.n_iterations()
        if not self.finished:
            self._say(f"run directory: {self.dir}")
        if cfg.progress and not self.finished:
            from tqdm import tqdm

            self._bar = tqdm(total=n, initial=min(self.start, n), desc=self.label)
        it = self.start
        while it < n:
            self.start = it
            if self._budget_reached():
                break
            yield Iteration(it)
            it += 1
        self.start = it

    def log(self, it: Iteration, batch: EpisodeBatch, stats: dict) -> dict:
        """Append the row of a finished iteration to both logs.

        Parameters
        ----------
        it : Iteration
        batch : EpisodeBatch
            The iteration's learner batch.
        stats : dict
            The reward model's and the agent's statistics (every column of the run that
            the batch and the timers do not give).

        Returns
        -------
        dict
            The row.
        """
        self.env_steps += batch.n_steps
        values = {
            "env_steps": self.env_steps,
            "episodes": len(batch),
            "return_mean": float(batch.returns.mean()),
            "return_std": float(batch.returns.std()),
            "return_min": float(batch.returns.min()),
            "return_max": float(batch.returns.max()),
            "length_mean": float(batch.lengths.mean()),
        }
        return self.log_values(it, {**values, **stats})

    def log_values(self, it: Iteration, values: dict) -> dict:
        """Append a row made of ``values``, the iteration index and its timings.

        Parameters
        ----------
        it : Iteration
        values : dict
            Every column that the iteration's timers do not give.

        Returns
        -------
        dict
            The row.
        """
        total = sum(it.times.values())
        self.wall_s += total
        values = {
            "iteration": it.index,
            **{f"time_{k}_s": v for k, v in it.times.items()},
            "time_iteration_s": total,
            "wall_s": self.wall_s,
            **values,
        }
        missing = [c for c in self.columns if c not in values]
        if missing:
            raise ValueError(f"iteration {it.index} lacks the columns {missing}")
        row = {c: values[c] for c in self.columns}
        self.rows.append(row)
        try:
            with (self.dir / "progress.csv").open("a") as f:
                f.write(",".join(_fmt(row[k]) for k in self.columns) + "\n")
            with (self.dir / "progress.jsonl").open("a") as f:
                f.write(json.dumps(row) + "\n")
        except OSError as exc:
            raise self._failed_write("the progress logs", exc) from None
        if self._tb is not None:
            self._write_scalars(row)
        if self._bar is not None:
            if self._printable(row):
                self._print_row(row)
            self._bar.update(1)
        return row

    def _printable(self, row: dict) -> bool:
        """Whether ``row`` gets a console line: every iteration of a run that steps an
        environment, every 10th epoch (and the first) of one that does not (BC)."""
        every = 1 if "env_steps" in self.columns else 10
        return row["iteration"] % every == 0

    def _print_row(self, row: dict) -> None:
        header, line = self._line(row)
        if self._printed % HEADER_EVERY == 0:
            self._bar.write(header)
        self._bar.write(line)
        self._printed += 1
        self._last_printed = row["iteration"]

    def _line(self, row: dict) -> tuple[str, str]:
        """The compact console header and line of a row (the full row is in the logs).

        Returns
        -------
        header, line : str
            Right-aligned cells of the same widths, at most :data:`LINE_WIDTH`
            characters: iteration, environment steps, return and length (runs that
            step an environment), the run's key quantities (:data:`KEY_COLUMNS`), the
            KL of the TRPO step, the reward step's share of the iteration and its time.
        """
        cells = [("it", f"{row['iteration']}")]
        if "env_steps" in row:
            cells += [
                ("steps", _short_count(row["env_steps"])),
                ("return", f"{row['return_mean']:.1f}"),
                ("len", f"{row['length_mean']:.0f}"),
            ]
        cells += [(label, f"{row[c]:.4f}") for c, label in KEY_COLUMNS.items() if c in row]
        if "kl" in row:
            cells.append(("kl", f"{row['kl']:.4f}"))
        if "time_reward_s" in row:
            share = row["time_reward_s"] / max(row["time_iteration_s"], 1e-12)
            cells.append(("reward%", f"{100 * share:.1f}"))
        if "time_iteration_s" in row:
            cells.append(("s", f"{row['time_iteration_s']:.1f}"))
        widths = [max(len(a), len(b), 5) for a, b in cells]
        header = "  ".join(a.rjust(w) for (a, _), w in zip(cells, widths, strict=True))
        line = "  ".join(b.rjust(w) for (_, b), w in zip(cells, widths, strict=True))
        return header[:LINE_WIDTH], line[:LINE_WIDTH]

    def checkpoint(self, it: Iteration, *components, normalizer=None) -> Path:
        """Write ``checkpoint.pt`` atomically after iteration ``it``.

        The payload holds the format, the config JSON, ``iteration``, ``env_steps``,
        ``wall_s``, ``env_id``, ``hidden_sizes``, every component's ``state_dict()``
        entries and, if given, ``normalizer``.

        Returns
        -------
        pathlib.Path
        """
        cfg = self.config
        payload = {
            "format": self.format,
            "env_id": cfg.env_id,
            "hidden_sizes": list(cfg.hidden_sizes),
            "config": config_to_json(cfg),
            "iteration": it.index,
            "env_steps": self.env_steps,
            "wall_s": self.wall_s,
        }
        for c in components:
            payload.update(c.state_dict())
        if normalizer is not None:
            payload["normalizer"] = normalizer.state_dict()
        try:
            path = save_checkpoint(self.dir / "checkpoint.pt", payload)
        except OSError as exc:
            raise self._failed_write("checkpoint.pt", exc) from None
        self._mark_logs()
        self._checkpointed = it.index
        return path

    def _mark_logs(self) -> None:
        """Remember the logs' sizes: those of the state ``checkpoint.pt`` holds."""
        self._log_sizes = {}
        for name in ("progress.csv", "progress.jsonl"):
            with contextlib.suppress(OSError):
                self._log_sizes[name] = (self.dir / name).stat().st_size

    def _failed_write(self, what: str, exc: OSError) -> RunDirectoryError:
        """The error of a write that failed during training, the run left resumable.

        Both logs are cut back (in place: truncation needs no room) to their sizes at
        the last checkpoint, so that the directory holds a state ``--resume`` accepts:
        the last checkpoint and its rows, or, before the first checkpoint, empty logs
        (``--resume`` then starts over). The run is over: its lock is released.
        """
        for name, size in self._log_sizes.items():
            with contextlib.suppress(OSError):
                os.truncate(self.dir / name, size)
        self._abort()
        last = self._checkpointed
        resume = (
            f"--resume continues from its checkpoint of iteration {last}"
            if last is not None
            else "no checkpoint was written yet: --resume starts the run over"
        )
        return RunDirectoryError(
            f"run_dir {str(self.dir)!r}: writing {what} failed: {_cause(exc)}; the logs "
            f"were cut back to the last checkpoint, so once that is fixed {resume}"
        )

    def _abort(self) -> None:
        """Close the progress bar and TensorBoard writer and release the lock (no export)."""
        for closer in (self._bar, self._tb):
            if closer is not None:
                with contextlib.suppress(Exception):
                    closer.close()
        self._bar = self._tb = None
        self._release_lock()

    def export_policy(self, path, policy_state: dict, normalizer_state: dict, iteration: int):
        """Write a policy in the expert-file format (:mod:`occmatch_train.expert_files`).

        Returns
        -------
        pathlib.Path
        """
        cfg = self.config
        return save_checkpoint(
            path,
            {
                "format": EXPERT_FORMAT,
                "env_id": cfg.env_id,
                "hidden_sizes": list(cfg.hidden_sizes),
                "iteration": int(iteration),
                "policy": policy_state,
                "normalizer": normalizer_state,
            },
        )

    def close(self, *, export_policy: bool = False) -> dict:
        """Close the progress bar and TensorBoard writer, export ``policy.pt`` if asked, unlock.

        Returns
        -------
        dict
            ``run_dir``, ``iteration`` (last finished), ``env_steps``, ``wall_s``,
            ``final_return_mean`` (training return of the last iteration or None).
        """
        if self._bar is not None:
            if self.rows and self._last_printed != self.rows[-1]["iteration"]:
                self._print_row(self.rows[-1])  # the last epoch, whatever its number
            self._bar.close()
            self._bar = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        ckpt = self.dir / "checkpoint.pt"
        if export_policy and ckpt.exists():
            final = load_checkpoint(ckpt)
            try:
                self.export_policy(
                    self.dir / "policy.pt", final["policy"], final["normalizer"],
                    final["iteration"],
                )  # fmt: skip
            except OSError as exc:
                self._release_lock()
                raise RunDirectoryError(
                    f"run_dir {str(self.dir)!r}: writing policy.pt failed: {_cause(exc)}; "
                    f"the checkpoint of iteration {final['iteration']} is intact: once that "
                    "is fixed, --resume writes policy.pt"
                ) from None
        self._release_lock()
        last = self.rows[-1] if self.rows else None
        return {
            "run_dir": str(self.dir),
            "iteration": int(last["iteration"]) if last else -1,
            "env_steps": self.env_steps,
            "wall_s": self.wall_s,
            "final_return_mean": None if last is None else last.get("return_mean"),
        }

    def _say(self, text: str) -> None:
        """A message for the user on stderr (shown with and without --progress)."""
        print(text, file=sys.stderr, flush=True)


def _cause(exc: OSError) -> str:
    """The cause of an OSError in words: its strerror (``the disk is full`` added for
    ENOSPC and EDQUOT), else its message."""
    cause = exc.strerror or " ".join(str(exc).split()) or type(exc).__name__
    if exc.errno in NO_SPACE:
        cause += " (the disk is full)"
    return cause


def _make_directory(run_dir: Path) -> None:
    """Create ``run_dir`` and its parents; a RunDirectoryError naming the cause if not."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        cause = _cause(exc)
        for parent in run_dir.parents:
            if parent.exists() or parent.is_symlink():
                if not parent.is_dir():
                    cause = f"{str(parent)!r} is a file, not a directory"
                break
        raise RunDirectoryError(f"run_dir {str(run_dir)!r} cannot be created: {cause}") from None


def _free_name(path: Path) -> Path:
    """``path``, or ``path-2``, ``path-3``, ... : the first that holds no run."""
    if not holds_run(path):
        return path
    k = 2
    while holds_run(path.with_name(f"{path.name}-{k}")):
        k += 1
    return path.with_name(f"{path.name}-{k}")
