"""``import occmatch`` stays light: neither torch, POT nor the trainers are imported."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "ot", "occmatch_train")

_PROBE = """
import json, sys
import occmatch
loaded = sorted(m for m in {heavy!r} if m in sys.modules)
print(json.dumps({{"loaded": loaded, "has_sinkhorn": callable(occmatch.sinkhorn)}}))
"""


def _probe(code: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_occmatch_loads_neither_torch_nor_pot_nor_the_trainers():
    result = _probe(_PROBE.format(heavy=HEAVY))
    assert result["has_sinkhorn"]
    assert result["loaded"] == []


@pytest.mark.slow  # a fresh interpreter importing torch: several seconds
def test_the_probe_sees_a_heavy_module_once_it_is_imported():
    # The same probe, after importing torch first, must report it (so the test above can fail).
    result = _probe("import torch\n" + _PROBE.format(heavy=HEAVY))
    assert result["loaded"] == ["torch"]


def test_numpy_only_use_does_not_import_torch_or_pot():
    code = (
        "import sys, json, numpy as np\n"
        "import occmatch\n"
        "x = np.random.default_rng(0).normal(size=(5, 3))\n"
        "occmatch.sinkhorn_distance(x, x[:4])\n"
        "occmatch.sinkhorn_divergence(x, x[:4], cost='sqeuclidean', reg=0.5)\n"
        "occmatch.sinkhorn_rewards(x, x[:4], shaped=True)\n"
        f"print(json.dumps({{'loaded': sorted(m for m in {HEAVY!r} if m in sys.modules), "
        "'has_sinkhorn': True}))\n"
    )
    assert _probe(code)["loaded"] == []
