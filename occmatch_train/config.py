"""Every command's settings as a dataclass, importable without torch.

Each field is declared with :func:`option`, whose help text becomes the field's
``--option`` in the command line (:mod:`occmatch_train.cli`), so ``--help`` is the
documentation. This module imports neither torch nor gymnasium: ``python -m
occmatch_train COMMAND --help`` reads it and nothing else.

The trainers share :class:`TRPOConfig` (the policy optimiser) and :class:`TrainConfig`
(environment, seed, budget, run directory), so an algorithm's config lists only what
is its own. A class attribute ``PRESETS`` (name -> field overrides) gives named budgets
(``--preset``); ``RUN_CONTROL`` names the fields that may change when a run is resumed
because they do not change its training state.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

__all__ = [
    "AIRLConfig",
    "AdversarialConfig",
    "BCConfig",
    "DemosConfig",
    "DiagnosticsConfig",
    "EvaluateConfig",
    "ExpertConfig",
    "ExpertDataConfig",
    "ExportExpertConfig",
    "GAILConfig",
    "ImitationConfig",
    "PlotConfig",
    "ReportConfig",
    "RolloutConfig",
    "RunConfig",
    "SILConfig",
    "SummarizeConfig",
    "SweepConfig",
    "TRPOConfig",
    "TrainConfig",
    "VideoConfig",
    "bundled_env_ids",
    "config_values",
    "needs_sb3",
    "option",
    "suggest_env_id",
]

#: What a run with ``tensorboard`` says when the tensorboard package is missing.
TENSORBOARD_MISSING = (
    "--tensorboard needs the tensorboard package (not installed): "
    "pip install 'occmatch[tensorboard]'"
)

#: What ``evaluate --policy`` and ``rollout`` say about an SB3 file without stable_baselines3.
SB3_MISSING = (
    "a Stable-Baselines3 --policy needs the stable_baselines3 package (not installed): "
    'pip install -e ".[sb3]" in a checkout of the repository, or pip install '
    "'occmatch[sb3]' from a package index"
)


def needs_sb3(config: Any) -> bool:
    """Whether a config names a Stable-Baselines3 policy (``--policy FILE.zip``, or
    ``--policy-kind sb3``).

    Returns
    -------
    bool
        False for configs without a ``policy`` field and for other policies.
    """
    policy = getattr(config, "policy", None)
    kind = getattr(config, "policy_kind", "auto")
    return bool(policy) and (kind == "sb3" or (kind == "auto" and policy.endswith(".zip")))


def config_values(config: Any, names: Iterable[str]) -> dict[str, Any]:
    """Fields of a config, to pass on as the keyword arguments of the same names.

    Parameters
    ----------
    config : dataclass instance
    names : iterable of str
        Field names of ``config``.

    Returns
    -------
    dict
        name -> ``getattr(config, name)``, in the order of ``names``.
    """
    return {name: getattr(config, name) for name in names}


#: Where the bundled experts and demonstrations live (``data/<env_id lower-case>``).
DATA_DIR = Path(__file__).resolve().parent / "data"


def option(
    help: str,
    default: Any = dataclasses.MISSING,
    *,
    aliases: tuple[str, ...] = (),
    choices: tuple[str, ...] | None = None,
    positional: bool = False,
) -> Any:
    """A config field documented for the command line.

    Parameters
    ----------
    help : str
        One sentence; the CLI appends ``(default: ...)`` unless the text already says
        what the default means.
    default : object
        The field's default.
    aliases : tuple of str
        Extra option strings (``("--env",)``).
    choices : tuple of str, optional
        The valid values of a string field; the CLI lists them on a wrong value.
    positional : bool
        Also accept the value as an optional positional argument (``evaluate RUN_DIR``).

    Returns
    -------
    dataclasses.Field
    """
    meta = {"help": help, "aliases": aliases, "choices": choices, "positional": positional}
    return field(default=default, metadata=meta)


def _fail_if_invalid(kind: str, config: Any, checks: dict[str, bool]) -> None:
    for name, ok in checks.items():
        if not ok:
            raise ValueError(f"invalid {kind} setting {name}={getattr(config, name)!r}")


def _choice_checks(config: Any, cls: type | None = None) -> dict[str, bool]:
    """Whether each field with ``choices`` (of ``cls`` only, if given) holds one of them."""
    fields = dataclasses.fields(cls or config)
    return {
        f.name: getattr(config, f.name) in f.metadata["choices"]
        for f in fields
        if f.metadata.get("choices")
    }


def bundled_data_dir(env_id: str) -> Path:
    """The directory of the bundled expert of ``env_id``.

    Returns
    -------
    pathlib.Path
        ``occmatch_train/data/<env_id lower-case>`` (it may not exist).
    """
    return DATA_DIR / env_id.lower()


def bundled_env_ids() -> tuple[str, ...]:
    """The environment ids that come with a bundled expert, as Gymnasium spells them.

    Returns
    -------
    tuple of str
        The ``env_id`` of each ``occmatch_train/data/*/expert.json``, sorted (for example
        ``("Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Humanoid-v5", "Walker2d-v5")``).
    """
    ids = []
    for path in sorted(DATA_DIR.glob("*/expert.json")):
        try:
            ids.append(str(json.loads(path.read_text())["env_id"]))
        except (OSError, ValueError, KeyError, TypeError):
            continue  # an unreadable record names no environment
    return tuple(sorted(ids))


_VERSION = re.compile(r"-v\d+$")


def suggest_env_id(env_id: str, candidates: Iterable[str] | None = None) -> str | None:
    """The id that a mistyped, mis-cased or version-less ``env_id`` most likely means.

    Parameters
    ----------
    env_id : str
        The id as given, such as ``"HalfCheetah"``, ``"hopper-v5"`` or ``"Walker-v5"``.
    candidates : iterable of str, optional
        The ids to choose from; default :func:`bundled_env_ids`.

    Returns
    -------
    str or None
        A candidate other than ``env_id`` itself: the one equal to it but for case; else,
        among the candidates of the same name but for case and version, the highest
        version (``"HalfCheetah"`` and ``"HalfCheetah-v4"`` give ``"HalfCheetah-v5"``);
        else the closest by :func:`difflib.get_close_matches` (case ignored, cutoff 0.6).
        None when ``env_id`` is a candidate or nothing is close.

    Examples
    --------
    >>> suggest_env_id("HalfCheetah", ["Hopper-v5", "HalfCheetah-v5"])
    'HalfCheetah-v5'
    >>> suggest_env_id("Walker-v5", ["Hopper-v5", "Walker2d-v5"])
    'Walker2d-v5'
    >>> suggest_env_id("Hopper-v5", ["Hopper-v5"]) is None
    True
    """
    ids = sorted({str(c) for c in (bundled_env_ids() if candidates is None else candidates)})
    if env_id in ids:
        return None
    key = env_id.strip().lower()
    by_lower = {c.lower(): c for c in ids}
    if key in by_lower:
        return by_lower[key]

    def version(c: str) -> int:
        match = _VERSION.search(c)
        return int(match.group()[2:]) if match else -1

    name = _VERSION.sub("", key)
    same_name = [c for c in ids if _VERSION.sub("", c.lower()) == name]
    if same_name:
        return max(same_name, key=version)
    close = difflib.get_close_matches(key, list(by_lower), n=1, cutoff=0.6)
    return by_lower[close[0]] if close else None


#: The help of every command's ``num_envs``.
_NUM_ENVS_HELP = "Environments stepped in process per policy call."


@dataclass
class TRPOConfig:
    """TRPO settings; defaults follow the SIL reference (imitation, max KL 0.1)."""

    gamma: float = option("Discount factor for GAE and value targets.", 0.99)
    lam: float = option("GAE lambda.", 0.97)
    max_kl: float = option("Trust-region bound on the mean KL(old || new).", 0.1)
    damping: float = option("Damping added to the Fisher-vector product.", 0.1)
    cg_iters: int = option("Conjugate-gradient iterations.", 10)
    cg_residual_tol: float = option("Stop CG when the squared residual is below.", 1e-10)
    backtracks: int = option("Maximum line-search halvings of the step.", 10)
    backtrack_ratio: float = option("Step shrink factor per line-search step.", 0.5)
    normalize_advantages: bool = option("Normalise advantages per batch.", True)
    fvp_subsample: int = option(
        "Use every k-th sample for the Fisher-vector product (1 = all samples).", 1
    )
    vf_method: str = option("Value-function fit.", "lbfgs", choices=("lbfgs", "adam"))
    vf_iters: int = option("L-BFGS iterations of the value fit.", 25)
    vf_l2: float = option("L2 penalty on value parameters (L-BFGS fit).", 1e-3)
    vf_lr: float = option("Adam learning rate of the value fit.", 1e-3)
    vf_epochs: int = option("Adam epochs over the batch per value fit.", 5)
    vf_minibatch: int = option("Adam minibatch size of the value fit.", 256)

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        checks = {
            "gamma": 0 <= self.gamma <= 1,
            "lam": 0 <= self.lam <= 1,
            "max_kl": self.max_kl > 0,
            "damping": self.damping >= 0,
            "cg_iters": self.cg_iters >= 1,
            "cg_residual_tol": self.cg_residual_tol >= 0,
            "backtracks": self.backtracks >= 1,
            "backtrack_ratio": 0 < self.backtrack_ratio < 1,
            "fvp_subsample": self.fvp_subsample >= 1,
            "vf_iters": self.vf_iters >= 1,
            "vf_l2": self.vf_l2 >= 0,
            "vf_lr": self.vf_lr > 0,
            "vf_epochs": self.vf_epochs >= 1,
            "vf_minibatch": self.vf_minibatch >= 1,
        }
        _fail_if_invalid("TRPO", self, {**checks, **_choice_checks(self, TRPOConfig)})

    def trpo(self) -> TRPOConfig:
        """The TRPO part of this config.

        Returns
        -------
        TRPOConfig
        """
        names = [f.name for f in dataclasses.fields(TRPOConfig)]
        return TRPOConfig(**{n: getattr(self, n) for n in names})


@dataclass
class RunConfig:
    """What every trainer has: environment, seed, iteration count, run directory."""

    env_id: str = option("Gymnasium environment id (alias --env).", "Hopper-v5", aliases=("--env",))
    seed: int = option("Seed for initialisation, action noise, resets and pairing.", 0)
    num_envs: int = option(_NUM_ENVS_HELP, 8)
    iterations: int | None = option("Number of training iterations.", 20)
    run_dir: str | None = option(
        "Run directory (default: runs/<command>/<name>, with -2, -3, ... appended when "
        "that run exists and --resume is not given).",
        None,
    )
    resume: bool = option("Continue the run in run_dir from its checkpoint.", False)
    restart: bool = option("Discard run_dir's checkpoint and logs and start the run over.", False)
    threads: int = option(
        "CPU threads of torch and of numpy's BLAS (1 is fastest for stepping).", 1
    )
    progress: bool = option("Show a progress bar and one line per iteration.", True)
    tensorboard: bool = option(
        "Also write every progress column as a TensorBoard scalar per iteration, to "
        "RUN_DIR/tensorboard/ (needs the tensorboard extra).",
        False,
    )

    #: The command, and the ``runs/<COMMAND>`` directory of default run directories.
    COMMAND: ClassVar[str] = "train"
    #: Fields that may differ when resuming (they do not change the training state).
    RUN_CONTROL: ClassVar[tuple[str, ...]] = (
        "iterations",
        "max_env_steps",
        "run_dir",
        "resume",
        "restart",
        "progress",
        "threads",
        "tensorboard",
    )

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        if self.restart and self.resume:
            raise ValueError("give --resume or --restart, not both")
        _fail_if_invalid(
            self.COMMAND,
            self,
            {
                "seed": self.seed >= 0,
                "num_envs": self.num_envs >= 1,
                "iterations": self.iterations is None or self.iterations >= 0,
                "threads": self.threads >= 1,
            },
        )

    def run_name(self) -> str:
        """The default run directory's name.

        Returns
        -------
        str
            ``<env_id>-seed<seed>``; algorithms add their distinguishing settings.
        """
        return f"{self.env_id}-seed{self.seed}"

    def n_iterations(self) -> int:
        """The number of iterations to run.

        Returns
        -------
        int
            ``iterations``; None means the paper's count (350 for Humanoid, else 250).
        """
        if self.iterations is not None:
            return int(self.iterations)
        return 350 if self.env_id.lower().startswith("humanoid") else 250

    def default_run_dir(self) -> Path:
        """The run directory when ``run_dir`` is not given, before any ``-2`` suffix.

        Returns
        -------
        pathlib.Path
            ``runs/<COMMAND>/<run_name()>``.
        """
        return Path("runs") / self.COMMAND / self.run_name()


@dataclass
class TrainConfig(TRPOConfig, RunConfig):
    """What every TRPO-trained algorithm has: a run, a TRPO policy and a step budget."""

    steps_per_iteration: int = option(
        "Minimum environment steps per iteration (whole episodes are finished).", 5000
    )
    max_env_steps: int | None = option(
        "Total environment-step budget: no iteration starts whose batch (estimated by the "
        "previous batch's size) would take env_steps past it (None = no budget).",
        None,
    )
    hidden_sizes: tuple[int, ...] = option(
        "Hidden layer sizes of the policy and value MLPs.", (128, 128)
    )

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        TRPOConfig.validate(self)
        RunConfig.validate(self)
        _fail_if_invalid(
            self.COMMAND,
            self,
            {
                "steps_per_iteration": self.steps_per_iteration >= 1,
                "max_env_steps": self.max_env_steps is None or self.max_env_steps >= 1,
                "hidden_sizes": len(self.hidden_sizes) >= 1 and min(self.hidden_sizes) >= 1,
            },
        )


@dataclass
class ExpertConfig(TrainConfig):
    """Train a TRPO expert on the environment reward (writes a run directory)."""

    gamma: float = option("Discount factor for GAE and value targets.", 0.995)
    max_kl: float = option("Trust-region bound on the mean KL(old || new).", 0.02)
    fvp_subsample: int = option(
        "Use every k-th sample for the Fisher-vector product (1 = all samples).", 5
    )
    iterations: int | None = option("Number of TRPO iterations.", 50)
    steps_per_iteration: int = option(
        "Minimum environment steps per iteration (whole episodes are finished).", 10000
    )
    obs_clip: float = option("Clip normalised observations to +-obs_clip.", 5.0)
    snapshot_every: int = option("Keep an expert snapshot every k iterations (0 = off).", 10)
    eval_episodes: int = option("Deterministic evaluation episodes after training (0 = skip).", 10)

    COMMAND: ClassVar[str] = "expert"
    PRESETS: ClassVar[dict[str, dict]] = {
        "small": {"iterations": 400, "steps_per_iteration": 20000, "max_kl": 0.03},
        "paper": {
            "iterations": 500,
            "steps_per_iteration": 50000,
            "gamma": 0.995,
            "lam": 0.97,
            "max_kl": 0.1,
            "fvp_subsample": 1,
        },
    }
    RUN_CONTROL: ClassVar[tuple[str, ...]] = (
        *TrainConfig.RUN_CONTROL,
        "eval_episodes",
        "snapshot_every",
    )

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        super().validate()
        _fail_if_invalid(
            "expert",
            self,
            {
                "obs_clip": self.obs_clip > 0,
                "snapshot_every": self.snapshot_every >= 0,
                "eval_episodes": self.eval_episodes >= 0,
            },
        )


@dataclass
class ExpertDataConfig(RunConfig):
    """What every imitation learner has: demonstrations, the expert set, a final test."""

    seed: int = option("Seed for initialisation, action noise, resets, pairing and subsampling.", 0)
    demos: str | None = option("Demonstrations file (default: the bundled demos of env_id).", None)
    trajectories: int = option(
        "Number of expert demonstrations trained on, a seeded draw from the file's training "
        "pool (its first half; the rest is held out for evaluation).",
        4,
    )
    subsample_every: int = option(
        "Expert data of every method (SIL's points, BC's pairs, the discriminators' "
        "transitions): every k-th step of each demonstration from a seeded random offset "
        "(the paper's 20; 1 = the full trajectories).",
        20,
    )
    final_eval_episodes: int = option(
        "Deterministic test episodes scored by the paper's protocol when training ends "
        "(evaluation.json and a summary beside the expert; 0 = skip).",
        10,
    )

    RUN_CONTROL: ClassVar[tuple[str, ...]] = (*RunConfig.RUN_CONTROL, "final_eval_episodes")

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        RunConfig.validate(self)
        _fail_if_invalid(
            self.COMMAND,
            self,
            {
                "trajectories": self.trajectories >= 1,
                "subsample_every": self.subsample_every >= 1,
                "final_eval_episodes": self.final_eval_episodes >= 0,
                **_choice_checks(self),
            },
        )

    def demos_path(self) -> Path:
        """The demonstrations file.

        Returns
        -------
        pathlib.Path
            ``demos``, or the bundled ``demos.npz`` of ``env_id``.

        Raises
        ------
        FileNotFoundError
            When ``demos`` is not given and ``env_id`` has no bundled demonstrations
            (the experts of some environments come without them, to keep the package
            small); the message gives the ``demos`` command that generates them, and
            for a mistyped or version-less id the bundled id it likely means
            (:func:`suggest_env_id`).
        """
        if self.demos:
            return Path(self.demos)
        path = bundled_data_dir(self.env_id) / "demos.npz"
        if not path.exists():
            meant = suggest_env_id(self.env_id)
            env_id = meant or self.env_id
            generate = (
                "generate them with 'python -m occmatch_train demos "
                f"--env {env_id} --episodes 32 --output runs/demos/{env_id}.npz' "
                "and pass that file as demos"
            )
            if not (bundled_data_dir(env_id) / "policy.pt").exists():
                hint = (
                    ": pass a demonstrations file as demos (the demos command writes one "
                    "from an expert)"
                )
            elif not meant:
                hint = f" (its expert is bundled without them): {generate}"
            elif (bundled_data_dir(meant) / "demos.npz").exists():
                hint = f": did you mean {meant!r}? (its demonstrations are bundled)"
            else:
                hint = f": did you mean {meant!r}? Its expert is bundled without them: {generate}"
            raise FileNotFoundError(f"no bundled demonstrations for env_id {self.env_id!r}{hint}")
        return path

    def run_name(self) -> str:
        """The default run directory's name.

        Returns
        -------
        str
            ``<env_id>-traj<trajectories>-seed<seed>``.
        """
        return f"{self.env_id}-traj{self.trajectories}-seed{self.seed}"


@dataclass
class ImitationConfig(TrainConfig, ExpertDataConfig):
    """What every imitation learner trained by TRPO has: a TRPO run, demos, a BC start."""

    max_kl: float = option("Trust-region bound on the mean KL(old || new).", 0.03)
    fvp_subsample: int = option(
        "Use every k-th sample for the Fisher-vector product (1 = all samples).", 5
    )
    iterations: int | None = option(
        "Number of iterations (None: the paper's count, 350 for Humanoid, else 250).", 20
    )
    init_from_bc: bool = option(
        "Pretrain the policy by behavioural cloning (the bc command's defaults) before "
        "the first iteration, in the same run directory.",
        False,
    )
    init_policy: str | None = option(
        "Start from this policy instead of a fresh one: a run's policy.pt, an expert file "
        "or directory, of the same environment and hidden sizes, whose observation "
        "statistics are the demonstrations' (None = a fresh policy).",
        None,
    )
    snapshot_every: int = option(
        "Keep the policy every k iterations in RUN_DIR/snapshots/ (0 = off), to score the "
        "training path afterwards with evaluate.",
        0,
    )

    RUN_CONTROL: ClassVar[tuple[str, ...]] = (
        *TrainConfig.RUN_CONTROL,
        "final_eval_episodes",
        "snapshot_every",
    )

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        TrainConfig.validate(self)
        ExpertDataConfig.validate(self)
        if self.init_from_bc and self.init_policy:
            raise ValueError("give init_from_bc or init_policy, not both")
        _fail_if_invalid(self.COMMAND, self, {"snapshot_every": self.snapshot_every >= 0})

    run_name = ExpertDataConfig.run_name


#: The budgets of the imitation learners' presets (SIL's, the adversarial baselines'):
#: 3M steps (``small``), or the paper's budget and TRPO settings (``paper``); each preset
#: ends with its final test.
_SMALL_BUDGET = {
    "iterations": 300,
    "steps_per_iteration": 10000,
    "max_env_steps": 3_000_000,
    "max_kl": 0.03,
}
_PAPER_BUDGET = {
    "iterations": None,
    "steps_per_iteration": 50000,
    "max_kl": 0.1,
    "fvp_subsample": 1,
}
_FINAL_TEST = {"final_eval_episodes": 50}


@dataclass
class SILConfig(ImitationConfig):
    """Sinkhorn Imitation Learning from demonstrations (writes a run directory)."""

    cost: str = option(
        "Transport cost: 'learned' (adversarial critic, SIL) or 'fixed' (cosine on "
        "[normalised state, action], the ablation).",
        "learned",
        choices=("learned", "fixed"),
    )
    critic_hidden: tuple[int, ...] = option("Hidden layer sizes of the critic MLP.", (128, 128))
    critic_features: int = option("Critic output (feature) dimension k.", 30)
    critic_lr: float = option(
        "Adam learning rate of the critic (0: the critic stays at its initialisation; "
        "the paper's: 5e-4).",
        1e-4,
    )
    reg: float = option("Entropic regularisation of the Sinkhorn solves.", 0.01)
    reward_clip: float = option(
        "Clip rewards, after division by their running std, to +-reward_clip.", 10.0
    )
    reward_scale: str = option(
        "'running': divide the rewards by their running std and clip them (the paper's); "
        "'fixed': multiply them by horizon/2, unclipped, so that a step of the horizon and "
        "absorbing forms earns 2 - T c_i in [0, 2] (c_i its transported cost).",
        "fixed",
        choices=("running", "fixed"),
    )
    reward_form: str = option(
        "'paper': r_i = 2 (2/L - c_i), every episode's undiscounted return 4 - 2W whatever "
        "its length L; 'horizon': the same multiplied by L / horizon, so surviving pays; "
        "'absorbing': a terminated episode is solved as a horizon-T occupancy, its "
        "remaining (T - L)/T at an absorbing point of cost 2, r_i = 2 (2/T - c_i), so its "
        "return is 4 - 2 W_T (the termination-aware distance).",
        "absorbing",
        choices=("paper", "horizon", "absorbing"),
    )
    horizon: int = option(
        "The T of reward_form 'horizon' and 'absorbing' and of reward_scale 'fixed' "
        "(Gymnasium MuJoCo: 1000).",
        1000,
    )
    expert_pairing: str = option(
        "'random': each learner episode is solved against one expert trajectory drawn for "
        "it (the paper's); 'pooled': against the points of all expert trajectories at "
        "once, so a sample's reward does not depend on the trajectory its episode drew.",
        "random",
        choices=("random", "pooled"),
    )
    reward_cost: str = option(
        "The per-sample cost of the rewards: 'transported', the cost the plan moves from "
        "the sample (the paper's); 'potential', its weight times its dual potential (the "
        "first variation of the distance in the sample's mass), shifted so that an "
        "episode's costs sum to its distance as the transported ones do.",
        "potential",
        choices=("transported", "potential"),
    )
    plot_every: int = option("Redraw sinkhorn.png every k iterations (0 = only at the end).", 10)
    # The defaults are the main job's budget: the small preset's settings for 120
    # iterations of 10,000 steps (about 1.5M steps; docs/sil.md, "The main job").
    iterations: int | None = option("Number of training iterations.", 120)
    steps_per_iteration: int = option(
        "Minimum environment steps per iteration (whole episodes are finished).", 10000
    )

    COMMAND: ClassVar[str] = "sil"
    PRESETS: ClassVar[dict[str, dict]] = {
        # 3M steps in 300 TRPO steps of 10,000: on Hopper-v5 this learns much faster
        # than 150 steps of 20,000, and a critic slower than the paper's 5e-4 keeps the
        # policy on the expert's gait once it has found it: 1e-4 was chosen against 2e-4
        # and 5e-4 on tuning seeds 0 and 1 by the held-out metric (docs/results.md, "The
        # reward cost from scratch").
        "small": {**_SMALL_BUDGET, "critic_lr": 1e-4, **_FINAL_TEST},
        # The reference: its budget and TRPO settings, and its reward (the 1/L form,
        # divided by a running std and clipped).
        "paper": {
            **_PAPER_BUDGET,
            "reward_form": "paper",
            "reward_scale": "running",
            "reward_cost": "transported",
            "critic_lr": 5e-4,
            **_FINAL_TEST,
        },
    }
    RUN_CONTROL: ClassVar[tuple[str, ...]] = (*ImitationConfig.RUN_CONTROL, "plot_every")

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        super().validate()
        _fail_if_invalid(
            "SIL",
            self,
            {
                "critic_hidden": len(self.critic_hidden) >= 1 and min(self.critic_hidden) >= 1,
                "critic_features": self.critic_features >= 1,
                "critic_lr": self.critic_lr >= 0,
                "reg": self.reg > 0,
                "reward_clip": self.reward_clip > 0,
                "horizon": self.horizon >= 1,
                "plot_every": self.plot_every >= 0,
            },
        )

    def run_name(self) -> str:
        """The default run directory's name.

        Returns
        -------
        str
            ``<env_id>-<cost>-traj<trajectories>-seed<seed>``.
        """
        return f"{self.env_id}-{self.cost}-traj{self.trajectories}-seed{self.seed}"


@dataclass
class AdversarialConfig(ImitationConfig):
    """What GAIL and AIRL share: a discriminator trained against the expert's pairs."""

    disc_hidden: tuple[int, ...] = option(
        "Hidden layer sizes of the discriminator MLP(s) (tanh).", (128, 128)
    )
    disc_lr: float = option("Adam learning rate of the discriminator.", 3e-4)
    disc_batch: int = option("Discriminator minibatch size (one pass per iteration).", 1024)
    reward_clip: float = option(
        "Clip rewards, after division by their running std, to +-reward_clip.", 10.0
    )

    PRESETS: ClassVar[dict[str, dict]] = {
        "small": {**_SMALL_BUDGET, **_FINAL_TEST},
        "paper": {**_PAPER_BUDGET, **_FINAL_TEST},
    }

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        super().validate()
        _fail_if_invalid(
            self.COMMAND,
            self,
            {
                "disc_hidden": len(self.disc_hidden) >= 1 and min(self.disc_hidden) >= 1,
                "disc_lr": self.disc_lr > 0,
                "disc_batch": self.disc_batch >= 1,
                "reward_clip": self.reward_clip > 0,
            },
        )


@dataclass
class GAILConfig(AdversarialConfig):
    """Generative Adversarial Imitation Learning (Ho and Ermon 2016) by TRPO."""

    COMMAND: ClassVar[str] = "gail"


@dataclass
class AIRLConfig(AdversarialConfig):
    """Adversarial Inverse Reinforcement Learning (Fu et al. 2018) by TRPO."""

    variant: str = option(
        "'airl': Fu et al.'s discriminator exp f / (exp f + pi), f = g(s, a) + gamma h(s') - "
        "h(s), reward f - log pi; 'reference': the SIL reference code's 'AIRL', a GAIL "
        "discriminator's logit log D - log(1 - D) clipped to +-10 plus a bonus of 11.",
        "airl",
        choices=("airl", "reference"),
    )
    absorbing: bool = option(
        "Lead terminations into a learned absorbing state (Kostrikov et al.'s DAC) instead "
        "of ending with h(s') = 0; without it the learner can profit from falling early.",
        True,
    )

    COMMAND: ClassVar[str] = "airl"


@dataclass
class BCConfig(ExpertDataConfig):
    """Behavioural cloning: Gaussian maximum likelihood on the expert's pairs."""

    iterations: int | None = option("Maximum training epochs (early stopping may end sooner).", 500)
    hidden_sizes: tuple[int, ...] = option("Hidden layer sizes of the policy MLP.", (128, 128))
    lr: float = option("Adam learning rate.", 1e-3)
    batch_size: int = option("Minibatch size.", 256)
    val_fraction: float = option(
        "Share of the expert pairs held out for early stopping (a seeded random split).", 0.2
    )
    patience: int = option(
        "Stop after this many epochs without a lower held-out loss (0 = never stop early).", 20
    )

    COMMAND: ClassVar[str] = "bc"
    PRESETS: ClassVar[dict[str, dict]] = {
        # The reference code's BC: Adam 1e-4, batch 1024, 100 epochs, no held-out split
        # (under-trained), on the subsampled pairs that every method trains on.
        "reference": {
            "iterations": 100,
            "lr": 1e-4,
            "batch_size": 1024,
            "val_fraction": 0.0,
            "patience": 0,
        },
    }
    RUN_CONTROL: ClassVar[tuple[str, ...]] = (*ExpertDataConfig.RUN_CONTROL, "patience")

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        super().validate()
        _fail_if_invalid(
            "bc",
            self,
            {
                "hidden_sizes": len(self.hidden_sizes) >= 1 and min(self.hidden_sizes) >= 1,
                "lr": self.lr > 0,
                "batch_size": self.batch_size >= 1,
                "val_fraction": 0 <= self.val_fraction < 1,
                "patience": self.patience >= 0 and (self.patience == 0 or self.val_fraction > 0),
            },
        )


@dataclass
class DemosConfig:
    """Roll out an expert with deterministic actions and write a demonstrations .npz."""

    env_id: str = option(
        "Gymnasium environment id (alias --env); must match the expert.",
        "Hopper-v5",
        aliases=("--env",),
    )
    expert: str | None = option(
        "Expert file, expert directory or training checkpoint (default: the bundled "
        "expert for env_id).",
        None,
    )
    episodes: int = option("Number of demonstration episodes.", 32)
    seed: int = option("Base seed of the episode resets.", 1)
    num_envs: int = option(_NUM_ENVS_HELP, 8)
    output: str | None = option("Output .npz path (default: runs/demos/<env_id>.npz).", None)
    deterministic: bool = option("Act with the policy mean (the reference's choice).", True)
    threads: int = option("CPU threads of torch and of numpy's BLAS.", 1)

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        _fail_if_invalid(
            "demos", self, {n: getattr(self, n) >= 1 for n in ("episodes", "num_envs", "threads")}
        )


@dataclass
class ExportExpertConfig:
    """Export a checkpoint's policy and statistics with its measured deterministic return."""

    checkpoint: str | None = option(
        "Training checkpoint, snapshot or expert file to export (required).", None
    )
    output: str | None = option("Output directory (required).", None)
    episodes: int = option("Deterministic evaluation episodes.", 50)
    seed: int = option("Base seed of the evaluation resets.", 12345)
    num_envs: int = option(_NUM_ENVS_HELP, 8)
    threads: int = option("CPU threads of torch and of numpy's BLAS.", 1)

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        if not self.checkpoint:
            raise ValueError("checkpoint is required (--checkpoint PATH)")
        if not self.output:
            raise ValueError("output is required (--output DIR)")
        _fail_if_invalid(
            "export-expert",
            self,
            {n: getattr(self, n) >= 1 for n in ("episodes", "num_envs", "threads")},
        )


#: The help of the options that name a policy of another library (``evaluate``, ``rollout``).
_POLICY_HELP = (
    "A policy of another library: a Stable-Baselines3 .zip, a TorchScript file (float32 "
    "observations (n, obs_dim) to actions (n, act_dim)) or module:function (numpy "
    "observations (n, obs_dim) to actions (n, act_dim)), acting on the raw observations of "
    "--env; an SB3 file holds pickled objects that loading runs, so give only files you "
    "trust."
)
_POLICY_ENV_HELP = "Gymnasium environment id of --policy, such as Hopper-v5 (alias --env)."
_POLICY_KIND_HELP = (
    "Kind of --policy: auto tells an SB3 .zip (its data and policy.pth) from a TorchScript "
    "file (its code), and takes a module:function that is not a file as a callable."
)
_VEC_NORMALIZE_HELP = (
    "Stable-Baselines3 VecNormalize statistics (VecNormalize.save) that normalise the SB3 "
    "--policy's observations: a pickle, read only when this option names it, and loading it "
    "runs code from the file, so give only a file you trust."
)
_POLICY_KINDS = ("auto", "sb3", "torchscript", "callable")
#: The help of the positional RUN_DIR of the commands that take it or ``--policy``.
_TARGET_HELP = (
    "Run directory, expert directory or expert/checkpoint file (required unless "
    "--policy; also accepted as the positional RUN_DIR)."
)


def _check_policy_source(cfg) -> None:
    """Raise ValueError unless ``cfg`` names exactly one policy source: a ``run_dir``, or a
    ``policy`` with its ``env_id`` (and ``env_id``, ``vec_normalize``, ``policy_kind``
    only with ``policy``). Shared by the commands that take either."""
    if cfg.policy:
        if cfg.run_dir:
            raise ValueError("give either RUN_DIR or --policy, not both")
        if not cfg.env_id:
            raise ValueError(
                "env_id is required with --policy: give the environment it acts in "
                "(--env Hopper-v5)"
            )
        return
    if not cfg.run_dir:
        raise ValueError(
            "run_dir is required: give a run directory (e.g. runs/sil/"
            "Hopper-v5-learned-traj4-seed0) or occmatch_train/data/hopper-v5, or "
            "--policy FILE --env ENV for a policy of another library"
        )
    for name in ("env_id", "vec_normalize"):
        if getattr(cfg, name):
            raise ValueError(
                f"{name} goes with --policy; a run directory knows its environment "
                "and observation statistics"
            )
    if cfg.policy_kind != "auto":
        raise ValueError("policy_kind goes with --policy")


@dataclass
class EvaluateConfig:
    """Evaluate a run, an expert or another library's policy: return and Sinkhorn metric."""

    run_dir: str | None = option(_TARGET_HELP, None, positional=True)
    policy: str | None = option(
        _POLICY_HELP + " Scored as runs are, against the held-out demonstrations of --env "
        "(default: none, RUN_DIR is scored).",
        None,
    )
    env_id: str | None = option(_POLICY_ENV_HELP, None, aliases=("--env",))
    policy_kind: str = option(_POLICY_KIND_HELP, "auto", choices=_POLICY_KINDS)
    vec_normalize: str | None = option(_VEC_NORMALIZE_HELP, None)
    episodes: int = option("Test episodes (deterministic actions).", 50)
    seed: int = option(
        "Seed of the test episodes' resets, the pairing and the learner-pool subset.", 12345
    )
    demos: str | None = option(
        "Demonstrations file (default: the run's, else the bundled demos of the environment).",
        None,
    )
    trajectories: int | None = option(
        "Score against the first N trajectories of the held-out pool (default: all of it).",
        None,
    )
    subsample_every: int | None = option(
        "Subsampling step of the expert trajectories scored against (default: 20, the "
        "paper's; in sample, the run's).",
        None,
    )
    subsample_seed: int | None = option(
        "Seed of the expert subsampling offsets (default: 0; in sample, the run's).", None
    )
    in_sample: bool = option(
        "Score against the trajectories the run trained on (its expert_set.npz), labelled "
        "in-sample, instead of the held-out pool that no run trains on.",
        False,
    )
    perturbed: bool = option(
        "Also score perturbed test episodes from the same initial states: actions sampled "
        "from the policy, and Gaussian action noise of 0.1 and 0.2 of the action "
        "half-range.",
        True,
    )
    reg: float = option("Entropic regularisation of the metric.", 0.01)
    pool_points: int = option(
        "Learner samples drawn from the pooled episodes for the exact Wasserstein "
        "distance (the pooled Sinkhorn distance and the MMD take them all).",
        2000,
    )
    bootstrap: int = option("Bootstrap resamples for the metric's interval (0 = off).", 1000)
    num_envs: int = option(_NUM_ENVS_HELP, 8)
    output: str | None = option(
        "JSON file to write (default: evaluation.json in the run directory, or next to "
        "the file evaluated; for --policy, STEM.evaluation.json next to its file, or "
        "MODULE.FUNCTION.evaluation.json in the working directory).",
        None,
    )
    replace: bool = option(
        "Overwrite an existing default evaluation.json (without it, a run's evaluation is "
        "kept and the new one goes beside it as evaluation-2.json, -3, ...).",
        False,
    )

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        _check_policy_source(self)
        if self.policy and self.in_sample:
            raise ValueError(
                "in_sample scores a run against the trajectories it trained on; a "
                "--policy is scored against the held-out demonstrations"
            )
        _fail_if_invalid(
            "evaluate",
            self,
            {
                "episodes": self.episodes >= 1,
                "seed": self.seed >= 0,
                "trajectories": self.trajectories is None or self.trajectories >= 1,
                "subsample_every": self.subsample_every is None or self.subsample_every >= 1,
                "subsample_seed": self.subsample_seed is None or self.subsample_seed >= 0,
                "in_sample": not (self.in_sample and self.trajectories is not None),
                "reg": self.reg > 0,
                "pool_points": self.pool_points >= 2,
                "bootstrap": self.bootstrap >= 0,
                "num_envs": self.num_envs >= 1,
                **_choice_checks(self),
            },
        )


@dataclass
class RolloutConfig:
    """Write another library's policy's test episodes (.npz) for python -m occmatch score."""

    policy: str | None = option(_POLICY_HELP + " (Required: no default.)", None)
    env_id: str | None = option(
        _POLICY_ENV_HELP + " (Required: no default.)", None, aliases=("--env",)
    )
    policy_kind: str = option(_POLICY_KIND_HELP, "auto", choices=_POLICY_KINDS)
    vec_normalize: str | None = option(_VEC_NORMALIZE_HELP, None)
    episodes: int = option("Test episodes to write (deterministic actions).", 50)
    seed: int = option(
        "Seed of the episodes' resets: with the same seed, the initial states of evaluate's "
        "test episodes.",
        12345,
    )
    num_envs: int = option(_NUM_ENVS_HELP, 8)
    output: str | None = option("The .npz file to write (required: no default).", None)

    def validate(self) -> None:
        """Raise ValueError naming the first missing or invalid field."""
        if not self.policy:
            raise ValueError(
                "policy is required: --policy FILE (an SB3 .zip, a TorchScript file or "
                "module:function)"
            )
        if not self.env_id:
            raise ValueError("env_id is required: the environment the policy acts in (--env)")
        if not self.output:
            raise ValueError("output is required: --output episodes.npz")
        if not self.output.endswith(".npz"):
            raise ValueError(f"output must be an .npz file, got {self.output!r}")
        _fail_if_invalid(
            "rollout",
            self,
            {
                "episodes": self.episodes >= 1,
                "seed": self.seed >= 0,
                "num_envs": self.num_envs >= 1,
                **_choice_checks(self),
            },
        )


@dataclass
class VideoConfig:
    """A GIF of a deterministic test episode of a run or a policy beside the bundled expert's."""

    run_dir: str | None = option(_TARGET_HELP, None, positional=True)
    policy: str | None = option(
        _POLICY_HELP + " Shown instead of RUN_DIR (default: none, RUN_DIR is shown).", None
    )
    env_id: str | None = option(_POLICY_ENV_HELP, None, aliases=("--env",))
    policy_kind: str = option(_POLICY_KIND_HELP, "auto", choices=_POLICY_KINDS)
    vec_normalize: str | None = option(_VEC_NORMALIZE_HELP, None)
    episode_steps: int = option(
        "The most environment steps shown, one frame per step (the video ends earlier "
        "when both episodes end).",
        300,
    )
    fps: int = option("Frames per second of the GIF (at most 50: GIF timing is in 1/100 s).", 30)
    width: int = option("Width of each panel, in pixels.", 320)
    height: int = option("Height of each panel, in pixels.", 240)
    seed: int = option(
        "Seed of the episode's reset: with the same seed, the initial state of evaluate's "
        "first test episode.",
        12345,
    )
    expert: bool = option(
        "Show the bundled expert of the environment beside the policy (without one "
        "bundled, or with --no-expert, the policy alone).",
        True,
    )
    output: str | None = option(
        "The .gif file to write, replacing one that exists (default: video.gif in the run "
        "directory; STEM.video.gif beside an expert or checkpoint file, or beside the "
        "--policy file; MODULE.FUNCTION.video.gif in the working directory for a "
        "module:function).",
        None,
    )

    def validate(self) -> None:
        """Raise ValueError naming the first missing or invalid field."""
        _check_policy_source(self)
        if self.output is not None and not self.output.lower().endswith(".gif"):
            raise ValueError(
                f"output must be a .gif file, got {self.output!r} (for an MP4, convert the "
                "GIF: ffmpeg -i video.gif video.mp4)"
            )
        _fail_if_invalid(
            "video",
            self,
            {
                "episode_steps": self.episode_steps >= 1,
                "fps": 1 <= self.fps <= 50,
                "width": 16 <= self.width <= 4096,
                "height": 16 <= self.height <= 4096,
                "seed": self.seed >= 0,
                **_choice_checks(self),
            },
        )


@dataclass
class SummarizeConfig:
    """Markdown tables of evaluated runs: one row per run (return, metric, budget,
    overhead), then one per method over its seeds (mean, interquartile mean, interval)."""

    runs: tuple[str, ...] = option(
        "Evaluated run directories, or directories holding them at any depth (the evaluated "
        "runs found below, sorted), e.g. runs/sil or docs/results/sil-hopper (required: no "
        "default).",
        (),
    )

    def validate(self) -> None:
        """Raise ValueError when no run is given."""
        if not self.runs:
            raise ValueError("runs is required: --runs DIR [DIR ...]")


@dataclass
class PlotConfig:
    """Plot training curves of runs: return (expert line) and, for SIL, Sinkhorn distance."""

    runs: tuple[str, ...] = option(
        "Run directories holding progress.csv, e.g. "
        "docs/results/sil-hopper/learned-traj4-seed0 (required: no default).",
        (),
    )
    output: str = option("PNG file to write.", "runs/training-curves.png")
    labels: tuple[str, ...] = option("Legend labels, one per run (default: directory names).", ())
    title: str | None = option("Figure title (default: the environments plotted).", None)

    def validate(self) -> None:
        """Raise ValueError when no run is given."""
        if not self.runs:
            raise ValueError("runs is required: --runs DIR [DIR ...]")


@dataclass
class DiagnosticsConfig(PlotConfig):
    """Plot every logged diagnostic of runs, one panel per quantity (see diagnostics.py)."""

    output: str = option("PNG file to write.", "runs/diagnostics.png")


@dataclass
class SweepConfig:
    """Run a grid of training trials from a sweep file, on Ray or one after another."""

    sweep: str | None = option(
        "Sweep file (TOML, docs/sweeps.md; required; also accepted as the positional SWEEP).",
        None,
        positional=True,
    )
    storage: str | None = option(
        "Sweep directory holding the trials' run directories, logs and failure records; on "
        "a cluster a path that every node sees (alias --output; default: beside the sweep "
        "file, named after it: sweeps/hopper.toml -> sweeps/hopper/).",
        None,
        aliases=("--output",),
    )
    address: str | None = option(
        "Ray cluster to run on: 'auto' (the cluster this machine belongs to) or "
        "'ray://HOST:PORT' (default: start a local Ray on this machine's cores).",
        None,
    )
    num_cpus: int | None = option(
        "CPUs of the local Ray, one trial per CPU (default: all of this machine's cores).",
        None,
    )
    local: bool = option("Run the trials one after another in this process, without Ray.", False)
    dry_run: bool = option("List the trials, their state and their commands; run nothing.", False)
    max_trials: int = option(
        "The most trials the sweep file's grid may have (all methods together), checked "
        "before any trial is built.",
        10_000,
    )
    progress: bool = option(
        "Show an overall progress bar (a line per finished trial is always printed).", True
    )

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        if not self.sweep:
            raise ValueError("sweep is required: python -m occmatch_train sweep SWEEP.toml")
        if self.local and self.address:
            raise ValueError("give --local or --address, not both")
        if self.num_cpus is not None and self.num_cpus < 1:
            raise ValueError(f"invalid sweep setting num_cpus={self.num_cpus!r}")
        if self.num_cpus is not None and (self.local or self.address):
            raise ValueError("num_cpus sizes the local Ray only: not with --local or --address")


@dataclass
class ReportConfig:
    """The paper's tables and figures from a sweep directory (evaluating what is not yet)."""

    sweep_dir: str | None = option(
        "Sweep directory (required; also accepted as the positional SWEEP_DIR).",
        None,
        positional=True,
    )
    output: str | None = option("Report directory (default: SWEEP_DIR/report).", None)
    evaluate: bool = option(
        "First evaluate every trial that finished training but has no current "
        "evaluation.json (the evaluate command, with the trial's final_eval_episodes).",
        True,
    )
    seed: int = option("Seed of the bootstrap intervals.", 0)

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        if not self.sweep_dir:
            raise ValueError("sweep_dir is required: python -m occmatch_train report SWEEP_DIR")
        if self.seed < 0:
            raise ValueError(f"invalid report setting seed={self.seed!r}")
