"""A run directory's state, read in one place.

A run directory (:mod:`occmatch_train.run` writes it) holds ``config.json`` (the config
and the command that trained it), the progress logs ``progress.jsonl`` and
``progress.csv`` (the same rows), ``checkpoint.pt`` (the latest state), ``policy.pt``
(the final policy, once training ended) and ``evaluation.json``
(:mod:`occmatch_train.evaluation`). Everything that reads them goes through this module:
the run itself, the evaluation, the run summaries, the sweeps and the sweep report.

- :func:`read_rows`, :func:`has_rows`, :func:`last_iteration`: the logged rows;
- :func:`config_json` and :func:`split_command`: ``config.json`` as written and read
  back; :func:`read_config`, :func:`run_config`: the config of a run directory;
- :func:`read_json`, :func:`load_json`, :func:`read_evaluation`: the JSON files;
- :func:`has_checkpoint`, :func:`has_policy`, :func:`holds_run`, :func:`policy_file`,
  :func:`trained_progress`: the checkpoint and the policy;
- :func:`evaluation_is_current` and :func:`is_current`: whether ``evaluation.json`` is of
  the run's last logged iteration.

This module imports neither torch nor numpy (:func:`trained_progress` reads a checkpoint
with torch, imported when it is called), so reading a sweep's state stays cheap.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "CHECKPOINT_FILE",
    "CONFIG_FILE",
    "EVALUATION_FILE",
    "HEADLINE_FIELDS",
    "POLICY_FILE",
    "config_json",
    "evaluation_is_current",
    "has_checkpoint",
    "has_policy",
    "has_rows",
    "holds_run",
    "is_current",
    "last_iteration",
    "load_json",
    "log_readings",
    "policy_file",
    "read_config",
    "read_evaluation",
    "read_json",
    "read_rows",
    "run_config",
    "split_command",
    "trained_progress",
]

CONFIG_FILE = "config.json"
EVALUATION_FILE = "evaluation.json"
CHECKPOINT_FILE = "checkpoint.pt"
POLICY_FILE = "policy.pt"

#: The headline numbers of an evaluation (printed by ``evaluate``, tabled by ``summarize``).
HEADLINE_FIELDS = (
    "return_mean",
    "return_std",
    "sinkhorn_mean",
    "sinkhorn_std",
    "sinkhorn_all_trajectories",
    "wasserstein_pooled",
    "mmd_pooled",
)


# ---------------------------------------------------------------------- JSON files


def read_json(path) -> Any:
    """The parsed JSON file ``path``, or None where it is missing or unreadable.

    Returns
    -------
    object or None
        Whatever the file holds (a dict, a list, ...); None where it does not exist, cannot
        be read, is not UTF-8 or is not JSON.
    """
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def load_json(path) -> Any:
    """The parsed JSON file ``path``, or an error naming it.

    Returns
    -------
    object
        Whatever the file holds.

    Raises
    ------
    FileNotFoundError
        If ``path`` is not a file.
    ValueError
        If it is not valid JSON (the message names the file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{str(path)!r} does not exist")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{str(path)!r} is not valid JSON: {exc}") from exc


def read_evaluation(run_dir) -> dict | None:
    """The run's ``evaluation.json``, or None where it is missing, unreadable or no object.

    Returns
    -------
    dict or None
    """
    ev = read_json(Path(run_dir) / EVALUATION_FILE)
    return ev if isinstance(ev, dict) else None


def config_json(config) -> str:
    """The text of ``config.json``: every field of ``config`` and its ``command``.

    Parameters
    ----------
    config : dataclass instance
        A training config (its class attribute ``COMMAND`` names the command).

    Returns
    -------
    str
        A JSON object, keys sorted, tuples as lists: the fields, and ``command``.
    """
    values = dataclasses.asdict(config)
    values["command"] = config.COMMAND
    return json.dumps(values, sort_keys=True)


def split_command(values: Mapping) -> tuple[str | None, dict]:
    """A parsed ``config.json`` as its command and its config fields.

    Returns
    -------
    command : str or None
        The recorded ``command``; None for a run directory written before it was
        recorded.
    fields : dict
        The other entries (the config's fields).
    """
    fields = dict(values)
    command = fields.pop("command", None)
    return command, fields


def read_config(run_dir) -> dict:
    """The run's ``config.json`` as a dict (with its ``command`` where recorded).

    Returns
    -------
    dict

    Raises
    ------
    FileNotFoundError
        If the run directory has no ``config.json``.
    ValueError
        If it is not valid JSON or not an object.
    """
    path = Path(run_dir) / CONFIG_FILE
    cfg = load_json(path)
    if not isinstance(cfg, dict):
        raise ValueError(f"{str(path)!r} does not hold a config object")
    return cfg


def run_config(path) -> dict | None:
    """The ``config.json`` of a run directory, or of the run directory holding a file.

    Parameters
    ----------
    path : path-like
        A run directory, or a file in one (its ``policy.pt``).

    Returns
    -------
    dict or None
        None where there is no ``config.json`` (an expert directory or file).

    Raises
    ------
    ValueError
        If ``config.json`` exists but is not a readable JSON object (the message says to
        fix or remove it: reading the run with default settings instead would be wrong).
    """
    path = Path(path)
    cfg_path = path / CONFIG_FILE if path.is_dir() else path.parent / CONFIG_FILE
    if not cfg_path.is_file():
        return None
    try:
        cfg = json.loads(cfg_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{str(cfg_path)!r} is unreadable ({exc}); fix or remove it") from exc
    if not isinstance(cfg, dict):
        raise ValueError(f"{str(cfg_path)!r} does not hold a config object; fix or remove it")
    return cfg


# ---------------------------------------------------------------------- progress logs


def _parse_jsonl(path: Path) -> tuple[list[dict], str | None]:
    """Rows of a JSONL log and a problem description (None when intact)."""
    if not path.is_file():
        return [], f"{path.name} is missing"
    lines = path.read_text().splitlines()
    rows = []
    for k, line in enumerate(lines):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if k == len(lines) - 1:  # a write cut short by a kill
                break
            return rows, f"{path.name} line {k + 1} is corrupt"
        if not isinstance(row, dict):
            return rows, f"{path.name} line {k + 1} is not an object"
        rows.append(row)
    return rows, None


def _parse_csv(path: Path) -> tuple[list[dict], str | None]:
    """Rows of a CSV log and a problem description (None when intact)."""
    if not path.is_file():
        return [], f"{path.name} is missing"
    text = path.read_text()
    reader = csv.DictReader(io.StringIO(text))
    rows = []
    lines = text.splitlines()
    for k, raw in enumerate(reader):
        try:
            row = {key: float(value) for key, value in raw.items()}
        except (TypeError, ValueError):
            if k == len(lines) - 2:  # the last line, cut short
                break
            return rows, f"{path.name} row {k + 1} is corrupt"
        rows.append(row)
    return rows, None


def log_readings(run_dir) -> list[tuple[str, list[dict], str | None]]:
    """Each progress log as read, ``progress.jsonl`` first (it holds the exact values).

    Returns
    -------
    list of (str, list of dict, str or None)
        Per log: its file name, the rows read (up to a last line cut short by a kill,
        or to the first corrupt one), and what is wrong with it (None when intact; a
        missing log is "missing").
    """
    run_dir = Path(run_dir)
    return [
        (name, *parse(run_dir / name))
        for name, parse in (("progress.jsonl", _parse_jsonl), ("progress.csv", _parse_csv))
    ]


def read_rows(run_dir: str | os.PathLike) -> list[dict]:
    """The progress rows of a run directory, JSONL if intact, else CSV.

    Parameters
    ----------
    run_dir : path-like
        A directory holding ``progress.jsonl`` and/or ``progress.csv``.

    Returns
    -------
    list of dict
        One dict per finished iteration (column name to number), in order.

    Raises
    ------
    FileNotFoundError
        If the directory holds neither log.
    ValueError
        If no log is readable.
    """
    run_dir = Path(run_dir)
    if not (run_dir / "progress.jsonl").is_file() and not (run_dir / "progress.csv").is_file():
        raise FileNotFoundError(f"{str(run_dir)!r} holds no progress.csv or progress.jsonl")
    problems = []
    for _, rows, problem in log_readings(run_dir):
        if problem is None:
            return rows
        problems.append(problem)
    raise ValueError(f"{str(run_dir)!r}: no readable log ({'; '.join(problems)})")


def has_rows(run_dir) -> bool:
    """Whether either progress log holds a row (a header alone is an empty log).

    Returns
    -------
    bool
    """
    run_dir = Path(run_dir)
    jsonl, csv_path = run_dir / "progress.jsonl", run_dir / "progress.csv"
    if jsonl.is_file() and jsonl.stat().st_size > 0:
        return True
    return csv_path.is_file() and len(csv_path.read_bytes().splitlines()) > 1


def last_iteration(run_dir) -> int | None:
    """The iteration of the last logged row (:func:`read_rows`: a committed run keeps
    only its CSV log).

    Returns
    -------
    int or None
        None when the logs hold no row.

    Raises
    ------
    OSError
        If the directory holds no log (FileNotFoundError) or one cannot be read.
    ValueError
        If no log is readable, or the last row has no integer ``iteration``.
    """
    rows = read_rows(run_dir)
    if not rows:
        return None
    try:
        return int(rows[-1]["iteration"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{str(run_dir)!r}: the last logged row has no iteration") from None


# ---------------------------------------------------------------------- checkpoint, policy


def has_checkpoint(run_dir) -> bool:
    """Whether the run directory holds ``checkpoint.pt`` (a run to resume).

    Returns
    -------
    bool
    """
    return (Path(run_dir) / CHECKPOINT_FILE).is_file()


def has_policy(run_dir) -> bool:
    """Whether the run directory holds ``policy.pt`` (its training ended).

    Returns
    -------
    bool
    """
    return (Path(run_dir) / POLICY_FILE).is_file()


def holds_run(path) -> bool:
    """Whether ``path`` is a directory that holds a run: a checkpoint or a logged row.

    Returns
    -------
    bool
    """
    path = Path(path)
    return path.is_dir() and ((path / CHECKPOINT_FILE).exists() or has_rows(path))


def policy_file(path) -> Path:
    """The policy to evaluate at ``path``: a run's ``policy.pt``, else its checkpoint.

    Parameters
    ----------
    path : path-like
        A run or expert directory, or a policy / checkpoint file.

    Returns
    -------
    pathlib.Path
        ``path/policy.pt``, else ``path/checkpoint.pt`` for a directory; ``path`` itself
        for a file.

    Raises
    ------
    FileNotFoundError
        If the directory holds neither, or the file does not exist.
    """
    path = Path(path)
    if path.is_dir():
        for name in (POLICY_FILE, CHECKPOINT_FILE):
            if (path / name).is_file():
                return path / name
        raise FileNotFoundError(f"{str(path)!r} holds neither policy.pt nor checkpoint.pt")
    if not path.is_file():
        raise FileNotFoundError(f"{str(path)!r} does not exist")
    return path


def trained_progress(policy_path, run_dir) -> dict:
    """How far training had come when the policy at ``policy_path`` was written.

    Parameters
    ----------
    policy_path : path-like
        A policy or checkpoint file.
    run_dir : path-like
        Its run directory, whose ``checkpoint.pt`` is read where the policy file does not
        record its environment steps.

    Returns
    -------
    dict
        ``iteration``, ``env_steps`` and ``wall_s``, those that are recorded.
    """
    from .checkpoint import load_checkpoint  # torch: only to read a checkpoint

    keys = ("iteration", "env_steps", "wall_s")
    payload = load_checkpoint(policy_path)
    meta = {k: payload[k] for k in keys if k in payload}
    if "env_steps" not in meta and has_checkpoint(run_dir):
        ck = load_checkpoint(Path(run_dir) / CHECKPOINT_FILE)
        meta.update({k: ck[k] for k in keys if k in ck})
    return meta


# ---------------------------------------------------------------------- evaluation


def is_current(evaluated, last, *, strict: bool = False) -> bool:
    """Whether an evaluation of iteration ``evaluated`` is of a run's last iteration ``last``.

    Parameters
    ----------
    evaluated : int or None
        The ``iteration`` that ``evaluation.json`` records (None: not recorded).
    last : int or None
        The run's last logged iteration (None: no row).
    strict : bool, default False
        Both must be known (a sweep skips a trial only on proof that it is finished);
        otherwise only an evaluation known to be of an earlier iteration is stale.

    Returns
    -------
    bool
    """
    if strict:
        return isinstance(evaluated, int) and last is not None and evaluated >= last
    return evaluated is None or last is None or int(evaluated) >= int(last)


def evaluation_is_current(run_dir, *, strict: bool = False, evaluation: dict | None = None) -> bool:
    """Whether the run's ``evaluation.json`` is of its last logged iteration (:func:`is_current`).

    Parameters
    ----------
    run_dir : path-like
    strict : bool, default False
        As :func:`is_current`.
    evaluation : dict, optional
        The evaluation, where the caller has read it already.

    Returns
    -------
    bool
        False without a readable ``evaluation.json`` object, or without readable logs.
    """
    ev = read_evaluation(run_dir) if evaluation is None else evaluation
    if not isinstance(ev, dict):
        return False
    try:
        last = last_iteration(run_dir)
    except (OSError, ValueError):
        return False
    return is_current(ev.get("iteration"), last, strict=strict)
