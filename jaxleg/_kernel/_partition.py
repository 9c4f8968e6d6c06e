"""Where the flat program is cut into kernels: sizes, constants, and the cuts with the fewest live values."""

from __future__ import annotations

import numpy as np

from jaxleg._kernel._compat import Literal, jaxprs_in


def size(jaxpr) -> int:
    """Equations in jaxpr, counting those of the loops and calls inside it."""
    return sum(eqn_size(eqn) for eqn in jaxpr.eqns)


def eqn_size(eqn) -> int:
    return 1 + sum(size(sub) for sub in jaxprs_in(eqn.params))


def constants(jaxpr) -> set:
    """The variables of jaxpr that depend on no input (a constant's broadcast and what follows from it)."""
    const = set(jaxpr.constvars)
    for eqn in jaxpr.eqns:
        if not any(True for _ in jaxprs_in(eqn.params)) and \
                all(isinstance(v, Literal) or v in const for v in eqn.invars):
            const.update(eqn.outvars)
    return const


def cuts(eqns, outvars, free: set, max_ops: int) -> list[int]:
    """Where to cut eqns into runs of at most max_ops (an equation larger than that stands alone).

    Each run becomes one kernel, and every value defined before a cut and used after
    it, unless free (recomputed where needed), goes through memory; so within the
    second half of each run's allowance the cut goes where the fewest such values
    are live. Returns the run boundaries, from 0 to len(eqns).
    """
    defined, last_use = {}, {}
    for n, eqn in enumerate(eqns):
        last_use.update((v, n) for v in eqn.invars if not isinstance(v, Literal))
        defined.update((v, n) for v in eqn.outvars if v not in free)
    last_use.update((v, len(eqns)) for v in outvars if not isinstance(v, Literal))
    live = np.zeros(len(eqns) + 1, int)  # live[p]: values defined before equation p and used at or after it
    for v, n in defined.items():
        live[n + 1:last_use.get(v, n) + 1] += 1
    sizes = [eqn_size(eqn) for eqn in eqns]
    cuts = [0]
    while cuts[-1] < len(eqns):
        start = end = cuts[-1]
        total, window = 0, []
        while end < len(eqns) and (end == start or total + sizes[end] <= max_ops):
            total += sizes[end]
            end += 1
            if total >= max_ops // 2:
                window.append(end)
        cuts.append(min(window, key=lambda p: (live[p], -p)) if end < len(eqns) and window else end)
    return cuts
