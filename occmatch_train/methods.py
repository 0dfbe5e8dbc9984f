"""The training methods, each declared once in :data:`METHODS`, and what is derived from it.

A :class:`Method` is a training command: its name, its config dataclass, the function
that runs it, its ``--help`` line, its reward model where it has one and its label in
the reports. A :class:`Variant` is a method trained by another method's command with
some of its config values set (SIL with the fixed cost: ``sil`` with ``cost = "fixed"``).
Every part is named by a ``"module:attribute"`` string and imported only when it is
used, so reading the registry imports neither torch nor the algorithms: ``python -m
occmatch_train --help`` stays as fast as the config module it reads.

Generated from :data:`METHODS`:

- the training commands of :data:`occmatch_train.cli.COMMANDS`, in registry order;
- the methods a sweep file may name, and the config values each sets
  (:func:`sweep_methods`, :data:`occmatch_train.sweep.METHODS`);
- the reports' column labels (:func:`labels`, :data:`occmatch_train.sweep_report.METHOD_LABELS`);
- the method of a run directory (:func:`method_of`): from the ``command`` that its
  ``config.json`` records, or, for a run directory written before it recorded one, from
  the fields it holds.

Adding a method is one new module (its config dataclass and its ``main``) and one
:class:`Method` entry here; ``docs/training.md`` has a worked example.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any

__all__ = [
    "BY_NAME",
    "METHODS",
    "Method",
    "Variant",
    "labels",
    "load",
    "method_of",
    "sweep_methods",
]


def load(spec: str) -> Any:
    """Import the attribute that ``spec`` names.

    Parameters
    ----------
    spec : str
        ``"package.module:attribute"``.

    Returns
    -------
    object
        The attribute of the imported module.
    """
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


class Variant:
    """A method trained by another method's command with some of its config values set.

    Parameters
    ----------
    name : str
        The method's name in a sweep file, a trial name and a report.
    label : str
        Its column label in the reports.
    values : mapping, optional
        Config field -> the value that makes a run this variant.
    preset : str, optional
        The variant is also every value of this preset of its command (BC's
        ``reference``).
    sweep : bool, default True
        Whether a sweep file's ``grid.method`` may name it (False: a sweep trains it
        through its command's method and a config value).
    """

    # (plain classes, not dataclasses: every ``--help`` reads the registry, and making a
    # dataclass costs a millisecond of start-up)
    __slots__ = ("label", "name", "preset", "sweep", "values")

    def __init__(
        self,
        name: str,
        label: str,
        values: Mapping[str, Any] | None = None,
        *,
        preset: str | None = None,
        sweep: bool = True,
    ):
        self.name, self.label = name, label
        self.values = dict(values or {})
        self.preset, self.sweep = preset, sweep

    def __repr__(self) -> str:
        return f"Variant({self.name!r}, {self.label!r}, {self.values!r}, preset={self.preset!r})"


class Method:
    """A training method: one command of ``python -m occmatch_train`` that trains a run.

    Parameters
    ----------
    name : str
        The command (``python -m occmatch_train NAME``), the ``command`` that a run
        directory's ``config.json`` records, and the method's name in a sweep file and a
        report.
    config : str
        ``"module:Class"``: its config dataclass, which ``--help`` imports (so its module
        imports no torch at its top level).
    runner : str
        ``"module:function"``: ``function(config) -> int`` runs the command; imported only
        when it runs.
    help : str
        The command's line in ``--help``.
    label : str, optional
        Its column label in the reports; None for a method that is not compared with
        the others (the expert trainer), which no sweep trains either.
    reward : str, optional
        ``"module:Class"``: its reward model, where it has one (BC has none).
    values : mapping, optional
        Config field -> the value that makes a run of this command this method rather
        than one of its variants; a sweep sets them, and its file may not.
    variants : tuple of Variant
        The methods trained by this command with other values.
    """

    __slots__ = ("config", "help", "label", "name", "reward", "runner", "values", "variants")

    def __init__(
        self,
        name: str,
        config: str,
        runner: str,
        help: str,
        *,
        label: str | None = None,
        reward: str | None = None,
        values: Mapping[str, Any] | None = None,
        variants: tuple[Variant, ...] = (),
    ):
        self.name, self.config, self.runner, self.help = name, config, runner, help
        self.label, self.reward = label, reward
        self.values = dict(values or {})
        self.variants = tuple(variants)

    def __repr__(self) -> str:
        return f"Method({self.name!r}, {self.config!r}, {self.runner!r}, label={self.label!r})"

    @property
    def config_cls(self) -> type:
        """The config dataclass (imported on first use).

        Returns
        -------
        type
        """
        return load(self.config)

    def load(self) -> Callable:
        """Import and return the runner ``fn(config) -> int``.

        Returns
        -------
        callable
        """
        return load(self.runner)

    def reward_model(self) -> type | None:
        """Import and return the reward model's class.

        Returns
        -------
        type or None
            None for a method without a reward model.
        """
        return None if self.reward is None else load(self.reward)

    def variant_values(self, variant: Variant) -> dict:
        """The config values that make a run of this command ``variant``.

        Returns
        -------
        dict
            Config field -> value: the variant's preset's values (if it names one), then
            its own ``values``.
        """
        preset = self.config_cls.PRESETS[variant.preset] if variant.preset else {}
        return {**preset, **variant.values}


#: Every training method, in the order ``--help`` lists the commands and a sweep lists
#: its methods.
METHODS: tuple[Method, ...] = (
    Method(
        "sil",
        "occmatch_train.config:SILConfig",
        "occmatch_train.algos.sil:main",
        "Sinkhorn Imitation Learning from demonstrations.",
        label="SIL",
        reward="occmatch_train.rewards.sinkhorn:SinkhornReward",
        values={"cost": "learned"},
        variants=(Variant("sil-fixed", "SIL (fixed cost)", {"cost": "fixed"}),),
    ),
    Method(
        "bc",
        "occmatch_train.config:BCConfig",
        "occmatch_train.algos.bc:main",
        "Behavioural cloning on the demonstrations (held-out early stopping).",
        label="BC",
        # the reference code's BC: its preset's values (under-trained), on the same data
        variants=(Variant("bc-reference", "BC (reference)", preset="reference"),),
    ),
    Method(
        "gail",
        "occmatch_train.config:GAILConfig",
        "occmatch_train.algos.gail:main",
        "GAIL: discriminator reward and TRPO.",
        label="GAIL",
        reward="occmatch_train.rewards.adversarial:GAILReward",
    ),
    Method(
        "airl",
        "occmatch_train.config:AIRLConfig",
        "occmatch_train.algos.airl:main",
        "AIRL: f(s, a, s') - log pi reward and TRPO.",
        label="AIRL",
        reward="occmatch_train.rewards.adversarial:AIRLReward",
        # (a sweep trains the reference variant as airl with variant = "reference")
        variants=(
            Variant("airl-reference", "AIRL (reference)", {"variant": "reference"}, sweep=False),
        ),
    ),
    Method(
        "expert",
        "occmatch_train.config:ExpertConfig",
        "occmatch_train.algos.train_expert:main",
        "Train a TRPO expert on the true reward.",
        reward="occmatch_train.rewards.base:EnvironmentReward",
    ),
)

#: The methods by name.
BY_NAME: dict[str, Method] = {m.name: m for m in METHODS}


def sweep_methods() -> dict[str, tuple[str, dict]]:
    """The methods a sweep file may name, and what each sets.

    Returns
    -------
    dict
        Method name -> (its command, the config values that define it), in registry
        order, each compared method followed by its variants that a sweep may name.
    """
    out: dict[str, tuple[str, dict]] = {}
    for m in METHODS:
        if m.label is None:
            continue
        out[m.name] = (m.name, dict(m.values))
        for v in m.variants:
            if v.sweep:
                out[v.name] = (m.name, m.variant_values(v))
    return out


def labels(first: Iterable[str] = ()) -> dict[str, str]:
    """The reports' label of every compared method, in the reports' column order.

    Parameters
    ----------
    first : iterable of str
        Methods to show first, in this order (the paper's columns); the others follow
        in registry order.

    Returns
    -------
    dict
        Method name -> label: each method followed by its variants.
    """
    first = list(first)
    ranked = sorted(
        (m for m in METHODS if m.label is not None),
        key=lambda m: first.index(m.name) if m.name in first else len(first),
    )
    out = {}
    for m in ranked:
        out[m.name] = m.label
        out.update({v.name: v.label for v in m.variants})
    return out


def method_of(config: Mapping) -> str:
    """The method of a run directory's ``config.json``.

    Parameters
    ----------
    config : mapping
        The parsed ``config.json``: with the ``command`` that wrote it, the method is
        that command's variant whose values the config holds (else the command's own);
        without one (written before it was recorded), it is told by the fields the
        config holds.

    Returns
    -------
    str
        A method or variant name of :data:`METHODS`: ``"sil"`` (learned cost),
        ``"sil-fixed"``, ``"gail"``, ``"airl"``, ``"airl-reference"``, ``"bc"``,
        ``"bc-reference"`` (BC with every value of its ``reference`` preset) or
        ``"expert"``.
    """
    command = config.get("command")
    method = BY_NAME.get(command) if isinstance(command, str) else None
    if method is None:
        return _method_from_fields(config)
    for v in method.variants:
        if all(config.get(k) == value for k, value in method.variant_values(v).items()):
            return v.name
    return method.name


def _method_from_fields(config: Mapping) -> str:
    """The method of a ``config.json`` that records no command, told by its fields."""
    if "cost" in config:
        return "sil" if config["cost"] == "learned" else "sil-fixed"
    if "variant" in config:
        return "airl" if config["variant"] == "airl" else "airl-reference"
    if "disc_lr" in config:
        return "gail"
    if "val_fraction" in config:
        bc = BY_NAME["bc"]
        (reference,) = bc.variants
        values = bc.variant_values(reference)
        return reference.name if all(config.get(k) == v for k, v in values.items()) else "bc"
    return "expert"
