"""The end of a training command: the final evaluation beside the expert, the result.

Every trainer that writes an ``evaluation.json`` when it ends (SIL, GAIL, AIRL, BC) calls
:func:`final_evaluation`, and every training command prints its result with
:func:`print_result`.
"""

from __future__ import annotations

import json

__all__ = ["final_evaluation", "print_result"]


def final_evaluation(cfg, run_dir) -> tuple[dict, str]:
    """Evaluate a finished run by the paper's protocol and summarise it beside the expert.

    Returns
    -------
    summary : dict
    text : str
        See :func:`~occmatch_train.run_summary.run_summary`.
    """
    from ..evaluation import evaluate_run
    from ..run_state import read_rows
    from ..run_summary import run_summary

    ev = evaluate_run(run_dir, episodes=cfg.final_eval_episodes, num_envs=cfg.num_envs)
    return run_summary(cfg, ev, read_rows(run_dir))


def print_result(cfg, result: dict) -> int:
    """Print a training result as JSON, then its summary (with ``--progress``).

    Returns
    -------
    int
        0.
    """
    summary = result.pop("summary", None)
    print(json.dumps(result, indent=2))
    if summary and cfg.progress:
        print(summary)
    return 0
