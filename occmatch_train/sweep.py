"""Sweeps: a grid of training trials from a TOML file, run on Ray or one after another.

A sweep file (``docs/sweeps.md`` has the full format) names a grid::

    [grid]                       # every combination is one trial
    method = ["sil", "sil-fixed", "bc", "gail", "airl"]
    env_id = ["Hopper-v5"]
    trajectories = [2, 4, 8]
    seed = [100, 101, 102]

    [base]                       # options of every trial
    preset = "small"

    [methods.bc]                 # options of one method's trials (over [base])
    preset = ""                  # "" = no preset: the command's defaults

Each trial is a normal run directory, ``runs/<name>`` in the sweep directory, trained
in-process by the command's own runner from a config built by
:func:`occmatch_train.cli.make_config` (the same validation as the command line). Its
name comes from its settings: ``<method>-<env_id>-traj<N>-seed<S>``, then
``-<field>=<value>`` for every other grid axis.

What a (re-)run does with each trial, from its run directory (:func:`trial_state`):

- ``finished`` (its ``evaluation.json`` is current: of the last iteration, with the
  trial's ``final_eval_episodes``, and ``config.json`` is the trial's): skipped;
- ``resume`` (a ``checkpoint.pt``): continued from the checkpoint with ``resume``, then
  evaluated if the trainer did not (a run killed during its final evaluation);
- ``restart`` (logs without a checkpoint: killed in its first iteration): started over;
- ``new``: started.

A trial that raises, or whose Ray worker dies (not retried by Ray: the next run resumes
it), is recorded in ``failures/<name>.json`` (its error and traceback) and a line is
printed; the others go on. Each trial's output goes to ``logs/<name>.log``. Trials run
as Ray tasks (:func:`run_sweep`), one CPU each (``threads`` of them where a trial sets
more), or sequentially in this process (``local``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import importlib.util
import itertools
import json
import logging
import math
import os
import re
import shlex
import stat
import string
import sys
import time
import traceback
import typing
from collections.abc import Callable
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

from . import run_state
from .cli import COMMANDS, check_type, config_to_json, field_kind, make_config
from .config import TENSORBOARD_MISSING, bundled_data_dir
from .methods import sweep_methods
from .run_state import (
    CONFIG_FILE,
    has_checkpoint,
    has_policy,
    has_rows,
    read_evaluation,
    read_json,
    split_command,
)

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = [
    "MAX_TRIALS",
    "METHODS",
    "RAY_MISSING",
    "Sweep",
    "Trial",
    "evaluation_is_current",
    "expand_sweep",
    "load_sweep",
    "main",
    "record_failure",
    "run_sweep",
    "run_trial",
    "trial_name",
    "trial_state",
]

#: Method name -> (command, the config values that define it): the methods of
#: :data:`occmatch_train.methods.METHODS` that a sweep may train.
METHODS: dict[str, tuple[str, dict]] = sweep_methods()

#: Fields the sweep sets itself: a sweep file may not.
SWEEP_FIELDS = ("run_dir", "resume", "restart", "progress")

#: Fields that do not make a finished trial another trial (they change no result).
_NOT_COMPARED = (*SWEEP_FIELDS, "threads", "tensorboard")

#: What ``sweep`` says without Ray.
RAY_MISSING = (
    'needs Ray (not installed): pip install "occmatch[sweep]", or run the trials one '
    "after another in this process with --local"
)

#: The most trials a sweep may have unless the sweep command's --max-trials raises it.
MAX_TRIALS = 10_000
#: The longest trial name (in UTF-8 bytes): with ``.json.tmp`` appended (its failure
#: record's temporary file) it is still a valid file name (255 bytes).
_MAX_NAME_BYTES = 240
#: The largest sweep file read (a grid of MAX_TRIALS trials takes a few hundred bytes).
MAX_FILE_BYTES = 2**20

_TOP_KEYS = ("grid", "base", "methods")
_NAME_FIELDS = ("env_id", "trajectories", "seed")


@dataclass(frozen=True)
class Trial:
    """One trial of a sweep: a command, its preset and options, and its run directory.

    Attributes
    ----------
    name : str
        Unique in the sweep; the run directory's and the log's name.
    method : str
        A key of :data:`METHODS`.
    command : str
        The command of :data:`occmatch_train.cli.COMMANDS` that trains it.
    preset : str or None
    options : dict
        Config field -> value (the method's defining values, ``[base]``, the method's
        table, the grid values), JSON types.
    run_dir, log : str
        Absolute paths.
    """

    name: str
    method: str
    command: str
    preset: str | None
    options: dict
    run_dir: str
    log: str

    def config(self, **control):
        """The trial's config, with ``run_dir`` and ``progress=False`` set.

        Parameters
        ----------
        **control
            ``resume=True`` or ``restart=True``.

        Returns
        -------
        dataclass instance
            Of the command's config class, validated.
        """
        cls = COMMANDS[self.command].config_cls
        return make_config(
            cls, self.preset, **self.options, run_dir=self.run_dir, progress=False, **control
        )

    def command_line(self) -> str:
        """The shell command that trains this trial by hand.

        Returns
        -------
        str
            ``python -m occmatch_train COMMAND [--preset P] --option value ... --run-dir DIR``.
        """
        return " ".join(shlex.quote(p) for p in ["python", "-m", "occmatch_train", *self.args()])

    def args(self) -> list[str]:
        """The arguments of :meth:`command_line` after ``python -m occmatch_train``.

        Returns
        -------
        list of str
            ``[COMMAND, "--preset", P, "--option", "value", ..., "--run-dir", DIR]``.
        """
        parts = [self.command]
        if self.preset is not None:
            parts += ["--preset", self.preset]
        for key, value in {**self.options, "run_dir": self.run_dir}.items():
            flag = "--" + key.replace("_", "-")
            if isinstance(value, bool):
                parts.append(flag if value else "--no-" + key.replace("_", "-"))
            elif isinstance(value, (list, tuple)):
                parts += [flag, *map(str, value)]
            else:
                parts += [flag, "none" if value is None else str(value)]
        return parts


@dataclass(frozen=True)
class Sweep:
    """A sweep file expanded into trials.

    Attributes
    ----------
    path : pathlib.Path
        The sweep file.
    directory : pathlib.Path
        The sweep directory (absolute): ``runs/``, ``logs/``, ``failures/``.
    trials : tuple of Trial
        In grid order (the axes of ``[grid]`` as written, ``method`` among them, the last
        varying fastest, then each method's own grid axes).
    """

    path: Path
    directory: Path
    trials: tuple[Trial, ...]


# ---------------------------------------------------------------------- the file


def load_sweep(path, storage=None, *, max_trials: int = MAX_TRIALS) -> Sweep:
    """Read and expand a sweep file; every trial's config is validated.

    Parameters
    ----------
    path : path-like
        The TOML sweep file.
    storage : path-like, optional
        The sweep directory (default: beside the file, named after it without its
        suffix).
    max_trials : int, default MAX_TRIALS
        The most trials the grid may have, checked before any is built
        (:func:`expand_sweep`).

    Returns
    -------
    Sweep

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        Naming the file: not a regular file (a directory, say), unreadable, larger
        than ``MAX_FILE_BYTES``, not UTF-8, malformed TOML, a grid of more than
        ``max_trials`` trials, or any invalid entry (the message names the entry too);
        or a ``max_trials`` below 1.
    """
    path = Path(path)
    if isinstance(max_trials, bool) or not isinstance(max_trials, int) or max_trials < 1:
        raise ValueError(
            f"max_trials (--max-trials) must be a positive integer, got {max_trials!r}"
        )
    text = _read_sweep_file(path)
    try:
        spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {_one_line(exc)}") from None
    directory = Path(storage) if storage else path.with_suffix("")
    if directory.resolve() == path.resolve():
        raise ValueError(f"{path}: give the sweep directory with --storage (it has no suffix)")
    try:
        trials = expand_sweep(
            spec, base_dir=path.parent, directory=directory, max_trials=max_trials
        )
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return Sweep(path, directory.resolve(), tuple(trials))


def _read_sweep_file(path: Path) -> str:
    """The text of the sweep file ``path``, checked to be a small regular UTF-8 file."""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise FileNotFoundError(f"sweep file {str(path)!r} does not exist") from None
    except OSError as exc:
        raise ValueError(f"sweep file {str(path)!r} cannot be read: {_os_cause(exc)}") from None
    if stat.S_ISDIR(info.st_mode):
        raise ValueError(f"sweep file {str(path)!r} is a directory, not a TOML file")
    if not stat.S_ISREG(info.st_mode):
        raise ValueError(f"sweep file {str(path)!r} is not a regular file")
    if info.st_size > MAX_FILE_BYTES:
        raise ValueError(
            f"sweep file {str(path)!r} is {info.st_size:,} bytes, more than a sweep file "
            f"may be ({MAX_FILE_BYTES:,})"
        )
    try:
        with path.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"sweep file {str(path)!r} cannot be read: {_os_cause(exc)}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ValueError(f"sweep file {str(path)!r} is more than {MAX_FILE_BYTES:,} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ValueError(
            f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}); a sweep "
            "file is TOML, which is UTF-8: save it as UTF-8"
        ) from None


def _os_cause(exc: OSError) -> str:
    """The cause of an OSError in words (its strerror, else its message)."""
    return exc.strerror or _one_line(exc)


def _table(spec: dict, key: str, where: str) -> dict:
    value = spec.get(key, {})
    if not isinstance(value, dict):
        raise ValueError(f"{where}{key} must be a table, got {value!r}")
    return value


def _axes(grid: dict, where: str) -> dict:
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"{where}.{key} must be a non-empty list of values, got {values!r}")
    return grid


def _coerce(cls: type, name: str, value, where: str):
    """``value`` checked against the field ``cls.name`` ("none" is None where optional)."""
    hints = typing.get_type_hints(cls)
    _, optional, _ = field_kind(hints[name])
    if optional and isinstance(value, str) and value.lower() == "none":
        value = None
    try:
        return check_type(cls, name, value, hints[name])
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _check_fields(method: str, entries: dict, where: str) -> None:
    """Every key of ``entries`` is a field ``method``'s config may set from a sweep."""
    command, fixed = METHODS[method]
    cls = COMMANDS[command].config_cls
    names = {f.name for f in dataclasses.fields(cls)}
    for key in entries:
        if key in SWEEP_FIELDS:
            raise ValueError(f"{where}.{key} is set by the sweep itself; remove it")
        if key in fixed:
            raise ValueError(
                f"{where}.{key} is set by the method ({method}: {key} = {fixed[key]!r}); "
                "choose the method instead"
            )
        if key not in names:
            raise ValueError(
                f"{where}.{key}: {key!r} is not a field of {method} ({cls.__name__}); "
                f"see python -m occmatch_train {command} --help"
            )


def _value_text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "x".join(map(_value_text, value))
    return re.sub(r"[^A-Za-z0-9._-]", "_", str(value))


def _fill_fields(config, template: str, where: str) -> str:
    """``template`` with each ``{field}`` replaced by the trial config's value of it.

    Only plain field names are accepted between braces: no attribute (``{a.b}``),
    index (``{a[0]}``), conversion (``{a!r}``) or format spec (``{a:>9}``), and no empty
    ``{}``; ``{{`` and ``}}`` are literal braces. Each field's value is written as
    ``str`` writes it.

    Parameters
    ----------
    config : dataclass instance
        The trial's config.
    template : str
    where : str
        The entry of the sweep file, for the messages (``"base.demos"``).

    Returns
    -------
    str
        The filled template.

    Raises
    ------
    ValueError
        Naming ``where`` and the template: unbalanced braces, or a field that is not a
        plain name of a field of the config.
    """
    values = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    hint = "braces name a config field, as in 'demos/{env_id}.npz'"
    shown = _short(repr(template), 80)
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as exc:
        raise ValueError(f"{where}: {shown} is not a valid template ({exc}); {hint}") from None
    out = []
    for literal, name, spec, conversion in parts:
        out.append(literal)
        if name is None:
            continue
        text = "{" + name + ("" if conversion is None else "!" + conversion)
        text += ("" if not spec else ":" + spec) + "}"
        if not name.isidentifier() or conversion is not None or spec:
            raise ValueError(
                f"{where}: {shown} has {_short(text)}, which is not a plain field name "
                f"(no attribute, index, conversion or format spec); {hint}"
            )
        if name not in values:
            raise ValueError(
                f"{where}: {shown} names {{{name}}}, which is not a field of "
                f"{type(config).__name__}"
            )
        out.append(str(values[name]))
    return "".join(out)


def _short(text: str, limit: int = 60) -> str:
    """``text``, cut to ``limit`` characters with an ellipsis where longer."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_size(sizes: dict, max_trials: int) -> None:
    """Refuse a grid of more than ``max_trials`` trials (``sizes``: method -> count)."""
    total = sum(sizes.values())
    if total > max_trials:
        each = ", ".join(f"{m}: {n:,}" for m, n in sizes.items())
        raise ValueError(
            f"the grid has {total:,} trials ({each}), more than the {max_trials:,} a sweep "
            "may have: shorten its axes, split it into several files, or raise the cap "
            "with --max-trials"
        )


def trial_name(method: str, config, axes: dict) -> str:
    """The deterministic name of a trial.

    Parameters
    ----------
    method : str
    config : dataclass instance
        The trial's config (its ``env_id``, ``trajectories``, ``seed``).
    axes : dict
        The trial's grid values (field -> value); those other than ``method``,
        ``env_id``, ``trajectories`` and ``seed`` are appended in field order.

    Returns
    -------
    str
        ``<method>-<env_id>-traj<trajectories>-seed<seed>[-<field>=<value>...]``.
    """
    name = f"{method}-{_value_text(config.env_id)}-traj{config.trajectories}-seed{config.seed}"
    for key in sorted(set(axes) - {"method", *_NAME_FIELDS}):
        name += f"-{key}={_value_text(axes[key])}"
    return name


def expand_sweep(spec: dict, *, base_dir, directory, max_trials: int = MAX_TRIALS) -> list[Trial]:
    """The trials of a parsed sweep file.

    Parameters
    ----------
    spec : dict
        The TOML document: ``grid`` (with ``method``), optional ``base`` and
        ``methods.<method>`` tables (each may hold ``preset`` and, for a method, its own
        ``grid``).
    base_dir : path-like
        Relative ``demos`` paths are taken from here (the sweep file's directory).
    directory : path-like
        The sweep directory.
    max_trials : int, default MAX_TRIALS
        The most trials the grid may have (all methods together, each method's grid
        the product of its axes' lengths), checked before any trial is built.

    Returns
    -------
    list of Trial
        Validated: each trial's config was built. In grid order: ``[grid]``'s axes as
        written (``method`` among them), the last varying fastest, then each method's own
        grid axes.

    Raises
    ------
    ValueError
        Naming the entry: an unknown top-level key, method or field, a field the sweep
        sets itself, a grid axis that is not a list, a value of the wrong type, an
        invalid preset or value, a ``demos`` template that is not plain field names, a
        trial name too long for a file name, two trials of the same name; or a grid of
        more than ``max_trials`` trials (its size per method).
    """
    directory = Path(directory).resolve()
    grid, base, method_tables = _sections(spec)
    methods = grid["method"]
    base_preset = base.pop("preset", None)
    axes = {k: v for k, v in grid.items() if k != "method"}
    _check_size(_grid_sizes(methods, axes, method_tables), max_trials)
    trials: list = []  # (place in grid order, Trial)
    for m in methods:
        preset, options, coerced, sources = _method_settings(
            m, base, axes, method_tables, base_preset
        )
        ranges = [range(len(v)) for v in coerced.values()]
        for own_rank, index in enumerate(itertools.product(*ranges)):
            at = dict(zip(coerced, index, strict=True))
            values = {k: coerced[k][i] for k, i in at.items()}
            # the place in grid order: [grid]'s axes as written (method among them), then
            # the method's own axes
            place = (*(methods.index(m) if k == "method" else at[k] for k in grid), own_rank)
            trial = _trial(m, preset, {**options, **values}, values, sources,
                           base_dir=base_dir, directory=directory)  # fmt: skip
            trials.append((place, trial))
    return _unique([t for _, t in sorted(trials, key=lambda item: item[0])])


def _sections(spec: dict) -> tuple[dict, dict, dict]:
    """The ``[grid]``, ``[base]`` and ``[methods]`` tables of a sweep file, checked.

    Returns
    -------
    grid : dict
        Its axes, each a non-empty list; ``method`` a list of distinct methods of
        :data:`METHODS`.
    base : dict
        A copy of ``[base]``.
    method_tables : dict
        Method -> its table, each of a method in ``grid.method``.
    """
    unknown = sorted(set(spec) - set(_TOP_KEYS))
    if unknown:
        raise ValueError(f"unknown top-level keys {unknown} (a sweep file has {list(_TOP_KEYS)})")
    grid = _axes(_table(spec, "grid", ""), "grid")
    base = dict(_table(spec, "base", ""))
    method_tables = _table(spec, "methods", "")
    if "method" not in grid:
        raise ValueError(f"grid.method is required: a list of methods among {list(METHODS)}")
    methods = grid["method"]
    for m in methods:
        if not isinstance(m, str) or m not in METHODS:
            raise ValueError(f"grid.method: unknown method {m!r} (methods: {list(METHODS)})")
    if len(set(methods)) != len(methods):
        raise ValueError(f"grid.method lists a method twice: {methods}")
    for m, table in method_tables.items():
        if m not in METHODS:
            raise ValueError(f"methods.{m}: unknown method {m!r} (methods: {list(METHODS)})")
        if m not in methods:
            raise ValueError(f"methods.{m}: {m} is not in grid.method {methods}")
        if not isinstance(table, dict):
            raise ValueError(f"methods.{m} must be a table, got {table!r}")
    return grid, base, method_tables


def _grid_sizes(methods: list, axes: dict, method_tables: dict) -> dict:
    """Method -> its number of trials, the product of its axes' lengths.

    Each method's grid is sized before any trial is built: a few lists of ten values are
    billions of trials.
    """
    sizes = {m: math.prod(len(v) for v in axes.values()) for m in methods}
    for m in methods:
        own_grid = method_tables.get(m, {}).get("grid", {})
        if isinstance(own_grid, dict):
            sizes[m] *= math.prod(len(v) for v in own_grid.values() if isinstance(v, list))
    return sizes


def _method_settings(m: str, base: dict, axes: dict, method_tables: dict, base_preset):
    """What every trial of method ``m`` is built from, checked.

    Returns
    -------
    preset : str or None
    options : dict
        The method's defining values, ``[base]`` and its own table's, each checked
        against its field.
    coerced : dict
        Every grid axis of the method (``[grid]``'s and its own) -> its checked values.
    sources : dict
        Field -> the entry of the sweep file that sets it (``"base"``, ``"grid"``,
        ``"methods.<m>"``, ``"methods.<m>.grid"``).
    """
    own = dict(method_tables.get(m, {}))
    preset = own.pop("preset", base_preset)
    where_preset = f"methods.{m}.preset" if "preset" in method_tables.get(m, {}) else "base.preset"
    own_axes = _axes(_table(own, "grid", f"methods.{m}."), f"methods.{m}.grid")
    own.pop("grid", None)
    command, fixed = METHODS[m]
    cls = COMMANDS[command].config_cls
    entries = (("base", base), ("grid", axes), (f"methods.{m}", own),
               (f"methods.{m}.grid", own_axes))  # fmt: skip
    for where, table in entries:
        _check_fields(m, table, where)
    sources: dict = {}
    for where, table in entries:
        for key in table:
            if key in sources:
                raise ValueError(f"{where}.{key} is also set in {sources[key]}.{key}")
            sources[key] = where
    if preset is not None and not isinstance(preset, str):
        raise ValueError(f"{where_preset} must be a string, got {preset!r}")
    preset = preset or None
    presets = getattr(cls, "PRESETS", {})
    if preset is not None and preset not in presets:
        raise ValueError(
            f"{where_preset}: {preset!r} is not a preset of {m} (its presets: "
            f'{sorted(presets)}); set methods.{m}.preset = "" for its defaults'
        )
    options = dict(fixed)
    for key, value in {**base, **own}.items():
        options[key] = _coerce(cls, key, value, f"{sources[key]}.{key}")
    coerced = {
        key: [_coerce(cls, key, v, f"{sources[key]}.{key}[{i}]") for i, v in enumerate(values)]
        for key, values in {**axes, **own_axes}.items()
    }
    return preset, options, coerced, sources


def _trial(m: str, preset, opts: dict, values: dict, sources: dict, *, base_dir,
           directory: Path) -> Trial:  # fmt: skip
    """One trial of method ``m``: its config built (and its ``demos`` template filled).

    Returns
    -------
    Trial
        Named by :func:`trial_name` from ``values`` (its grid values), with its run
        directory and log in ``directory``.
    """
    command = METHODS[m][0]
    cls = COMMANDS[command].config_cls
    described = " ".join([f"method={m}", *(f"{k}={_value_text(v)}" for k, v in values.items())])
    try:
        cfg = make_config(cls, preset, **opts)
        if isinstance(cfg.demos, str) and "{" in cfg.demos:
            opts["demos"] = _fill_fields(cfg, cfg.demos, f"{sources['demos']}.demos")
        if opts.get("demos") is not None and not Path(opts["demos"]).is_absolute():
            opts["demos"] = _portable(Path(base_dir) / opts["demos"])
        if opts.get("demos") != cfg.demos:
            cfg = make_config(cls, preset, **opts)
    except ValueError as exc:
        raise ValueError(f"trial {described}: {exc}") from None
    if cfg.final_eval_episodes < 1:
        raise ValueError(
            f"trial {described}: final_eval_episodes must be at least 1 "
            "in a sweep (a trial is finished when its final evaluation exists)"
        )
    name = trial_name(m, cfg, {"method": m, **values})
    if len(name.encode()) > _MAX_NAME_BYTES:
        raise ValueError(
            f"trial {described}: its name is {len(name.encode())} bytes long, more "
            f"than a run directory's name may be ({_MAX_NAME_BYTES}): shorten the "
            "values of its grid axes"
        )
    opts = {k: list(v) if isinstance(v, tuple) else v for k, v in opts.items()}
    return Trial(
        name=name,
        method=m,
        command=command,
        preset=preset,
        options=opts,
        run_dir=_portable(directory / "runs" / name),
        log=_portable(directory / "logs" / f"{name}.log"),
    )


def _unique(trials: list[Trial]) -> list[Trial]:
    """``trials``, refused where two have the same name."""
    seen: dict[str, Trial] = {}
    for t in trials:
        if t.name in seen:
            raise ValueError(
                f"two trials are both named {t.name!r}: {seen[t.name].options} and {t.options}"
            )
        seen[t.name] = t
    return trials


# ---------------------------------------------------------------------- trial state


def evaluation_is_current(run_dir, config) -> bool:
    """Whether ``run_dir`` holds the final evaluation of the run that ``config`` describes.

    Parameters
    ----------
    run_dir : path-like
    config : dataclass instance
        The trial's config.

    Returns
    -------
    bool
        True when ``policy.pt`` exists, ``evaluation.json`` is readable, has
        ``final_eval_episodes`` episodes and is not of an earlier iteration than the
        last logged row (:func:`occmatch_train.run_state.evaluation_is_current`, strict),
        and ``config.json`` is of the config's command (where it records one) and equals
        ``config`` in every field but ``run_dir``, ``resume``, ``restart``, ``progress``,
        ``threads`` and ``tensorboard``.
    """
    run_dir = Path(run_dir)
    if not has_policy(run_dir):
        return False
    ev = read_evaluation(run_dir)
    saved = read_json(run_dir / CONFIG_FILE)
    if ev is None or not isinstance(saved, dict):
        return False
    if ev.get("episodes") != config.final_eval_episodes:
        return False
    if not run_state.evaluation_is_current(run_dir, strict=True, evaluation=ev):
        return False
    command, saved = split_command(saved)
    if command is not None and command != config.COMMAND:
        return False
    wanted = json.loads(config_to_json(config))
    return all(saved.get(k) == v for k, v in wanted.items() if k not in _NOT_COMPARED)


def trial_state(trial: Trial) -> str:
    """What running ``trial`` now would do, from its run directory.

    Returns
    -------
    str
        ``"finished"`` (:func:`evaluation_is_current`), ``"resume"`` (a checkpoint to
        continue from), ``"restart"`` (logs but no checkpoint) or ``"new"``.
    """
    run_dir = Path(trial.run_dir)
    if evaluation_is_current(run_dir, trial.config()):
        return "finished"
    if has_checkpoint(run_dir):
        return "resume"
    if run_dir.is_dir() and has_rows(run_dir):
        return "restart"
    return "new"


# ---------------------------------------------------------------------- one trial


def run_trial(trial: Trial) -> dict:
    """Train (or resume) and evaluate one trial in this process; skip it if finished.

    The command's runner is called with the trial's config (``progress=False``), its
    output appended to ``trial.log``; torch uses the config's ``threads`` (1 unless the
    sweep file sets it). A run whose final evaluation is missing afterwards (it was
    killed while evaluating) is evaluated with its ``final_eval_episodes``.

    Returns
    -------
    dict
        ``name``, ``status`` (``"finished"`` or ``"skipped"``), ``state`` (the
        :func:`trial_state` it started from), ``return_mean``, ``sinkhorn_mean`` (of
        its ``evaluation.json``), ``seconds`` (this call's wall time).

    Raises
    ------
    Exception
        Whatever the trainer or the evaluation raises.
    """
    t0 = time.perf_counter()
    state = trial_state(trial)
    if state != "finished":
        from .provenance import recorded_command
        from .threads import limit_threads

        control = {"resume": True} if state == "resume" else {}
        control = {"restart": True} if state == "restart" else control
        cfg = trial.config(**control)
        limit_threads(cfg.threads)
        log = Path(trial.log)
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("a") as f, redirect_stdout(f), redirect_stderr(f):
            print(f"=== {datetime.datetime.now().isoformat(timespec='seconds')} {state}: "
                  f"{trial.command_line()}", flush=True)  # fmt: skip
            try:
                with recorded_command(["python -m occmatch_train", *trial.args()]):
                    status = COMMANDS[trial.command].load()(cfg)
                if status:
                    raise RuntimeError(f"{trial.command} exited with status {status}")
                if not evaluation_is_current(trial.run_dir, cfg):
                    from .algos.results import final_evaluation

                    final_evaluation(cfg, trial.run_dir)
            except BaseException:
                print(_portable_traceback(), end="", flush=True)  # into the trial's log
                raise
    ev = read_evaluation(trial.run_dir) or {}
    return {
        "name": trial.name,
        "status": "skipped" if state == "finished" else "finished",
        "state": state,
        "return_mean": ev.get("return_mean"),
        "sinkhorn_mean": ev.get("sinkhorn_mean"),
        "seconds": time.perf_counter() - t0,
    }


def _portable(path: Path) -> str:
    """``path`` relative to the working directory where it lies inside it, else absolute.

    Run directories inside the working directory (a sweep kept in a repository, such
    as the committed reduced reproduction) are then recorded without the machine's
    own directories, in their configs, checkpoints and provenance.
    """
    path = Path(path).resolve()
    try:
        return str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _portable_traceback() -> str:
    """The traceback of the exception being handled, chained causes included, with the
    files inside the working directory named relative to it (as :func:`_portable`), so
    that a sweep kept in a repository records no directory of the machine it ran on."""
    first = te = traceback.TracebackException(*sys.exc_info())
    cwd, seen = Path.cwd().resolve(), set()
    while te is not None and id(te) not in seen:
        seen.add(id(te))
        for frame in te.stack:
            # (a file outside the working directory, the interpreter's or the installed
            # packages', keeps its name)
            with contextlib.suppress(ValueError, OSError):
                frame.filename = str(Path(frame.filename).resolve().relative_to(cwd))
        te = te.__cause__ or (None if te.__suppress_context__ else te.__context__)
    return "".join(first.format())


def _attempt(trial: Trial, cwd: str | None = None) -> dict:
    """:func:`run_trial`, with an exception returned as a ``"failed"`` outcome.

    A trial with relative paths runs in ``cwd``, the sweep's working directory (a Ray
    worker may start elsewhere).
    """
    try:
        if cwd is not None and not Path(trial.run_dir).is_absolute():
            if not Path(cwd).is_dir():
                raise FileNotFoundError(
                    f"trial {trial.name} has its run directory relative to the sweep's "
                    f"working directory {cwd}, which this node lacks; give --storage an "
                    "absolute path on storage every node sees"
                )
            os.chdir(cwd)
        return run_trial(trial)
    except Exception as exc:
        return {
            "name": trial.name,
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": _portable_traceback(),
        }


def record_failure(directory, trial: Trial, outcome: dict) -> Path:
    """Write ``failures/<name>.json`` for a failed trial.

    Parameters
    ----------
    directory : path-like
        The sweep directory.
    trial : Trial
    outcome : dict
        With ``error`` (one line) and ``traceback``.

    Returns
    -------
    pathlib.Path
        The JSON file: ``trial``, ``method``, ``command_line``, ``run_dir``, ``log``,
        ``error``, ``traceback``, ``time`` (ISO 8601).
    """
    path = Path(directory) / "failures" / f"{trial.name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "trial": trial.name,
        "method": trial.method,
        "command_line": trial.command_line(),
        "run_dir": trial.run_dir,
        "log": trial.log,
        "error": outcome.get("error", "unknown error"),
        "traceback": outcome.get("traceback", ""),
        "time": datetime.datetime.now().isoformat(timespec="seconds"),
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    os.replace(tmp, path)
    return path


# ---------------------------------------------------------------------- the sweep


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _outcome_line(trial: Trial, outcome: dict, failure: Path | None) -> str:
    if outcome["status"] == "failed":
        return f"FAILED {trial.name}: {_one_line(outcome['error'])} (record: {failure})"
    ret, met = outcome.get("return_mean"), outcome.get("sinkhorn_mean")
    numbers = ", ".join(
        text
        for text in (
            None if ret is None else f"return {ret:.1f}",
            None if met is None else f"Sinkhorn metric {met:.4f}",
        )
        if text
    )
    how = {"resume": "resumed and finished", "restart": "restarted and finished"}
    verb = how.get(outcome.get("state"), "finished")
    seconds = outcome["seconds"]
    took = f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"
    return f"{verb} {trial.name}: {numbers} ({took})"


def _run_on_ray(trials, *, address, num_cpus, on_outcome: Callable) -> None:
    import ray

    quiet = {"log_to_driver": False, "logging_level": logging.WARNING}
    if address:
        ray.init(address=address, **quiet)
    else:  # a new local instance, whatever RAY_ADDRESS says
        ray.init(
            address="local", num_cpus=num_cpus or os.cpu_count() or 1,
            include_dashboard=False, **quiet,
        )  # fmt: skip
    try:
        task = ray.remote(_attempt)
        refs = {}
        for t in trials:
            threads = t.config().threads
            env = {k: str(threads) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                             "MKL_NUM_THREADS")}  # fmt: skip
            # max_retries=0: a trial whose worker died (killed, out of memory, its node
            # lost) is recorded as failed like one that raised, and the next run of the
            # sweep resumes it; by default Ray would rerun it at once in a new worker (up
            # to 3 times: again and again where it ran out of memory), unrecorded.
            ref = task.options(
                num_cpus=threads, name=t.name, max_retries=0, runtime_env={"env_vars": env}
            ).remote(t, os.getcwd())
            refs[ref] = t
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                t = refs.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as exc:  # the worker died, the node was lost, ...
                    outcome = {
                        "name": t.name,
                        "status": "failed",
                        "error": f"{type(exc).__name__}: {_one_line(exc)[:2000]}",
                        "traceback": str(exc),
                    }
                on_outcome(t, outcome)
    finally:
        ray.shutdown()


def run_sweep(
    sweep: Sweep,
    *,
    local: bool = False,
    address: str | None = None,
    num_cpus: int | None = None,
    progress: bool = True,
) -> dict:
    """Run every trial of ``sweep`` that is not finished; record the failures.

    Writes ``sweep.toml`` (a copy of the file) and ``trials.json`` (every trial's name,
    method, command, preset, options and run directory) into the sweep directory,
    prints a line per finished or failed trial (stdout) under an overall progress bar
    (stderr), and a closing line.

    Parameters
    ----------
    sweep : Sweep
    local : bool, default False
        Run the trials one after another in this process instead of on Ray.
    address : str, optional
        The Ray cluster (``"auto"``, ``"ray://HOST:PORT"``); default a local Ray.
    num_cpus : int, optional
        CPUs of the local Ray (default ``os.cpu_count()``).
    progress : bool, default True

    Returns
    -------
    dict
        ``directory`` (str), ``trials`` (count), ``skipped`` (names already finished),
        ``finished`` (names finished now), ``failed`` (name -> error line).
    """
    from tqdm import tqdm

    directory = sweep.directory
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "sweep.toml").write_bytes(sweep.path.read_bytes())
    listing = [dataclasses.asdict(t) for t in sweep.trials]
    (directory / "trials.json").write_text(json.dumps(listing, indent=2) + "\n")
    states = {t.name: trial_state(t) for t in sweep.trials}
    pending = [t for t in sweep.trials if states[t.name] != "finished"]
    skipped = [t.name for t in sweep.trials if states[t.name] == "finished"]
    resumed = sum(states[t.name] == "resume" for t in pending)
    where = "in this process" if local else f"on Ray ({address or 'local'})"
    print(
        f"sweep {sweep.path}: {len(sweep.trials)} trials in {directory}: {len(skipped)} "
        f"already finished, {len(pending)} to run ({resumed} resumed) {where}",
        flush=True,
    )
    summary = {"directory": str(directory), "trials": len(sweep.trials), "skipped": skipped,
               "finished": [], "failed": {}}  # fmt: skip
    bar = tqdm(
        total=len(sweep.trials), initial=len(skipped), desc="trials", disable=not progress,
        file=sys.stderr, dynamic_ncols=True,
    )  # fmt: skip

    def on_outcome(trial: Trial, outcome: dict) -> None:
        failure = None
        record = directory / "failures" / f"{trial.name}.json"
        if outcome["status"] == "failed":
            failure = record_failure(directory, trial, outcome)
            summary["failed"][trial.name] = _one_line(outcome["error"])
        else:
            record.unlink(missing_ok=True)
            summary["finished"].append(trial.name)
        tqdm.write(_outcome_line(trial, outcome, failure), file=sys.stdout)
        sys.stdout.flush()
        bar.update(1)

    try:
        if local:
            for t in pending:
                on_outcome(t, _attempt(t))
        elif pending:
            _run_on_ray(pending, address=address, num_cpus=num_cpus, on_outcome=on_outcome)
    except KeyboardInterrupt:
        bar.close()
        print("interrupted: run the same command again to resume", file=sys.stderr)
        raise
    bar.close()
    print(
        f"sweep {sweep.path}: {len(skipped) + len(summary['finished'])} of "
        f"{len(sweep.trials)} trials finished, {len(summary['failed'])} failed"
        + (f" (records in {directory / 'failures'})" if summary["failed"] else ""),
        flush=True,
    )
    return summary


def check_demonstrations(sweep: Sweep) -> None:
    """Check that every unfinished trial's demonstrations file exists.

    A finished trial needs none (its run directory keeps the expert set it used).

    Parameters
    ----------
    sweep : Sweep

    Raises
    ------
    ValueError
        Naming the sweep file, the first trial whose file is missing, the file, how many
        other trials miss one, and (for an environment whose bundled expert comes without
        demonstrations) the ``demos`` command that writes them.
    """
    missing = []
    for t in sweep.trials:
        if trial_state(t) == "finished":
            continue
        cfg = t.config()
        try:
            path = cfg.demos_path()
        except FileNotFoundError as exc:
            missing.append((t, str(exc)))
            continue
        try:
            present = path.is_file()
        except OSError as exc:  # a name too long, say
            missing.append((t, f"demos file {_short(repr(str(path)))} cannot be checked: "
                               f"{_os_cause(exc)}"))  # fmt: skip
            continue
        if not present:
            hint = ""
            if (bundled_data_dir(cfg.env_id) / "policy.pt").exists():
                hint = (
                    f" (write it from the bundled expert: python -m occmatch_train demos "
                    f"--env {cfg.env_id} --episodes 32 --output {shlex.quote(str(path))})"
                )
            missing.append((t, f"demos file {str(path)!r} does not exist{hint}"))
    if missing:
        first, message = missing[0]
        others = len(missing) - 1
        raise ValueError(
            f"{sweep.path}: trial {first.name}: {message}"
            + (f"; {others} other trials miss theirs" if others > 1 else "")
            + ("; 1 other trial misses its file" if others == 1 else "")
        )


def _print_plan(sweep: Sweep) -> None:
    states = [trial_state(t) for t in sweep.trials]
    counts = {s: states.count(s) for s in ("finished", "resume", "restart", "new")}
    print(
        f"sweep {sweep.path}: {len(sweep.trials)} trials in {sweep.directory} ("
        + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
        + ")"
    )
    width = max(map(len, counts))
    for t, state in zip(sweep.trials, states, strict=True):
        failed = (sweep.directory / "failures" / f"{t.name}.json").is_file()
        print(f"{state:<{width}}  {t.name}{'  (failed before)' if failed else ''}")
        print(f"{'':<{width}}  {t.command_line()}")


def main(cfg) -> int:
    """The ``sweep`` command.

    Returns
    -------
    int
        0 when every trial is finished (or with ``dry_run``), 1 when a trial failed or
        Ray (without ``local``) or tensorboard (for a trial with ``tensorboard``) is not
        installed.
    """
    sweep = load_sweep(cfg.sweep, cfg.storage, max_trials=cfg.max_trials)
    if cfg.dry_run:
        _print_plan(sweep)
    check_demonstrations(sweep)
    if cfg.dry_run:
        return 0
    prog = "python -m occmatch_train sweep"
    tensorboard = any(t.options.get("tensorboard") for t in sweep.trials)
    if tensorboard and importlib.util.find_spec("tensorboard") is None:
        print(f"{prog}: {TENSORBOARD_MISSING}", file=sys.stderr)
        return 1
    if not cfg.local and importlib.util.find_spec("ray") is None:
        print(f"{prog}: {RAY_MISSING}", file=sys.stderr)
        return 1
    summary = run_sweep(
        sweep,
        local=cfg.local,
        address=cfg.address,
        num_cpus=cfg.num_cpus,
        progress=cfg.progress,
    )
    return 1 if summary["failed"] else 0
