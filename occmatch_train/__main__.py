"""Command line: ``python -m occmatch_train COMMAND [options]``; see ``--help``."""

from __future__ import annotations

import importlib.util
import sys

from .cli import COMMANDS, build_parser, config_from_namespace
from .config import SB3_MISSING, TENSORBOARD_MISSING, needs_sb3

__all__ = ["main"]

#: Packages of the ``train`` extra that every command needs.
_TRAIN_EXTRA = ("torch", "gymnasium", "mujoco")


def _missing_extra() -> list[str]:
    return [name for name in _TRAIN_EXTRA if importlib.util.find_spec(name) is None]


def _install_hint(extra: str) -> str:
    """Say how to install the optional dependencies ``extra`` of occmatch.

    Parameters
    ----------
    extra : str
        The name of an extra of ``pyproject.toml`` (``"train"``, ``"sweep"``, ...).

    Returns
    -------
    str
        One line with both commands: ``pip install -e ".[EXTRA]"`` from a checkout of
        the repository (its root as the working directory), and
        ``pip install 'occmatch[EXTRA]'`` from a package index.
    """
    return (
        f'pip install -e ".[{extra}]" in a checkout of the repository, '
        f"or pip install 'occmatch[{extra}]' from a package index"
    )


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the chosen command.

    Returns
    -------
    int
        The process exit status: 0 on success, 1 when the ``train`` extra (or, for
        ``--tensorboard``, the ``tensorboard`` extra; for a Stable-Baselines3
        ``--policy``, the ``sb3`` extra) is not installed, 2 when the
        command rejects its input (the message goes to stderr); a command may return
        another status (``evaluate``: 3 when a solve did not converge; ``sweep``: 1
        when a trial failed). Invalid options exit through argparse with the
        subcommand's usage.
    """
    parser, subparsers = build_parser()
    ns, extra = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    sub = subparsers[ns.command]
    if extra:
        sub.error(f"unrecognized arguments: {' '.join(extra)}")
    command = COMMANDS[ns.command]
    try:
        config = config_from_namespace(command.config_cls, ns)
    except ValueError as exc:
        sub.error(str(exc))
    missing = _missing_extra()
    if missing:
        print(
            f"{parser.prog} {ns.command}: needs the training extra ({', '.join(missing)} "
            f"not installed): {_install_hint('train')}",
            file=sys.stderr,
        )
        return 1
    if getattr(config, "tensorboard", False) and importlib.util.find_spec("tensorboard") is None:
        print(f"{parser.prog} {ns.command}: {TENSORBOARD_MISSING}", file=sys.stderr)
        return 1
    if needs_sb3(config) and importlib.util.find_spec("stable_baselines3") is None:
        print(f"{parser.prog} {ns.command}: {SB3_MISSING}", file=sys.stderr)
        return 1
    run = command.load()
    try:
        return int(run(config) or 0)
    except (ValueError, OSError) as exc:
        # a refused input or an operating-system refusal (a missing, unreadable or
        # unwritable path, a full disk): one line naming it, not a traceback
        print(f"{parser.prog} {ns.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
