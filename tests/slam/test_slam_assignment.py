"""LSDA's step-5 pairing in plain Python (slam.association.assignment) against
scipy.optimize.linear_sum_assignment of the padded matrix (``reassign_lsa``, the code it
replaced): the same pairs wherever it answers, None on ties and over its node budget."""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from slam.association.assignment import unique_min_pairing
from slam.association.verification import reassign, reassign_lsa

GATE = 9.210340371976182


def _padded(options: list[list[tuple[float, int]]], n_cols: int, unpaired: float) -> np.ndarray:
    """The matrix reassign_lsa hands linear_sum_assignment: forbidden 1e9, own dummy column."""
    m = len(options)
    out = np.full((m, n_cols + m), 1e9)
    for r, row in enumerate(options):
        for cost, c in row:
            out[r, c] = cost
        out[r, n_cols + r] = unpaired
    return out


def _lsa_choice(options: list[list[tuple[float, int]]], n_cols: int,
                unpaired: float) -> list[int]:
    _, cols = linear_sum_assignment(_padded(options, n_cols, unpaired))
    return [int(c) if c < n_cols else -1 for c in cols]


@st.composite
def _problems(draw: st.DrawFn, integer_costs: bool = False) -> tuple[list, int]:
    m = draw(st.integers(1, 6))
    n_cols = draw(st.integers(1, 6))
    cost = (st.integers(0, 9).map(float) if integer_costs
            else st.floats(0.0, GATE, exclude_max=True, allow_nan=False))
    options = []
    for _ in range(m):
        cols = draw(st.lists(st.integers(0, n_cols - 1), min_size=1, max_size=n_cols,
                             unique=True))
        options.append([(draw(cost), c) for c in cols])
    return options, n_cols


@settings(max_examples=400, deadline=None)
@given(_problems())
def test_the_pairing_is_linear_sum_assignments_wherever_it_answers(problem) -> None:
    options, n_cols = problem
    choice = unique_min_pairing(options, GATE)
    if choice is not None:
        assert choice == _lsa_choice(options, n_cols, GATE)


@settings(max_examples=300, deadline=None)
@given(_problems(integer_costs=True))
def test_ties_are_left_to_the_general_solver(problem) -> None:
    """Integer costs tie often: an answer is given only when the least total is unique, and
    then it is linear_sum_assignment's."""
    options, n_cols = problem
    unpaired = 10.0
    choice = unique_min_pairing(options, unpaired)
    totals = []  # every feasible choice's total, by brute force
    m = len(options)

    def walk(i: int, used: frozenset[int], total: float) -> None:
        if i == m:
            totals.append(total)
            return
        walk(i + 1, used, total + unpaired)
        for cost, c in options[i]:
            if c not in used:
                walk(i + 1, used | {c}, total + cost)

    walk(0, frozenset(), 0.0)
    totals.sort()
    unique = len(totals) == 1 or totals[1] > totals[0]
    assert (choice is not None) == unique
    if choice is not None:
        assert choice == _lsa_choice(options, n_cols, unpaired)
        assert sum(unpaired if c < 0 else dict((k, v) for v, k in options[r])[c]
                   for r, c in enumerate(choice)) == totals[0]


def test_worked_example_two_rows_want_one_column() -> None:
    # row 0: col 0 at 1 or col 1 at 2; row 1: col 0 at 1.5 only. Best: 0->1, 1->0 (3.5 < 1 + 9)
    assert unique_min_pairing([[(1.0, 0), (2.0, 1)], [(1.5, 0)]], GATE) == [1, 0]
    # col 1 dear: row 0 keeps col 0 and row 1 stays unpaired (1 + 9.21 < 8.9 + 1.5)
    assert unique_min_pairing([[(1.0, 0), (8.9, 1)], [(1.5, 0)]], GATE) == [0, -1]
    assert unique_min_pairing([], GATE) == []
    # an exact tie (col 0 to either row, the other unpaired): None
    assert unique_min_pairing([[(1.0, 0)], [(1.0, 0)]], GATE) is None


def test_over_the_node_budget_it_gives_up() -> None:
    costs = np.random.default_rng(3).uniform(0.0, 2.0, (6, 6)).tolist()
    options = [[(v, c) for c, v in enumerate(row)] for row in costs]
    assert unique_min_pairing(options, GATE, node_budget=10) is None
    choice = unique_min_pairing(options, GATE)
    assert choice is not None and sorted(choice) == list(range(6))  # every row paired
    assert choice == _lsa_choice(options, 6, GATE)


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 7), st.integers(1, 7), st.integers(0, 2**32 - 1),
       st.sampled_from([0.0, 0.3, 0.7]))
def test_reassign_is_the_padded_linear_sum_assignment(m: int, n: int, seed: int,
                                                       p_inf: float) -> None:
    """reassign (the pairing, its fallback on ties) equals reassign_lsa (the code of
    a9d3323) on random corrected-frame costs, gates and compatibility masks, with some
    costs inf (columns not computed), some above the gate, some exactly tied."""
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0.0, 1.5 * GATE, (m, n))
    cost[rng.random((m, n)) < p_inf] = np.inf
    if m * n > 1 and rng.random() < 0.3:  # an exact tie
        cost.flat[rng.integers(m * n)] = cost.flat[0]
    frame = SimpleNamespace(gate=GATE, compatible=rng.random((m, n)) < 0.7)
    assert reassign(frame, cost) == reassign_lsa(frame, cost)  # type: ignore[arg-type]


def test_reassign_falls_back_on_a_tie(monkeypatch: pytest.MonkeyPatch) -> None:
    import slam.association.verification as verification

    calls = []
    monkeypatch.setattr(verification, "reassign_lsa",
                        lambda frame, cost: calls.append(1) or [(0, 0)])
    frame = SimpleNamespace(gate=GATE, compatible=np.ones((2, 1), dtype=bool))
    assert reassign(frame, np.array([[1.0], [1.0]])) == [(0, 0)]  # type: ignore[arg-type]
    assert calls == [1]
    assert reassign(frame, np.array([[1.0], [2.0]])) == [(0, 0)]  # type: ignore[arg-type]
    assert calls == [1]  # no tie: answered without it


def test_lsda_does_not_import_scipy_optimize() -> None:
    """The replay's associator imports no scipy.optimize (0.1 s of a replay)."""
    code = ("import sys; import slam.association.lsda, slam.association.verification; "
            "print('scipy.optimize' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
