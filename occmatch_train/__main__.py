"""Command line: ``python -m occmatch_train COMMAND [options]``; see ``--help``."""

from __future__ import annotations

import sys

from . import algos as _algos  # noqa: F401
from . import evaluation as _evaluation  # noqa: F401
from . import plots as _plots  # noqa: F401
from . import tools as _tools  # noqa: F401
from .algos import expert as _expert  # noqa: F401
from .algos import sil as _sil  # noqa: F401
from .cli import COMMANDS, build_parser, config_from_namespace

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the chosen command.

    Returns
    -------
    int
        The process exit status: 0 on success, 2 when the command rejects its input
        (the message goes to stderr). Invalid options exit through argparse.
    """
    parser = build_parser()
    ns = parser.parse_args(sys.argv[1:] if argv is None else argv)
    command = COMMANDS[ns.command]
    try:
        config = config_from_namespace(command.config_cls, ns)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        return int(command.run(config) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"{parser.prog} {ns.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
