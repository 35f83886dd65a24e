"""The one-to-one pairing of LSDA's step 5 (:func:`slam.association.verification.reassign`)
solved exactly for a scan's small problems, in plain Python.

Each observation (row) either takes one of its allowed prediction columns, at that pairing's
cost (below the gate), or stays unpaired at the cost of the gate; a column takes at most one
row; the total is the least. ``scipy.optimize.linear_sum_assignment`` of the padded matrix
(each row's own dummy column at the gate, forbidden entries at a huge cost) solves the same
problem; importing ``scipy.optimize`` costs about 0.1 s of a 9 s replay, and a scan's problem
has a handful of rows with one to three allowed columns each, so a depth-first search over
the rows' choices (cheapest first, cut by the sum of the remaining rows' cheapest choices) is
as quick as the call.

The search answers only when its best pairing beats every other by more than
:data:`MARGIN` of the problem's scale: the minimum is then unique far beyond either
solver's rounding, so it is the pairing ``linear_sum_assignment`` returns. A near tie, or a
problem larger than :data:`NODE_BUDGET` nodes of search, gives None, and the caller asks
``linear_sum_assignment`` (the same result as before in every case).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: the search gives up (None) after this many nodes: the caller's general solver takes it
NODE_BUDGET = 1000
#: the best total must be below every other by this fraction of ``rows * unpaired_cost``
MARGIN = 1e-9


class _OverBudget(Exception):
    pass


def unique_min_pairing(
    options: Sequence[Sequence[tuple[float, int]]],
    unpaired_cost: float,
    node_budget: int = NODE_BUDGET,
) -> list[int] | None:
    """The least-total choice of a column (or -1: unpaired, at ``unpaired_cost``) for each
    row, no column chosen twice; ``options[r]``: row ``r``'s allowed ``(cost, column)``
    pairs, each cost finite and below ``unpaired_cost``. None when another choice comes
    within :data:`MARGIN` of the least total (a tie, to rounding) or the search passes
    ``node_budget`` nodes."""
    n = len(options)
    if n == 0:
        return []
    # each row's choices cheapest first, unpaired last (every allowed cost is below it)
    opts = [sorted(r) + [(unpaired_cost, -1)] for r in options]
    rest = [0.0] * (n + 1)  # rest[i]: the sum of the cheapest choices of rows i..n-1
    for i in range(n - 1, -1, -1):
        rest[i] = rest[i + 1] + opts[i][0][0]
    used: set[int] = set()
    choice = [-1] * n
    best_choice: list[int] = []
    best = second = math.inf
    nodes = 0

    def visit(i: int, total: float) -> None:
        nonlocal best, second, best_choice, nodes
        if i == n:
            if total < best:
                best, second, best_choice = total, best, choice.copy()
            elif total < second:
                second = total
            return
        bound = rest[i + 1]
        for cost, col in opts[i]:
            t = total + cost
            if t + bound >= second:
                break  # this choice and the dearer ones cannot make the best two
            if col >= 0:
                if col in used:
                    continue
                used.add(col)
            nodes += 1
            if nodes > node_budget:
                raise _OverBudget
            choice[i] = col
            visit(i + 1, t)
            if col >= 0:
                used.discard(col)

    try:
        visit(0, 0.0)
    except _OverBudget:
        return None
    if not second - best > MARGIN * max(1.0, n * abs(unpaired_cost)):
        return None
    return best_choice
