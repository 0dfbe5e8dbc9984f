"""Command-line interface generated from config dataclasses.

Every command is a config dataclass plus a function that runs it. Each dataclass field
becomes one ``--option`` whose help string is the field's ``metadata["help"]``, so
``--help`` documents every setting. A class attribute ``PRESETS`` (name -> field
overrides) provides named budgets selected with ``--preset``; options given on the
command line override the preset.

New commands (``sil``, ``evaluate``, ``bc``, ``gail``, ``airl``) register themselves with
:func:`register_command`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass

__all__ = [
    "COMMANDS",
    "Command",
    "add_config_arguments",
    "build_parser",
    "config_from_json",
    "config_from_namespace",
    "config_to_json",
    "make_config",
    "register_command",
]


@dataclass(frozen=True)
class Command:
    """A registered subcommand: its name, config class, runner and one-line help."""

    name: str
    config_cls: type
    run: Callable
    help: str


#: Registered subcommands, by name.
COMMANDS: dict[str, Command] = {}


def register_command(name: str, config_cls: type, help: str):
    """Decorator registering ``fn(config)`` as subcommand ``name``.

    Returns
    -------
    callable
        The decorator; it returns ``fn`` unchanged.
    """
    if not dataclasses.is_dataclass(config_cls):
        raise TypeError(f"config_cls must be a dataclass, got {config_cls!r}")

    def decorator(fn):
        COMMANDS[name] = Command(name, config_cls, fn, help)
        return fn

    return decorator


def _field_kind(tp) -> tuple[type, bool, bool]:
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


def add_config_arguments(parser: argparse.ArgumentParser, config_cls: type) -> None:
    """Add one option per field of ``config_cls`` to ``parser``.

    Options default to :data:`argparse.SUPPRESS`, so the namespace only holds the
    options that were given; :func:`config_from_namespace` applies them over a preset.
    A field whose metadata has ``positional=True`` may also be given as an optional
    positional argument (``evaluate RUN_DIR``).
    """
    hints = typing.get_type_hints(config_cls)
    defaults = config_cls()
    for f in dataclasses.fields(config_cls):
        if not f.init:
            continue
        text = f.metadata.get("help")
        if not text:
            raise TypeError(f"{config_cls.__name__}.{f.name} has no help metadata")
        scalar, optional, is_tuple = _field_kind(hints[f.name])
        flags = ["--" + f.name.replace("_", "-"), *f.metadata.get("aliases", ())]
        default = getattr(defaults, f.name)
        shown = " ".join(map(str, default)) if is_tuple else default
        help_text = f"{text} (default: {shown})"
        if scalar is bool and not is_tuple:
            parser.add_argument(
                *flags,
                dest=f.name,
                action=argparse.BooleanOptionalAction,
                default=argparse.SUPPRESS,
                help=help_text,
            )
        elif is_tuple:
            parser.add_argument(
                *flags,
                dest=f.name,
                type=scalar,
                nargs="+",
                default=argparse.SUPPRESS,
                metavar=scalar.__name__.upper(),
                help=help_text,
            )
        else:
            parser.add_argument(
                *flags,
                dest=f.name,
                type=_parse_optional(scalar) if optional else scalar,
                default=argparse.SUPPRESS,
                metavar=scalar.__name__.upper(),
                help=help_text,
            )
        if f.metadata.get("positional"):
            parser.add_argument(
                f"{f.name}_positional",
                nargs="?",
                type=_parse_optional(scalar) if optional else scalar,
                default=argparse.SUPPRESS,
                metavar=f.name.upper(),
                help=f"Same as --{f.name.replace('_', '-')}.",
            )


def make_config(config_cls: type, preset: str | None = None, **overrides):
    """Build a config from its class defaults, a named preset and explicit overrides.

    Returns
    -------
    dataclass instance
        Validated (``validate()`` is called when the class defines it).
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
    for name, value in values.items():
        _, _, is_tuple = _field_kind(hints[name])
        if is_tuple and value is not None:
            values[name] = tuple(value)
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
    """Inverse of :func:`config_to_json`; unknown keys raise ValueError.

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


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one subparser per registered command.

    Returns
    -------
    argparse.ArgumentParser
    """
    parser = argparse.ArgumentParser(
        prog="python -m occmatch_train",
        description="Train experts, write demonstrations and run imitation learners.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in sorted(COMMANDS):
        cmd = COMMANDS[name]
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
                help="Named budget applied before the other options (default: none, the "
                "quick laptop settings shown below).",
            )
        add_config_arguments(p, cmd.config_cls)
    return parser
