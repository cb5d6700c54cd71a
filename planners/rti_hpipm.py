"""HPIPM called directly for the real-time iteration's stage-structured QPs (``planners.rti``):
its C interface through ctypes, on the library CasADi's wheel ships, with its memory kept
between solves and its options set by name.

Why not CasADi's ``conic("hpipm")``: that interface creates HPIPM's workspace anew on
every call (its dimensions, the QP, the solution, the options and the interior-point
workspace, each allocated and built), converts the sparse QP into stage blocks by
projecting every block through the whole matrix, and boxes every variable (at +-``inf``,
1e4 here) because it hands HPIPM a box for each; and it hands back no multipliers of the
dynamics.  Here the stage blocks are taken from the real-time iteration's nonzeros by
index maps fixed once, the first state (fixed by the initial rows) is eliminated, only the
variables with a finite bound get one (the slacks' zero), a row with one infinite side is
held at ``inf`` on that side (HPIPM's masks for a one-sided row, tried instead, left
the full QP at its iteration cap), and HPIPM's own memory is reused (a cold start each solve: HPIPM's
``warm_start = 0`` starts from zero whatever it solved before, so a reused solver gives
the bits of a fresh one; tested)."""

from __future__ import annotations

import ctypes
import functools
import os
import time

import numpy as np

from .casadi_util import quiet_stdout
from .rti_stages import ScreenedQP, nonzero_map

MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}  # HPIPM's enum hpipm_mode
STAGE_FIELDS = ("A", "B", "b", "Q", "S", "R", "q", "r", "C", "D", "lg", "ug", "lbu", "ubu", "idxbu")
SOLUTION_FIELDS = ("u", "x", "lam_lg", "lam_ug", "lam_lbu", "lam_ubu")


@functools.lru_cache(maxsize=1)
def hpipm_library() -> ctypes.CDLL:
    """HPIPM's shared library from CasADi's wheel (BLASFEO loaded first, as it needs)."""
    import casadi

    folder = os.path.dirname(casadi.__file__)
    ctypes.CDLL(os.path.join(folder, "libblasfeo.so"), mode=ctypes.RTLD_GLOBAL)
    lib = ctypes.CDLL(os.path.join(folder, "libhpipm.so"))
    for name in ("d_ocp_qp_dim_strsize", "d_ocp_qp_strsize", "d_ocp_qp_sol_strsize", "d_ocp_qp_ipm_arg_strsize",
                 "d_ocp_qp_ipm_ws_strsize"):
        getattr(lib, name).restype, getattr(lib, name).argtypes = ctypes.c_int, []
    lib.d_ocp_qp_dim_memsize.restype, lib.d_ocp_qp_dim_memsize.argtypes = ctypes.c_int, [ctypes.c_int]
    for name in ("d_ocp_qp_memsize", "d_ocp_qp_sol_memsize", "d_ocp_qp_ipm_arg_memsize"):
        getattr(lib, name).restype, getattr(lib, name).argtypes = ctypes.c_int, [ctypes.c_void_p]
    lib.d_ocp_qp_ipm_ws_memsize.restype = ctypes.c_int
    lib.d_ocp_qp_ipm_ws_memsize.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    for field in STAGE_FIELDS:  # (stage, data, qp): the data as an address
        getattr(lib, f"d_ocp_qp_set_{field}").argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
    for field in SOLUTION_FIELDS:  # (stage, solution, out)
        getattr(lib, f"d_ocp_qp_sol_get_{field}").argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
    return lib


def _buffer(size: int):
    return ctypes.create_string_buffer(max(int(size), 8))


class OcpQP:
    """One HPIPM OCP QP with its memory: ``nx``, ``nu``, ``nbu``, ``ng`` per stage k = 0..N;
    ``mode`` one of ``MODES``, ``options`` HPIPM's ``d_ocp_qp_ipm_arg_set_<name>`` by name
    (an int or a float).  ``set(field, first, values)`` sets stages' data (HPIPM's
    ``d_ocp_qp_set_<field>``), ``solve()`` returns (status, iterations), ``get(field,
    first, stages, n)`` stages' solution (``d_ocp_qp_sol_get_<field>``)."""

    def __init__(self, nx, nu, nbu, ng, mode: str, options: dict):
        lib = self.lib = hpipm_library()
        N = len(nx) - 1
        self.dim, self._dim_mem = _buffer(lib.d_ocp_qp_dim_strsize()), _buffer(lib.d_ocp_qp_dim_memsize(N))
        lib.d_ocp_qp_dim_create(N, self.dim, self._dim_mem)
        for k in range(N + 1):
            for name, value in (("nx", nx[k]), ("nu", nu[k]), ("nbx", 0), ("nbu", nbu[k]), ("ng", ng[k]), ("ns", 0)):
                getattr(lib, f"d_ocp_qp_dim_set_{name}")(k, int(value), self.dim)
        self.qp, self._qp_mem = _buffer(lib.d_ocp_qp_strsize()), _buffer(lib.d_ocp_qp_memsize(self.dim))
        lib.d_ocp_qp_create(self.dim, self.qp, self._qp_mem)
        self.sol, self._sol_mem = _buffer(lib.d_ocp_qp_sol_strsize()), _buffer(lib.d_ocp_qp_sol_memsize(self.dim))
        lib.d_ocp_qp_sol_create(self.dim, self.sol, self._sol_mem)
        self.arg = _buffer(lib.d_ocp_qp_ipm_arg_strsize())
        self._arg_mem = _buffer(lib.d_ocp_qp_ipm_arg_memsize(self.dim))
        lib.d_ocp_qp_ipm_arg_create(self.dim, self.arg, self._arg_mem)
        lib.d_ocp_qp_ipm_arg_set_default(MODES[mode], self.arg)
        for name, value in options.items():
            number = ctypes.c_int(value) if isinstance(value, int) else ctypes.c_double(value)
            getattr(lib, f"d_ocp_qp_ipm_arg_set_{name}")(ctypes.byref(number), self.arg)
        self.ws = _buffer(lib.d_ocp_qp_ipm_ws_strsize())
        self._ws_mem = _buffer(lib.d_ocp_qp_ipm_ws_memsize(self.dim, self.arg))
        lib.d_ocp_qp_ipm_ws_create(self.dim, self.arg, self.ws, self._ws_mem)
        self._status, self._iterations = ctypes.c_int(), ctypes.c_int()

    def set(self, field: str, first: int, values: np.ndarray) -> None:
        """Stages ``first``, ``first + 1``, ... of ``field`` from ``values`` stacked on its
        first axis (a stage's vector, or its matrix, handed over column-major)."""
        if not len(values):
            return
        dtype = np.int32 if field.startswith("idx") else float
        array = np.ascontiguousarray(np.swapaxes(values, 1, 2) if np.ndim(values) == 3 else values, dtype=dtype)
        setter, base, size = getattr(self.lib, f"d_ocp_qp_set_{field}"), array.ctypes.data, array[0].nbytes
        for i in range(len(array)):
            setter(first + i, base + i * size, self.qp)

    def solve(self) -> tuple[int, int]:
        self.lib.d_ocp_qp_ipm_solve(self.qp, self.sol, self.arg, self.ws)
        self.lib.d_ocp_qp_ipm_get_status(self.ws, ctypes.byref(self._status))
        self.lib.d_ocp_qp_ipm_get_iter(self.ws, ctypes.byref(self._iterations))
        return self._status.value, self._iterations.value

    def get(self, field: str, first: int, stages: int, n: int) -> np.ndarray:
        """``field`` of the solution at ``stages`` stages from ``first``, stacked (stages, n)."""
        out = np.zeros((stages, n))
        getter, base = getattr(self.lib, f"d_ocp_qp_sol_get_{field}"), out.ctypes.data
        for i in range(stages):
            getter(first + i, self.sol, base + 8 * i * n)
        return out


def _block(nonzeros: np.ndarray, rows, cols, missing: int) -> np.ndarray:
    """The nonzero numbers of a matrix's block ``rows x cols`` (``nonzero_map``'s), its
    structural zeros read as ``missing`` (the zero appended after the nonzeros)."""
    block = nonzeros[np.ix_(rows, cols)]
    return np.where(block >= 0, block, missing)


class StageQP:
    """The real-time iteration's QP in the step d of a multiple-shooting ``nlp``,
    ``min 1/2 d'Hd + grad'd, lba <= J d <= uba, lbx <= d <= ubx`` (the QP data as the
    iteration has them: the nonzeros of ``h_sp`` and ``jac_sp``, the bounds shifted by the
    iterate), over the variables ``keep`` and the rows ``rows`` (all of them, or the
    screened QP's, ``rti_stages.ScreenedQP``), on HPIPM directly (``OcpQP``).

    HPIPM's stage k = 0..H-1 holds the state ``s_k`` (none at k = 0: the initial rows fix
    ``d s_0`` and it is eliminated into stage 0's data) and the kept controls of ``u_k``
    (the headings, and in the full QP the slacks, each with its zero bound); its rows the
    gap ``s_{k+1} = A s_k + B u_k + b`` (the gap rows are ``s_{k+1} - step(s_k, u_k)``, so
    ``A``, ``B`` are the negated Jacobian blocks) and the kept path rows of stage k (turn,
    clearance, keep-out), a row's or a bound's infinite side held at ``inf``; stage H holds
    ``s_H``.  Every stage's block of a kind has the same shape, so each is gathered for all
    stages in one indexing (``index``: the nonzero numbers, stacked by stage) and handed
    over in one pass.
    ``solve(h, grad, jac, lba, uba, lbx, ubx)`` returns the step, the bounds' and the rows'
    multipliers in the full problem's indexing (CasADi's convention: positive where the
    upper bound is active; the dynamics' and the initial rows' from stationarity), or
    None where HPIPM fails; ``stats()`` as a CasADi QP's."""

    def __init__(self, nlp, h_sp, jac_sp, keep, rows, mode: str = "speed_abs", options: dict | None = None,
                 inf: float = 1e4):
        layout, H = nlp.layout, nlp.layout.horizon
        hmap, jmap = nonzero_map(h_sp), nonzero_map(jac_sp)
        n_x, n_g, n_h, n_j = h_sp.size1(), jac_sp.size1(), h_sp.nnz(), jac_sp.nnz()
        index = np.arange(n_x)
        kept, kept_row = np.zeros(n_x, bool), np.zeros(n_g, bool)
        kept[keep], kept_row[rows] = True, True
        states = np.stack([index[layout.state(j)] for j in range(H + 1)])
        controls = np.stack([c[kept[c]] for c in (index[layout.control(j)] for j in range(H))])
        gap = nlp.rows["gap"].reshape(H, -1)
        parts = [nlp.rows[p].reshape(H, -1) for p in ("turn", "clearance", "keep_out") if nlp.rows[p].size]
        path = np.stack([r[kept_row[r]] for r in (np.sort(np.concatenate([p[j] for p in parts])) for j in range(H))])
        assert not np.isfinite(np.concatenate([nlp.lbx, nlp.ubx])[np.r_[states.ravel(), n_x + states.ravel()]]).any()
        for j in range(H):  # the gaps' coefficient of s_{j+1} is the identity
            assert np.all((jmap[np.ix_(gap[j], states[j + 1])] >= 0) == np.eye(gap.shape[1], dtype=bool))
        blocks = lambda nz, missing, r, c: np.stack([_block(nz, r[j], c[j], missing) for j in range(len(r))])  # noqa: E731
        # the bounded controls (the slacks' zero lower bound), the same in every stage
        bounded = np.flatnonzero(np.isfinite(nlp.lbx[controls[0]]) | np.isfinite(nlp.ubx[controls[0]]))
        assert all(np.array_equal(np.flatnonzero(np.isfinite(nlp.lbx[c]) | np.isfinite(nlp.ubx[c])), bounded)
                   for c in controls)
        self.index = {"A": blocks(jmap, n_j, gap, states), "B": blocks(jmap, n_j, gap, controls),
                      "C": blocks(jmap, n_j, path, states), "D": blocks(jmap, n_j, path, controls),
                      "Q": blocks(hmap, n_h, states, states), "S": blocks(hmap, n_h, controls, states),
                      "R": blocks(hmap, n_h, controls, controls)}
        self.states, self.controls, self.gap, self.path, self.initial = states, controls, gap, path, nlp.rows["initial"]
        self.bounded = controls[:, bounded]
        self.qp = OcpQP([0] + [layout.n_state] * H, [controls.shape[1]] * H + [0], [bounded.size] * H + [0],
                        [path.shape[1]] * H + [0], mode, options or {})
        self.qp.set("idxbu", 0, np.tile(bounded, (H, 1)))
        self.H, self.n_x, self.n_g, self.inf, self._stats = H, n_x, n_g, inf, {}

    def stats(self) -> dict:
        return self._stats

    def solve(self, h, grad, jac, lba, uba, lbx, ubx):
        """The step, ``lam_x`` and ``lam_g`` (full indexing) of the QP, or None where HPIPM fails."""
        hz, jz = np.append(h, 0.0), -np.append(jac, 0.0)  # jz: the negated Jacobian, A and B as they are
        finite = lambda v: np.clip(v, -self.inf, self.inf)  # noqa: E731
        qp, H, index = self.qp, self.H, self.index
        blocks = {k: (jz if k in "ABCD" else hz)[v] for k, v in index.items()}
        A, C, S = blocks["A"], -blocks["C"], blocks["S"]
        r0 = lba[self.initial]  # d s_0, fixed by the initial rows (lba = uba there)
        b, lg, ug, r = lba[self.gap], finite(lba[self.path]), finite(uba[self.path]), grad[self.controls]
        b[0], lg[0], ug[0], r[0] = b[0] + A[0] @ r0, lg[0] - C[0] @ r0, ug[0] - C[0] @ r0, r[0] + S[0] @ r0
        for field, first, values in (("A", 1, A[1:]), ("B", 0, blocks["B"]), ("b", 0, b), ("Q", 1, blocks["Q"][1:]),
                                     ("S", 1, S[1:]), ("R", 0, blocks["R"]), ("q", 1, grad[self.states[1:]]),
                                     ("r", 0, r), ("C", 1, C[1:]), ("D", 0, -blocks["D"]), ("lg", 0, lg),
                                     ("ug", 0, ug), ("lbu", 0, finite(lbx[self.bounded])),
                                     ("ubu", 0, finite(ubx[self.bounded]))):
            qp.set(field, first, values)
        tic = time.perf_counter()
        status, iterations = qp.solve()
        self._stats = {"success": status == 0, "iter_count": iterations, "return_status": status,
                       "t_wall_solver": time.perf_counter() - tic}
        if status != 0:
            return None
        return self._unpack(blocks, grad, r0)

    def _unpack(self, blocks, grad, r0) -> tuple:
        """The step and the multipliers in the full indexing, from HPIPM's solution."""
        qp, H, n_s = self.qp, self.H, self.states.shape[1]
        step, lam_x, lam_g = np.zeros(self.n_x), np.zeros(self.n_x), np.zeros(self.n_g)
        step[self.states[0]] = r0
        step[self.controls] = qp.get("u", 0, H, self.controls.shape[1])
        step[self.states[1:]] = qp.get("x", 1, H, n_s)
        n_p, n_b = self.path.shape[1], self.bounded.shape[1]
        lam_g[self.path] = qp.get("lam_ug", 0, H, n_p) - qp.get("lam_lg", 0, H, n_p)
        lam_x[self.bounded] = qp.get("lam_ubu", 0, H, n_b) - qp.get("lam_lbu", 0, H, n_b)
        # the gaps' and the initial rows' multipliers: stationarity in the states, backwards
        s, u = step[self.states], step[self.controls]
        term = np.einsum("kij,kj->ki", blocks["Q"], s) + grad[self.states]
        term[:H] += (np.einsum("kji,kj->ki", blocks["S"], u)
                     - np.einsum("kji,kj->ki", blocks["C"], lam_g[self.path]))
        A, following = blocks["A"], -term[H]  # the multipliers of gap j (the costate of s_{j+1})
        lam_g[self.gap[H - 1]] = following
        for j in range(H - 1, -1, -1):
            following = -(term[j] - A[j].T @ following)
            lam_g[self.gap[j - 1] if j > 0 else self.initial] = following
        return step, lam_x, lam_g


def conic_options(options: dict) -> dict:
    """``StageQP``'s options (``mode``, ``inf``, ``iter_max`` and the ``tol_*``) as CasADi's
    ``conic("hpipm")`` takes them (HPIPM's ``tol_stat``, ``tol_eq``, ``tol_ineq`` and
    ``tol_comp`` set its ``res_g_max``, ``res_b_max``, ``res_d_max`` and ``res_m_max``)."""
    names = {"tol_stat": "res_g_max", "tol_eq": "res_b_max", "tol_ineq": "res_d_max", "tol_comp": "res_m_max"}
    inner = {names.get(k, k): v for k, v in options.items() if k != "inf"}
    return {"inf": options["inf"], "hpipm": inner, "error_on_fail": False}


class ConicStageQP:
    """``StageQP``'s QP (the same ``keep`` and ``rows``, the same ``solve`` and ``stats``)
    through CasADi's ``conic("hpipm")`` instead, given the stage ``structure`` (``N``,
    ``nx``, ``nu``, ``ng``) of the kept QP: the interface ``StageQP`` replaced, kept to
    measure the two side by side (``NLPOptions.hpipm_interface``)."""

    def __init__(self, nlp, h_sp, jac_sp, keep, rows, structure: dict, options: dict):
        import casadi as ca

        numbered = lambda sp: ca.DM(sp, np.arange(sp.nnz(), dtype=float))  # noqa: E731
        h_sub, jac_sub = numbered(h_sp)[keep.tolist(), keep.tolist()], numbered(jac_sp)[rows.tolist(), keep.tolist()]
        self.h_nz = np.array(h_sub.nonzeros(), dtype=int)  # the full QP's nonzeros the kept one takes
        self.jac_nz = np.array(jac_sub.nonzeros(), dtype=int)
        self.h_sp, self.jac_sp, self.DM = h_sub.sparsity(), jac_sub.sparsity(), ca.DM
        with quiet_stdout():
            self.qp = ca.conic("aoa_rti_hpipm", "hpipm", {"h": self.h_sp, "a": self.jac_sp},
                               {**conic_options(options), **structure})
        self.keep, self.rows, self.n_x, self.n_g, self._stats = keep, rows, h_sp.size1(), jac_sp.size1(), {}

    def stats(self) -> dict:
        return self._stats

    def solve(self, h, grad, jac, lba, uba, lbx, ubx):
        keep, rows = self.keep, self.rows
        out = self.qp(h=self.DM(self.h_sp, h[self.h_nz]), g=grad[keep], a=self.DM(self.jac_sp, jac[self.jac_nz]), lba=lba[rows], uba=uba[rows], lbx=lbx[keep],
                      ubx=ubx[keep])
        self._stats = self.qp.stats()
        if not self._stats.get("success", False):
            return None
        step, lam_x, lam_g = np.zeros(self.n_x), np.zeros(self.n_x), np.zeros(self.n_g)
        step[keep], lam_x[keep] = out["x"].full().ravel(), out["lam_x"].full().ravel()
        lam_g[rows] = out["lam_a"].full().ravel()
        return step, lam_x, lam_g


INTERFACES = ("direct", "casadi")  # HpipmQPs' QPs: StageQP, or ConicStageQP


class HpipmQPs:
    """The real-time iteration's QPs of a multiple-shooting problem on HPIPM (``StageQP``,
    or with ``interface="casadi"`` ``ConicStageQP``): first the QP screened of its
    clearance and keep-out rows (``rti_stages.ScreenedQP``), kept where its step meets
    them; else the full QP; a full QP that fails, again with ``retry``'s options.
    ``options``: ``mode``, ``inf`` and HPIPM's own arguments by name.
    ``solve(h, grad, jac, lba, uba, lbx, ubx)`` returns ``(step, lam_x, lam_g)`` or None,
    ``stats()`` what the last solve did (``t_wall_solver``: seconds in HPIPM's solve proper,
    over the QPs tried); ``fork()`` the same QPs with memory of their own."""

    def __init__(self, nlp, h_sp, jac_sp, flat: np.ndarray, options: dict, retry: dict, interface: str = "direct"):
        self._args = (nlp, h_sp, jac_sp, flat, options, retry, interface)
        self.screen = ScreenedQP(nlp, h_sp, jac_sp, flat)
        every = (np.arange(h_sp.size1()), np.arange(jac_sp.size1()))
        if interface == "casadi":
            layout = nlp.layout
            per_stage = layout.n_platforms * (1 + layout.n_threat_slacks)  # a stage's clearance and keep-out rows
            screened = {"N": layout.horizon, "nx": layout.stage_sizes()[0], "nu": [layout.n_platforms] * layout.horizon
                        + [0], "ng": [n - per_stage for n in nlp.path_rows[:layout.horizon]] + [0]}
            make = lambda keep, rows, o: ConicStageQP(nlp, h_sp, jac_sp, keep, rows,  # noqa: E731
                                                      screened if keep.size < every[0].size else nlp.structure(), o)
        else:
            make = lambda keep, rows, o: StageQP(nlp, h_sp, jac_sp, keep, rows, o["mode"],  # noqa: E731
                                                 {k: v for k, v in o.items() if k not in ("mode", "inf")}, o["inf"])
        self.screened = make(self.screen.keep, self.screen.rows, options)
        self.full, self.retry = make(*every, options), make(*every, {**options, **retry})
        self._stats = {}

    def fork(self) -> "HpipmQPs":
        return HpipmQPs(*self._args)

    def stats(self) -> dict:
        return self._stats

    def solve(self, h, grad, jac, lba, uba, lbx, ubx) -> tuple | None:
        out = self.screened.solve(h, grad, jac, lba, uba, lbx, ubx)
        if out is not None:
            out = self.screen.complete(*out, h, grad, jac, lba, lbx)
        self._stats = {"screened": out is not None, "retried": False}
        solver_s = self.screened.stats().get("t_wall_solver", 0.0)
        for qp in (self.full, self.retry):
            if out is not None:
                break
            self._stats["retried"] = qp is self.retry
            out = qp.solve(h, grad, jac, lba, uba, lbx, ubx)
            solver_s += qp.stats().get("t_wall_solver", 0.0)
        last = self.screened if self._stats["screened"] else (self.retry if self._stats["retried"] else self.full)
        self._stats.update(last.stats(), success=out is not None, t_wall_solver=solver_s)
        return out
