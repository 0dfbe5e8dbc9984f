"""Start-up time of the training CLI beside an empty interpreter, in one run.

Each command is timed as a fresh process (``python -c pass`` first, as the floor), the
median of ``--repeat`` runs is printed with its ratio to the floor, and a separate
process checks that the command does not import torch (the target: ``--help`` under
0.5 s and torch-free).

    python benchmarks/bench_cli.py --repeat 7
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

COMMANDS = {
    "python -c pass": ["-c", "pass"],
    "occmatch_train --help": ["-m", "occmatch_train", "--help"],
    "occmatch_train sil --help": ["-m", "occmatch_train", "sil", "--help"],
    "occmatch_train evaluate --help": ["-m", "occmatch_train", "evaluate", "--help"],
}

_PROBE = """
import runpy, sys
sys.argv = {argv!r}
try:
    runpy.run_module("occmatch_train", run_name="__main__", alter_sys=True)
except SystemExit:
    pass
sys.stderr.write("TORCH_IMPORTED=%s\\n" % ("torch" in sys.modules))
"""


def wall(args: list[str]) -> float:
    """Seconds one fresh interpreter takes to run ``args``."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], check=True, capture_output=True)
    return time.perf_counter() - t0


def imports_torch(args: list[str]) -> bool | None:
    """Whether running the CLI with ``args`` imports torch (None for the floor)."""
    if args[:2] != ["-m", "occmatch_train"]:
        return None
    code = _PROBE.format(argv=["occmatch_train", *args[2:]])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return "TORCH_IMPORTED=True" in out.stderr


def main() -> None:
    """Print one line per command: median wall time, ratio to the floor, torch import."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="runs per command (median)")
    repeat = parser.parse_args().repeat
    floor = None
    print(f"{'command':34s} {'median s':>9s} {'x floor':>8s}  torch imported")
    for name, args in COMMANDS.items():
        wall(args)  # warm the file cache
        t = statistics.median(wall(args) for _ in range(repeat))
        floor = t if floor is None else floor
        torch = imports_torch(args)
        shown = "-" if torch is None else ("yes" if torch else "no")
        print(f"{name:34s} {t:9.3f} {t / floor:8.2f}  {shown}")


if __name__ == "__main__":
    main()
