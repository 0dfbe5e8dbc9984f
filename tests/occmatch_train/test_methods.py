"""The method registry: every method declared once, and what is generated from it."""

from __future__ import annotations

import json

import pytest

from occmatch_train import methods
from occmatch_train.cli import COMMANDS, config_to_json, make_config
from occmatch_train.methods import BY_NAME, METHODS, Method, Variant, method_of


def test_every_part_of_a_method_loads():
    for m in METHODS:
        assert m.config_cls.COMMAND == m.name
        assert callable(m.load()), m.name
        model = m.reward_model()
        assert (model is None) == (m.reward is None)
        assert model is None or isinstance(model.columns, tuple)
    assert BY_NAME["bc"].reward is None
    assert BY_NAME["sil"].reward_model().__name__ == "SinkhornReward"


def test_the_training_commands_are_the_registry_in_its_order():
    assert list(COMMANDS)[: len(METHODS)] == [m.name for m in METHODS]
    for m in METHODS:
        cmd = COMMANDS[m.name]
        assert (cmd.config_cls, cmd.runner, cmd.help) == (m.config_cls, m.runner, m.help)


def test_the_sweep_methods_and_what_they_set():
    from occmatch_train.config import BCConfig
    from occmatch_train.sweep import METHODS as SWEEP

    assert SWEEP == {
        "sil": ("sil", {"cost": "learned"}),
        "sil-fixed": ("sil", {"cost": "fixed"}),
        "bc": ("bc", {}),
        "bc-reference": ("bc", dict(BCConfig.PRESETS["reference"])),
        "gail": ("gail", {}),
        "airl": ("airl", {}),
    }
    assert list(SWEEP) == list(methods.sweep_methods())


def test_the_report_labels_put_the_papers_methods_first_each_with_its_variants():
    from occmatch_train.sweep_report import METHOD_LABELS

    assert METHOD_LABELS == {
        "bc": "BC",
        "bc-reference": "BC (reference)",
        "gail": "GAIL",
        "airl": "AIRL",
        "airl-reference": "AIRL (reference)",
        "sil": "SIL",
        "sil-fixed": "SIL (fixed cost)",
    }
    assert list(METHOD_LABELS) == list(methods.labels(["bc", "gail", "airl", "sil"]))
    # without a preferred order: the registry's
    assert list(methods.labels())[:2] == ["sil", "sil-fixed"]


def _saved(method: Method, values: dict, *, command: bool) -> dict:
    """The config.json of a run of ``method`` with ``values``, with or without its command."""
    saved = json.loads(config_to_json(make_config(method.config_cls, None, **values)))
    return {**saved, "command": method.name} if command else saved


@pytest.mark.parametrize("command", [True, False], ids=["recorded", "guessed"])
def test_method_of_every_method_and_variant(command):
    for m in METHODS:
        assert method_of(_saved(m, dict(m.values), command=command)) == m.name
        for v in m.variants:
            assert method_of(_saved(m, m.variant_values(v), command=command)) == v.name


def test_method_of_a_config_of_an_unknown_command_is_told_by_its_fields():
    saved = _saved(BY_NAME["gail"], {}, command=False)
    assert method_of({**saved, "command": "no-such-command"}) == "gail"
    assert method_of({"command": 3, "cost": "fixed"}) == "sil-fixed"
    assert method_of({}) == "expert"


def test_a_variant_of_a_preset_is_every_value_of_it():
    bc = BY_NAME["bc"]
    (reference,) = bc.variants
    assert bc.variant_values(reference) == bc.config_cls.PRESETS["reference"]
    extra = Variant("x", "X", {"lr": 0.5}, preset="reference")
    assert bc.variant_values(extra) == {**bc.config_cls.PRESETS["reference"], "lr": 0.5}


def test_reading_the_registry_imports_no_algorithm():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import occmatch_train.methods as m\n"
        "[x.config_cls for x in m.METHODS]\n"
        "assert not [n for n in sys.modules if n.startswith('occmatch_train.algos')]\n"
        "assert 'torch' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
