"""What a sweep trial costs: a short probe of each method, scaled to the trial's budget.

For each environment and method (``sil``, ``sil-fixed``, ``gail``, ``airl``) this trains
``--probe-iterations`` iterations of ``--probe-steps`` environment steps with the
method's command at ``--preset`` (one thread, in a temporary run directory, from 8
generated demonstrations of the bundled expert), reads the logged seconds of the last
iteration (the first also pays torch's warm-up) and scales them to the preset's budget:

    trial seconds = trial steps x (probe iteration seconds / probe iteration steps)
                    + the final evaluation's steps x (probe collection seconds per step)

where trial steps = iterations x (steps per iteration + 500 per environment: a trained
policy's iteration finishes its episodes in flight), capped by the preset's
max_env_steps, and the final evaluation is counted at 1000 steps an episode.
Collection, the TRPO update and the SIL and adversarial reward steps all grow about
linearly with the steps of an iteration, so the scaling is close; an untrained probe
policy has short episodes, which makes the probe's reward step dearer than a trained
policy's.
The printed table gives the probe's seconds per iteration, the scaled trial hours, and
the CPU-hours of each of the paper's tables at ``--seeds`` seeds (Table 1 and Table 2
share their trials: 4 methods x 5 trajectory counts; Table 4: 3 trajectory counts of SIL
with the fixed cost). Run it on the machine the sweep will use, as loaded as it will be.

    python benchmarks/bench_trial_cost.py --preset paper --envs Hopper-v5 Walker2d-v5
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from occmatch_train.cli import COMMANDS, make_config
from occmatch_train.config import bundled_data_dir

#: method -> (command, extra options)
METHODS = {
    "sil": ("sil", []),
    "sil-fixed": ("sil", ["--cost", "fixed"]),
    "gail": ("gail", []),
    "airl": ("airl", []),
}
#: The paper's trajectory counts per table row (Humanoid: 8, 16, 32).
TABLE_TRAJECTORIES = {"comparison": 5, "ablation": 3}


def _cli(*args: str, env: dict) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "occmatch_train", *args], env=env, capture_output=True, text=True
    )
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args[:3])} failed:\n{done.stdout}\n{done.stderr}")


def _rows(run_dir: Path) -> list[dict]:
    with open(run_dir / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def probe(env_id: str, method: str, preset: str, steps: int, iterations: int, demos: Path,
          work: Path, env: dict) -> dict:  # fmt: skip
    """Train a probe and return its last iteration's logged seconds and the budget."""
    command, extra = METHODS[method]
    run_dir = work / f"{method}-{env_id}"
    _cli(
        command, "--preset", preset, "--env", env_id, "--demos", str(demos),
        "--trajectories", "4", "--iterations", str(iterations),
        "--steps-per-iteration", str(steps), "--final-eval-episodes", "0",
        "--run-dir", str(run_dir), "--no-progress", *extra, env=env,
    )  # fmt: skip
    rows = _rows(run_dir)
    last, before = rows[-1], rows[-2]
    steps_done = int(last["env_steps"]) - int(before["env_steps"])
    cfg = make_config(COMMANDS[command].config_cls, preset, env_id=env_id, demos=str(demos))
    iterations = cfg.iterations if cfg.iterations is not None else (
        350 if env_id.startswith("Humanoid") else 250
    )  # fmt: skip
    # whole episodes: a trained policy's iteration ends its episodes in flight, about
    # half an episode (1000 steps) per environment past the step budget
    trial_steps = iterations * (cfg.steps_per_iteration + cfg.num_envs * 500)
    if cfg.max_env_steps is not None:
        trial_steps = min(trial_steps, cfg.max_env_steps)
    per_step = float(last["time_iteration_s"]) / steps_done
    collect_per_step = float(last["time_collect_s"]) / steps_done
    final_eval = collect_per_step * cfg.final_eval_episodes * 1000
    return {
        "probe_s": float(last["time_iteration_s"]),
        "per_step_us": per_step * 1e6,
        "steps": trial_steps,
        "trial_h": (trial_steps * per_step + final_eval) / 3600,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper", choices=["paper", "small"])
    parser.add_argument("--envs", nargs="+", default=["Hopper-v5"])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--probe-steps", type=int, default=10_000)
    parser.add_argument("--probe-iterations", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}  # fmt: skip
    print(
        f"preset {args.preset}; probes of {args.probe_iterations} iterations of "
        f"{args.probe_steps} steps, one thread; {args.seeds} seeds per table cell"
    )
    print(
        f"{'environment':<16}{'method':<11}{'probe s/it':>11}{'us/step':>9}"
        f"{'trial steps':>13}{'trial h':>9}"
    )
    totals = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for env_id in args.envs:
            if not (bundled_data_dir(env_id) / "policy.pt").exists():
                print(f"{env_id:<16}(no bundled expert: skipped)")
                continue
            demos = work / f"{env_id}.npz"
            _cli("demos", "--env", env_id, "--episodes", "8", "--seed", "1",
                 "--output", str(demos), env=env)  # fmt: skip
            for method in args.methods:
                r = probe(env_id, method, args.preset, args.probe_steps,
                          args.probe_iterations, demos, work, env)  # fmt: skip
                totals[env_id, method] = r["trial_h"]
                print(
                    f"{env_id:<16}{method:<11}{r['probe_s']:>11.2f}{r['per_step_us']:>9.0f}"
                    f"{r['steps']:>13,}{r['trial_h']:>9.2f}",
                    flush=True,
                )
    print()
    print("CPU-hours per table (BC trials, minutes each, not counted):")
    for env_id in args.envs:
        comparison = [totals.get((env_id, m)) for m in ("sil", "gail", "airl")]
        if all(c is not None for c in comparison):
            rows = 3 if env_id.startswith("Humanoid") else TABLE_TRAJECTORIES["comparison"]
            hours = sum(comparison) * rows * args.seeds
            print(f"  {env_id}: Tables 1 and 2 (SIL, GAIL, AIRL x {rows} x {args.seeds}) "
                  f"{hours:.0f}")  # fmt: skip
        if (env_id, "sil-fixed") in totals:
            rows = TABLE_TRAJECTORIES["ablation"]
            hours = totals[env_id, "sil-fixed"] * rows * args.seeds
            print(f"  {env_id}: Table 4 (SIL fixed cost x {rows} x {args.seeds}) {hours:.0f}")


if __name__ == "__main__":
    main()
