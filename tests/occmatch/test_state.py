"""The dense solver's stage state: its parts, and compaction of finished problems."""

from __future__ import annotations

import numpy as np

from occmatch import _kernels as kern
from occmatch._state import Duals, Polish, Problem, StageProgress, State


def _start(sizes, eps=0.1):
    rng = np.random.default_rng(0)
    n, m = np.max(sizes, axis=0)
    B = len(sizes)
    costs = [rng.random(s) for s in sizes]
    a, b = np.zeros((B, n)), np.zeros((B, m))
    for k, (n_k, m_k) in enumerate(sizes):
        a[k, :n_k], b[k, :m_k] = 1.0 / n_k, 1.0 / m_k
    K = np.zeros((B, n, m))
    for k, c in enumerate(costs):
        K[k, : c.shape[0], : c.shape[1]] = np.exp(-c / eps)
    F, G = np.zeros((B, n)), np.zeros((B, m))
    low = np.zeros(B, dtype=np.int64)
    st = State.start(costs, np.array(sizes), K, low, a, b, a > 0, b > 0, F, G, eps, True)
    return st, K


def test_a_stage_starts_with_its_four_parts_and_scalings_one():
    st, K = _start([(3, 4), (2, 5)])
    assert isinstance(st.problem, Problem) and isinstance(st.duals, Duals)
    assert isinstance(st.stage, StageProgress) and isinstance(st.polish, Polish)
    assert st.problem.K is K and list(st.problem.alive) == [0, 1]
    assert (st.duals.u == 1.0).all() and (st.duals.v == 1.0).all()
    assert np.allclose(st.duals.Kv, K.sum(axis=2))
    assert (st.problem.b_fill[0, 4:] == kern.TINY).all()  # padding
    assert st.stage.history == [] and not st.stage.recorded.any()
    assert st.polish.hess.shape == (2, 3, 3)


def test_compaction_drops_recorded_problems_from_every_part_and_crops_the_padding():
    st, K = _start([(4, 6), (2, 3), (3, 2)])
    st.duals.u[2] = 7.0
    st.stage.history = [np.arange(3.0) + k for k in range(15)]
    st.stage.recorded[0] = True
    order = st.compact(st.problem.sizes)
    assert list(order) == [2, 1]  # the last live problem fills the recorded one's slot
    assert list(st.problem.alive) == [2, 1]
    assert st.problem.K.shape == (2, 3, 3)  # cropped to the largest live problem
    assert np.array_equal(st.problem.K[0, :3, :2], K[2, :3, :2])
    assert st.duals.u.shape == (2, 3) and (st.duals.u[0] == 7.0).all()
    assert st.polish.hess.shape == (2, 3, 3) and st.stage.recorded.shape == (2,)
    assert len(st.stage.history) == 11 and list(st.stage.history[-1]) == [16.0, 15.0]
