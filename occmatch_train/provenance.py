"""Where a run came from: the code revision, the library versions and the command.

Every start of a run (new, resumed or restarted) appends one entry to
``provenance.json`` in its run directory, so that a committed result names the code
that produced each of its stretches of iterations:

.. code-block:: json

    {"sessions": [{"started": "2026-12-18T04:20:41Z", "start_iteration": 0,
                   "argv": ["python -m occmatch_train", "sil", "--preset", "small"],
                   "git_commit": "cf40d4e...", "git_dirty": false,
                   "versions": {"python": "3.11.9", "occmatch": "0.1.0", ...}}]}

``git_commit`` is that of the source checkout the package was imported from (None for
an installed wheel or without git); ``git_dirty`` says whether the code's tracked files
(the ``occmatch`` and ``occmatch_train`` packages, bundled data included, and
``pyproject.toml``) differed from that commit (None when unknown). Other files of the
checkout do not count: a run directory kept in it (a committed sweep's trial) changes
while it runs, and that is not a change of the code that ran.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import subprocess
import sys
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path

from .checkpoint import atomic_write_bytes

__all__ = ["PROVENANCE_FILE", "code_revision", "record_session", "session_entry"]

#: The file in a run directory that lists the run's sessions.
PROVENANCE_FILE = "provenance.json"

_PACKAGES = ("occmatch", "numpy", "scipy", "torch", "gymnasium", "mujoco", "POT")


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def code_revision(
    source: str | Path | None = None, *, paths=None
) -> tuple[str | None, bool | None]:
    """The git commit of the checkout holding ``source`` and whether it is dirty.

    Parameters
    ----------
    source : path-like, optional
        A file or directory inside the checkout (default: this package's directory).
    paths : sequence of path-like, optional
        Only changes to tracked files under these count (default: the whole checkout).

    Returns
    -------
    commit : str or None
        The full hash of ``HEAD``; None when ``source`` is not in a git checkout or git
        is not available.
    dirty : bool or None
        Whether tracked files (under ``paths``) differ from ``HEAD``; untracked files
        do not count. None when ``commit`` is None.
    """
    where = Path(source) if source is not None else Path(__file__).resolve().parent
    if where.is_file():
        where = where.parent
    commit = _git(["rev-parse", "HEAD"], where)
    if not commit:
        return None, None
    spec = [] if paths is None else ["--", *(str(Path(p).resolve()) for p in paths)]
    status = _git(["status", "--porcelain", "--untracked-files=no", *spec], where)
    return commit, None if status is None else bool(status)


def _code_paths() -> list[Path]:
    """The files whose changes make a session's code dirty: both packages' directories
    and the ``pyproject.toml`` beside them."""
    import occmatch

    here = Path(__file__).resolve().parent
    return [Path(occmatch.__file__).resolve().parent, here, here.parent / "pyproject.toml"]


def _versions() -> dict:
    out = {"python": sys.version.split()[0]}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


#: The command line to record instead of ``sys.argv`` (set by :func:`recorded_command`).
_COMMAND: list[str] | None = None


@contextlib.contextmanager
def recorded_command(argv: list[str]) -> Iterator[None]:
    """Record ``argv`` as the command line of the sessions started inside the block.

    For runs started from another program (a sweep's Ray worker, whose own
    ``sys.argv`` says nothing of the run): the equivalent ``python -m occmatch_train
    ...`` command.

    Parameters
    ----------
    argv : list of str
    """
    global _COMMAND
    before, _COMMAND = _COMMAND, list(argv)
    try:
        yield
    finally:
        _COMMAND = before


def session_entry(start_iteration: int) -> dict:
    """The provenance of the session starting now.

    Parameters
    ----------
    start_iteration : int
        The iteration the session starts from (0 for a new run).

    Returns
    -------
    dict
        ``started`` (UTC, ISO 8601), ``start_iteration``, ``argv`` (the command line,
        the program as ``python -m occmatch_train`` when run as a module),
        ``git_commit``, ``git_dirty`` (:func:`code_revision` of the packages and
        ``pyproject.toml``) and ``versions`` (Python and the main libraries, None for
        one not installed).
    """
    commit, dirty = code_revision(paths=_code_paths())
    argv = list(_COMMAND) if _COMMAND is not None else list(sys.argv)
    if argv and argv[0].endswith("__main__.py"):
        argv[0] = "python -m occmatch_train"
    started = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
    return {
        "started": started.isoformat().replace("+00:00", "Z"),
        "start_iteration": int(start_iteration),
        "argv": argv,
        "git_commit": commit,
        "git_dirty": dirty,
        "versions": _versions(),
    }


def record_session(run_dir: str | Path, start_iteration: int) -> dict:
    """Append this session's entry to ``run_dir/provenance.json`` (atomically).

    An unreadable existing file is kept aside as ``provenance.json.unreadable`` and a
    new one started, so that a damaged file never stops a run.

    Parameters
    ----------
    run_dir : path-like
    start_iteration : int

    Returns
    -------
    dict
        The appended entry (:func:`session_entry`).
    """
    path = Path(run_dir) / PROVENANCE_FILE
    sessions: list = []
    if path.exists():
        try:
            sessions = json.loads(path.read_text())["sessions"]
            if not isinstance(sessions, list):
                raise TypeError
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
            path.replace(path.with_name(PROVENANCE_FILE + ".unreadable"))
            sessions = []
    entry = session_entry(start_iteration)
    sessions.append(entry)
    atomic_write_bytes(path, (json.dumps({"sessions": sessions}, indent=1) + "\n").encode())
    return entry
