"""The convexified planner's ``clarabel`` backend: Clarabel on the data built by
``clarabel_direct.ConicData`` (the condensed subproblem) or
``clarabel_lifted.LiftedConicData`` (the lifted one), one Clarabel solver re-used
through ``update()``."""

from __future__ import annotations

import math
import time

import numpy as np

from .base import FAILED, INACCURATE, OK
from .clarabel_direct import ConicData
from .clarabel_lifted import LiftedConicData
from .conic import CLARABEL_SETTINGS, Layout, Result, objective_scale

# Clarabel's statuses -> the toolkit's words (``conic.Result``): Solved is OK, AlmostSolved
# INACCURATE (used and counted), these others a failed subproblem; any status not here
# (NumericalError, InsufficientProgress, ...) is an error, after which the next solve
# builds a fresh solver.
STATUS = {
    "Solved": OK,
    "AlmostSolved": INACCURATE,
    "PrimalInfeasible": FAILED,
    "AlmostPrimalInfeasible": FAILED,
    "DualInfeasible": FAILED,
    "AlmostDualInfeasible": FAILED,
    "MaxIterations": FAILED,
    "MaxTime": FAILED,
}
# the conic data of each form of the subproblem (``Layout.form``)
DATA = {"condensed": ConicData, "lifted": LiftedConicData}


class ClarabelSolve:
    """The ``clarabel`` backend (``conic.Backend``): Clarabel on the data built here
    (``ConicData``), one solver kept and re-used.

    The first solve builds a ``clarabel.DefaultSolver``; later ones hand it the new data
    through ``update()`` (it keeps the data's sparsity pattern, the KKT pattern, the
    ordering and the symbolic factorisation): q and b, P only if its bits differ from the
    solver's (under ``curvature="first"`` a step's later subproblems have its first one's
    P), and of A only the entries that depend on the subproblem's values when they are
    under a third of it.  With ``conic.CLARABEL_SETTINGS`` an updated solver gives the
    bits of a fresh one on the same data, so a plan depends on its own request only.
    Should an update be refused, or a solve fail, the next solve builds a fresh solver.
    """

    def __init__(self, layout: Layout, options=None):
        self.layout, self.form, self.solver = layout, None, None
        self._held = (None, b"")  # (the solver, the bytes of the P it holds)
        self._d = layout.columns["d"]

    def compile(self) -> float:
        """The pattern of the conic data and where each entry comes from, built once: the
        seconds it took."""
        start = time.perf_counter()
        self.form = form = DATA[self.layout.form](self.layout)
        # update() is handed A's entries that depend on the values (the rest are the
        # pattern's constants, which a solver holds from when it was built) by their
        # positions in A's data, if they are under a third of A (each comes with its index)
        self._A_slots = form.A_varying_slots.tolist() if 3 * form.A_varying_slots.size < form.A.nnz else None
        return time.perf_counter() - start

    def settings(self):
        import clarabel

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key, value in CLARABEL_SETTINGS.items():
            setattr(settings, key, value)
        return settings

    def fresh(self, P_data, q, A_data, b):
        """A new Clarabel solver on this data."""
        import clarabel

        form = self.form
        return clarabel.DefaultSolver(form.P.matrix(P_data), q, form.A.matrix(A_data), b, form.cones,
                                      self.settings())

    def _hand_over(self, data: np.ndarray) -> None:
        """Give the solver ``data`` (``ConicData.vector``) through ``update()``, as lists
        (the wrapper reads a list many times faster than an array): P only if its bits
        differ from the solver's, q and b whole, A's varying entries (``_A_slots``); or to
        a fresh solver if there is none or the update is refused."""
        form = self.form
        P = data[form.P_at].tobytes()
        if self.solver is not None:
            solver, held = self._held
            known = solver is self.solver  # else: a solver set from outside, handed everything
            q, b = form.q_at, form.b_at
            if known and self._A_slots is not None:
                listed = data[q.start:form.A_varying.stop].tolist()  # q, b, A's varying entries
                A = (self._A_slots, listed[b.stop - q.start:])
            else:
                listed, A = data[q.start:b.stop].tolist(), data[form.A_order].tolist()
            update = {"q": listed[:q.stop - q.start], "b": listed[b.start - q.start:b.stop - q.start], "A": A}
            if not known or P != held:
                update["P"] = data[form.P_at].tolist()
            try:
                self.solver.update(**update)
            except Exception:  # refused: a fresh solver on the same data gives the same answer
                self.solver = None
        if self.solver is None:
            self.solver = self.fresh(*form.split(data))
        self._held = (self.solver, P)

    def solve(self, values: dict) -> Result:
        """Solve the subproblem with ``values`` as its parameters."""
        start = time.perf_counter()
        c = objective_scale(self.form.layout, values)
        data = self.form.vector(values, c)
        if not math.isfinite(np.add.reduce(data)):  # a NaN or an infinity anywhere
            return Result(FAILED, "error: non-finite subproblem data", None, float("nan"),
                          time.perf_counter() - start, 0.0)
        tic = start
        try:
            self._hand_over(data)
            tic = time.perf_counter()
            solution = self.solver.solve()
        except (ArithmeticError, ValueError, RuntimeError) as exc:
            self.solver = None
            return Result(FAILED, f"error: {' '.join(str(exc).split())}", None, float("nan"), tic - start,
                          time.perf_counter() - tic)
        solver_s = time.perf_counter() - tic
        detail = str(solution.status)
        status = STATUS.get(detail)
        if status is None:
            self.solver = None
            return Result(FAILED, f"error: Clarabel {detail}", None, float("nan"),
                          time.perf_counter() - start - solver_s, solver_s)
        d, value = None, float("nan")
        if status != FAILED:
            # Clarabel's x' P x / 2 + q' x at its solution (the data have no constant term)
            d, value = np.array(solution.x[self._d]), solution.obj_val / c
        return Result(status, detail, d, value, time.perf_counter() - start - solver_s, solver_s)
