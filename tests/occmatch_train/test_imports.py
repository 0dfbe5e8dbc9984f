"""The modules of occmatch_train import each other without a circle, and use no
module's underscore names but their own."""

from __future__ import annotations

from tests.package_layout import find_cycle, import_graph, private_crossings


def test_the_graph_is_read_from_every_module():
    graph = import_graph("occmatch_train")
    assert {"occmatch_train.cli", "occmatch_train.algos.sil", "occmatch_train.rewards"} <= set(
        graph
    )
    # a function-level import counts as an edge, a relative one is resolved
    assert "occmatch_train.run_summary" in graph["occmatch_train.algos.results"]
    assert "occmatch_train.methods" in graph["occmatch_train.cli"]
    assert "occmatch_train.rewards.base" in graph["occmatch_train.rewards"]


def test_a_cycle_is_found():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_module_of_occmatch_train_imports_itself_through_others():
    cycle = find_cycle(import_graph("occmatch_train"))
    assert cycle is None, " -> ".join(cycle)


def test_no_module_of_occmatch_train_uses_another_modules_private_names():
    # occmatch's underscore modules are internal to occmatch: the trainer uses neither
    # them nor any underscore name of occmatch's modules or of its own other modules.
    crossings = private_crossings("occmatch_train", roots=("occmatch", "occmatch_train"))
    assert crossings == [], "\n".join(crossings)
