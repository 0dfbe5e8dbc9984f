"""Command-line interface generated from config dataclasses.

Every command is one row of :data:`COMMANDS`: its name, its config dataclass (from the
torch-free :mod:`occmatch_train.config`), the ``module:function`` that runs it, and a
line of help. The training commands are generated from the method registry
(:data:`occmatch_train.methods.METHODS`); the others are listed here. The runner's
module is imported only when the command runs, so ``python -m occmatch_train --help``
and ``COMMAND --help`` start without torch.

Each config field becomes one ``--option`` whose help string is the field's
``metadata["help"]``. A class attribute ``PRESETS`` (name -> field overrides) provides
named budgets selected with ``--preset``; options given on the command line override
the preset.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass

from . import config as _cfg
from .methods import METHODS, load

__all__ = [
    "COMMANDS",
    "Command",
    "add_config_arguments",
    "build_parser",
    "config_from_json",
    "config_from_namespace",
    "config_to_json",
    "make_config",
]


@dataclass(frozen=True)
class Command:
    """A subcommand: its name, config class, runner (``"module:function"``) and help."""

    name: str
    config_cls: type
    runner: str
    help: str

    def load(self) -> Callable:
        """Import and return the runner ``fn(config) -> int``.

        Returns
        -------
        callable
        """
        return load(self.runner)


#: The commands that train no method, in the order ``--help`` lists them after the
#: training commands.
_OTHER_COMMANDS = (
    Command(
        "demos",
        _cfg.DemosConfig,
        "occmatch_train.demos:main",
        "Write expert demonstrations (.npz).",
    ),
    Command(
        "export-expert",
        _cfg.ExportExpertConfig,
        "occmatch_train.expert_files:main",
        "Export a checkpoint as an expert directory.",
    ),
    Command(
        "evaluate",
        _cfg.EvaluateConfig,
        "occmatch_train.evaluation:main",
        "Evaluate a run, an expert or a policy of another library (--policy): return "
        "and Sinkhorn metric.",
    ),
    Command(
        "rollout",
        _cfg.RolloutConfig,
        "occmatch_train.policy_files:rollout_main",
        "Write a policy's deterministic test episodes (.npz) for python -m occmatch score.",
    ),
    Command(
        "video",
        _cfg.VideoConfig,
        "occmatch_train.video:main",
        "Write a GIF of a run's or a policy's test episode beside the bundled expert's.",
    ),
    Command(
        "summarize",
        _cfg.SummarizeConfig,
        "occmatch_train.run_summary:summarize_main",
        "Markdown table of evaluated runs.",
    ),
    Command(
        "plot-progress",
        _cfg.PlotConfig,
        "occmatch_train.run_summary:plot_main",
        "Plot training curves (return, Sinkhorn distance) of runs.",
    ),
    Command(
        "plot-diagnostics",
        _cfg.DiagnosticsConfig,
        "occmatch_train.diagnostics:main",
        "Plot every logged diagnostic of runs (lengths, distances, critic, reward, TRPO).",
    ),
    Command(
        "sweep",
        _cfg.SweepConfig,
        "occmatch_train.sweep:main",
        "Run a grid of training trials from a sweep file (on Ray, or --local).",
    ),
    Command(
        "report",
        _cfg.ReportConfig,
        "occmatch_train.sweep_report:main",
        "The paper's tables and figures from a sweep directory.",
    ),
)

#: Every subcommand, by name, in the order ``--help`` lists them: the training methods
#: of :data:`occmatch_train.methods.METHODS`, then the other commands.
COMMANDS: dict[str, Command] = {
    c.name: c
    for c in (
        *(Command(m.name, m.config_cls, m.runner, m.help) for m in METHODS),
        *_OTHER_COMMANDS,
    )
}


def field_kind(tp) -> tuple[type, bool, bool]:
    """Return (scalar type, optional, is_tuple) for a supported field annotation."""
    optional = False
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1:
            raise TypeError(f"unsupported field type {tp!r}")
        optional, tp = True, args[0]
        origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        return args[0], optional, True
    if tp in (int, float, str, bool):
        return tp, optional, False
    raise TypeError(f"unsupported field type {tp!r}")


def _parse_optional(scalar):
    def parse(text: str):
        if text.lower() in ("none", ""):
            return None
        return scalar(text)

    parse.__name__ = scalar.__name__
    return parse


def _shown(default, is_tuple: bool) -> str:
    return " ".join(map(str, default)) if is_tuple else str(default)


def add_config_arguments(parser: argparse.ArgumentParser, config_cls: type) -> None:
    """Add one option per field of ``config_cls`` to ``parser``.

    Options default to :data:`argparse.SUPPRESS`, so the namespace only holds the
    options that were given; :func:`config_from_namespace` applies them over a preset.
    The help shows the default once: ``(default: ...)`` is appended unless the help
    text already explains it. A string field with ``choices`` lists its valid values on
    a wrong one. A field whose metadata has ``positional=True`` may also be given as an
    optional positional argument (``evaluate RUN_DIR``).
    """
    hints = typing.get_type_hints(config_cls)
    defaults = config_cls()
    for f in dataclasses.fields(config_cls):
        if not f.init:
            continue
        text = f.metadata.get("help")
        if not text:
            raise TypeError(f"{config_cls.__name__}.{f.name} has no help metadata")
        scalar, optional, is_tuple = field_kind(hints[f.name])
        flags = ["--" + f.name.replace("_", "-"), *f.metadata.get("aliases", ())]
        if "default" not in text.lower():
            text = f"{text} (default: {_shown(getattr(defaults, f.name), is_tuple)})"
        kw: dict = {"dest": f.name, "default": argparse.SUPPRESS, "help": text}
        parse = _parse_optional(scalar) if optional else scalar
        if scalar is bool and not is_tuple:
            kw["action"] = argparse.BooleanOptionalAction
        elif is_tuple:
            kw.update(type=scalar, nargs="+", metavar=scalar.__name__.upper())
        elif f.metadata.get("choices"):
            kw.update(type=parse, choices=f.metadata["choices"])
        else:
            kw.update(type=parse, metavar=scalar.__name__.upper())
        parser.add_argument(*flags, **kw)
        if f.metadata.get("positional"):
            parser.add_argument(
                f"{f.name}_positional",
                nargs="?",
                type=parse,
                default=argparse.SUPPRESS,
                metavar=f.name.upper(),
                help=f"Same as --{f.name.replace('_', '-')}.",
            )


def check_type(config_cls: type, name: str, value, tp) -> object:
    """``value`` as the field's type, or a ValueError naming the field."""
    scalar, optional, is_tuple = field_kind(tp)
    if value is None:
        if optional:
            return None
        raise ValueError(f"{config_cls.__name__}.{name} must not be None")

    def one(v):
        if scalar is bool:
            ok = isinstance(v, bool)
        elif scalar is int:
            ok = isinstance(v, int) and not isinstance(v, bool)
        elif scalar is float:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        else:
            ok = isinstance(v, str)
        if not ok:
            raise ValueError(
                f"{config_cls.__name__}.{name} must be {scalar.__name__}"
                f"{' values' if is_tuple else ''}, got {v!r} ({type(v).__name__})"
            )
        return float(v) if scalar is float else v

    if is_tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{config_cls.__name__}.{name} must be a list, got {value!r}")
        return tuple(one(v) for v in value)
    return one(value)


def make_config(config_cls: type, preset: str | None = None, **overrides):
    """Build a config from its class defaults, a named preset and explicit overrides.

    Every value is checked against its field's type (an int field refuses ``"3"`` and
    ``True``; a float field accepts ints).

    Returns
    -------
    dataclass instance
        Validated (``validate()`` is called when the class defines it).

    Raises
    ------
    ValueError
        An unknown preset or field, a value of the wrong type, or an invalid value.
    """
    presets = getattr(config_cls, "PRESETS", {})
    values: dict = {}
    if preset is not None:
        if preset not in presets:
            raise ValueError(
                f"preset must be one of {sorted(presets)} for {config_cls.__name__}, got {preset!r}"
            )
        values.update(presets[preset])
    names = {f.name for f in dataclasses.fields(config_cls)}
    unknown = set(overrides) - names
    if unknown:
        raise ValueError(f"unknown {config_cls.__name__} fields: {sorted(unknown)}")
    values.update(overrides)
    hints = typing.get_type_hints(config_cls)
    values = {n: check_type(config_cls, n, v, hints[n]) for n, v in values.items()}
    config = config_cls(**values)
    if hasattr(config, "validate"):
        config.validate()
    return config


def config_from_namespace(config_cls: type, namespace: argparse.Namespace):
    """Build a config from a parsed namespace (``preset`` plus the given options).

    Returns
    -------
    dataclass instance
    """
    given = {
        f.name: getattr(namespace, f.name)
        for f in dataclasses.fields(config_cls)
        if hasattr(namespace, f.name)
    }
    for f in dataclasses.fields(config_cls):
        if f.metadata.get("positional") and hasattr(namespace, f"{f.name}_positional"):
            if f.name in given:
                raise ValueError(f"give {f.name} once, as an argument or as an option")
            given[f.name] = getattr(namespace, f"{f.name}_positional")
    return make_config(config_cls, getattr(namespace, "preset", None), **given)


def config_to_json(config) -> str:
    """Serialise a config dataclass to a JSON string (tuples become lists).

    Returns
    -------
    str
    """
    return json.dumps(dataclasses.asdict(config), sort_keys=True)


def config_from_json(config_cls: type, text: str):
    """Inverse of :func:`config_to_json`; unknown keys and wrong types raise ValueError.

    Returns
    -------
    dataclass instance
    """
    try:
        values = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"config JSON is malformed: {exc}") from exc
    if not isinstance(values, dict):
        raise ValueError("config JSON must be an object")
    return make_config(config_cls, None, **values)


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The top-level parser and one subparser per command of :data:`COMMANDS`.

    Returns
    -------
    parser : argparse.ArgumentParser
    subparsers : dict of str to argparse.ArgumentParser
        By command name (their ``error`` shows the subcommand's usage).
    """
    parser = argparse.ArgumentParser(
        prog="python -m occmatch_train",
        description="Train experts, write demonstrations, run imitation learners and "
        "evaluate them by return and by the Sinkhorn metric.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    subparsers = {}
    for name, cmd in COMMANDS.items():
        doc = (cmd.config_cls.__doc__ or "").strip()
        presets = getattr(cmd.config_cls, "PRESETS", {})
        epilog = "\n".join(
            f"preset {p}: " + ", ".join(f"{k}={v}" for k, v in over.items())
            for p, over in presets.items()
        )
        p = sub.add_parser(
            name,
            help=cmd.help,
            description=doc,
            epilog=epilog or None,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        if presets:
            p.add_argument(
                "--preset",
                choices=sorted(presets),
                default=None,
                help="Named budget applied before the other options (none: the quick "
                "laptop settings; each preset's values are listed below).",
            )
        add_config_arguments(p, cmd.config_cls)
        subparsers[name] = p
    return parser, subparsers
