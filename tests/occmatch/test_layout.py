"""The modules of occmatch import each other without a circle and use no module's
underscore names but their own (its underscore modules are its internal layers)."""

from __future__ import annotations

from tests.package_layout import find_cycle, import_graph, private_crossings


def test_the_graph_is_read_from_every_module():
    graph = import_graph("occmatch")
    assert {"occmatch", "occmatch._online", "occmatch._schedule", "occmatch.sinkhorn"} <= set(graph)
    assert "occmatch._schedule" in graph["occmatch._online"]
    assert "occmatch._schedule" in graph["occmatch._iteration"]


def test_no_module_of_occmatch_imports_itself_through_others():
    # type-checking imports count: occmatch._typing names Progress from a leaf module
    cycle = find_cycle(import_graph("occmatch"))
    assert cycle is None, " -> ".join(cycle)


def test_no_module_of_occmatch_uses_another_modules_private_names():
    crossings = private_crossings("occmatch")
    assert crossings == [], "\n".join(crossings)


def test_both_solvers_take_the_schedule_from_one_module():
    # the stage rule and the relaxation are written once (occmatch._schedule)
    import occmatch._iteration as dense
    import occmatch._online as blocked
    from occmatch import _schedule

    # (the dense path imports the names, the bounded one the module as sched)
    shared = ("eps_schedule", "stage_over", "relaxation", "run_stages", "final_stop",
              "converged", "Outcome")  # fmt: skip
    for module in (dense, blocked):
        for name in shared:
            if module is blocked:
                assert blocked.sched is _schedule and not hasattr(blocked, name), name
            else:
                assert getattr(module, name) is getattr(_schedule, name), name
        for name in ("Solved", "OnlineSolved"):  # the per-path records, now one
            assert not hasattr(module, name), f"{module.__name__}.{name}"
        for name in ("_STAGE_TOL", "_STAGE_ITERS", "_AUTO_SCALING_RATIO", "_ADAPT_FIRST"):
            assert not hasattr(module, name), f"{module.__name__}.{name}"
