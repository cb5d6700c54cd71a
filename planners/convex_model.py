"""The convexified planner's model of the horizon problem about a nominal plan: the exact
cost and its derivatives (CasADi; the ``qp`` model's Hessian on the stage-structured
problem of ``planners.stages``), and from them the values of the conic subproblem's
parameters (``planners.conic``): tangent half-planes of the clearance and threat
circles, the clipped Hessian's factor, and the SDP model's information terms
(``planners.convex_sdp``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.covariance import position_information
from models.ops import casadi_ops

from .casadi_util import InPlace
from .convex_sdp import information, position_coordinates, schur_position
from .convex_stages import LiftedLinearisation
from .horizon_nlp import single_shooting_problem
from .stages import stage_problem


# the qp model's Hessian is computed on the stage-structured problem from this horizon on
# (below it CasADi's Hessian of the rolled-out cost is the cheaper; docs/performance.md)
STAGE_CURVATURE_FROM = 8


class Linearisation:
    """CasADi Functions of the exact horizon cost, built once per (scenario, options).

    The cost is the single-shooting problem's (``horizon_nlp.single_shooting_problem`` of
    ``spec``: ``HorizonNLP.cost``, the shared cost model's stage values, summed over the
    horizon or the last one, scaled as ``nlp``'s, plus eq. 26 when threats are soft),
    and its parameters that problem's (``spec.parameter_vector``).
    ``cost(psi, params) -> (J, positions)`` is that cost and the positions p_{k+1..k+H}
    as (H, N, 2) flattened; ``linearise`` gives what the model needs at a nominal plan:
    for ``qp`` the gradient and Hessian of J and the Jacobian of the positions (from
    ``STAGE_CURVATURE_FROM`` steps on by ``StageCurvature``: the same derivatives,
    computed on the stage-structured problem), and ``gradient`` the first and last of
    them alone; for the lifted subproblem (``form="lifted"``, ``qp`` only) a
    ``convex_stages.LiftedLinearisation``; for ``sdp`` the position information of each stage
    (``position_information``), its Jacobian, the soft threat term's gradient and
    Hessian, and the Jacobian of the positions.
    """

    def __init__(self, spec, cost, model: str, form: str = "condensed"):
        import casadi as ca

        ops = casadi_ops()
        H = spec.horizon
        nlp = single_shooting_problem(spec, cost)
        psi, params, J, positions = nlp.headings, nlp.p, nlp.cost, nlp.positions
        self.cost = _Stacked("convex_cost", psi, params, [J, positions])
        if form == "lifted":  # the qp model on the stages: convex_stages
            self.linearise = LiftedLinearisation(spec, cost)
            return

        if model == "qp":
            if H >= STAGE_CURVATURE_FROM:
                self.linearise = StageCurvature(spec, cost)
            else:
                hess, grad = ca.hessian(J, psi)
                self.linearise = _Stacked("convex_linearise", psi, params, [grad, hess, ca.jacobian(positions, psi)])
            # the gradient and the positions' Jacobian alone: a subproblem that re-uses a Hessian
            self.gradient = _Stacked("convex_gradient", psi, params, [ca.gradient(J, psi),
                                                                      ca.jacobian(positions, psi)])
            return
        information, x = [], nlp.params.target_mean
        for j in range(H):  # H and R at the predicted target F^j x_{k|k}, as horizon_stages
            x = ca.mtimes(cost.F, x)
            information.extend(position_information(ops, x[0], x[2], *nlp.positions_at(j), cost.sigma_rad,
                                                    cost.gamma))
        m = ca.vertcat(*information)  # (Mxx, Mxy, Myy) of each stage, 3H
        threat_hess, threat_grad = ca.hessian(nlp.threat_term, psi)
        outputs = [m, ca.jacobian(m, psi), threat_grad, threat_hess, ca.jacobian(positions, psi)]
        self.linearise = _Stacked("convex_linearise", psi, params, outputs)


class StageCurvature:
    """The ``qp`` model's derivatives at headings ``psi`` (H*N): ``(grad, hess, jac_pos)``,
    the gradient and the exact Hessian of ``Linearisation``'s cost J in the headings and
    the Jacobian of the positions p_{k+1..k+H}, computed on the stage-structured problem
    of the same spec (``planners.stages.stage_problem``: its ``cost``, the objective
    without the slacks), whose Lagrangian's Hessian is block diagonal, one block per
    stage ``(s_j, u_j)``.

    At the states lifted from ``psi`` (``HorizonNLP.complete_function``) J is the stage
    problem's cost, the gaps ``s_{j+1} = step(s_j, u_j)`` defining the states; with the
    gaps' multipliers of the adjoint recursion (``costates_function``, the path rows' set
    to zero) the reduced Hessian ``Z' W Z`` (``W`` the Lagrangian's Hessian in the stage
    variables, ``Z = dx/dpsi`` the states' sensitivities by the forward recursion
    ``Z_{j+1} = A_j Z_j + B_j`` through the gaps' Jacobians) is the Hessian of J, and
    ``Z' grad J`` its gradient: the chain rule, so equal to CasADi's Hessian of the
    rolled-out cost up to rounding, at a cost linear in H (that one grows as H^2 or
    worse).  The slacks do not enter J or the gaps, so their rows of Z are zero."""

    def __init__(self, spec, cost):
        import casadi as ca

        H, N = spec.horizon, spec.n_platforms
        problem = stage_problem(spec, cost)
        lift, costates = problem.complete_function, problem.costates_function
        layout, x, g = problem.layout, problem.x, problem.g
        ns, bs = layout.n_state, layout.n_state + layout.n_control  # a stage block: (s_j, u_j)
        assert all(layout.state(j).start == j * bs for j in range(H + 1))  # blocks contiguous in x
        lam = ca.SX.sym("lam", g.shape[0])
        W = ca.hessian(problem.cost + ca.dot(lam, g), x)[0]
        gap = problem.rows["gap"].reshape(H, ns)
        outputs = [ca.gradient(problem.cost, x)]
        for j in range(H + 1):  # W's diagonal blocks (the last, s_H alone); A_j, B_j; column-major
            block = slice(j * bs, min((j + 1) * bs, layout.size))
            outputs.append(ca.vec(ca.densify(W[block, block])))
            if j < H:
                g_j = g[gap[j].tolist()]
                outputs += [ca.vec(ca.densify(-ca.jacobian(g_j, x[layout.state(j)]))),
                            ca.vec(ca.densify(-ca.jacobian(g_j, x[layout.headings(j)])))]
        inner = ca.Function("convex_stage_curvature", [x, problem.p, lam], [ca.vertcat(*outputs)])
        n_p = problem.p.shape[0]
        stacked = ca.MX.sym("stacked", H * N + n_p)
        psi, p = stacked[:H * N], stacked[H * N:]
        lifted = lift(psi, p)
        self.function = InPlace(ca.Function("convex_curvature", [stacked], [
            inner(lifted, p, costates(lifted, p, ca.MX.zeros(g.shape[0])))]))
        self.H, self.N, self.ns, self.bs, self.size = H, N, ns, bs, layout.size
        # the identity of each stage's headings in Z (block j, row, column)
        j, i = np.divmod(np.arange(H * N), N)
        self.identity = j, layout.headings(0).start + i, j * N + i

    def __call__(self, psi, params) -> list[np.ndarray]:
        H, N, ns, bs = self.H, self.N, self.ns, self.bs
        n = H * N
        flat = self.function(np.concatenate([psi, params]))
        grad_f = np.zeros((H + 1) * bs)  # f's gradient in the stage variables, the last block padded
        grad_f[:self.size] = flat[:self.size]
        W = np.zeros((H + 1, bs, bs))
        A, B = np.empty((H, ns, ns)), np.empty((H, ns, N))
        at = self.size
        for j in range(H + 1):
            rows = bs if j < H else ns
            W[j, :rows, :rows] = flat[at:at + rows * rows].reshape(rows, rows, order="F")
            at += rows * rows
            if j < H:
                A[j] = flat[at:at + ns * ns].reshape(ns, ns, order="F")
                B[j] = flat[at + ns * ns:at + ns * ns + ns * N].reshape(ns, N, order="F")
                at += ns * ns + ns * N
        Z = np.zeros((H + 1, bs, n))  # dx/dpsi stage by stage; s_0 is fixed by the parameters
        Z[self.identity] = 1.0
        for j in range(H):
            Z[j + 1, :ns] = A[j] @ Z[j, :ns]
            Z[j + 1, :ns, j * N:(j + 1) * N] += B[j]
        WZ = np.matmul(W, Z).reshape(-1, n)
        Z = Z.reshape(-1, n)
        positions = Z.reshape(H + 1, bs, n)[1:, :2 * N].reshape(-1, n)
        # einsum's own loop: OpenBLAS's gemv too runs on several threads from 9,216 entries
        return [np.einsum("ij,i->j", Z, grad_f), unthreaded_matmul(Z.T, WZ), positions]


# OpenBLAS computes a product of 2^19 multiply-adds (m n k) or more on several threads (its
# gemm: one thread per 2^18 of them), and those stall for milliseconds when other processes
# keep the cores busy (docs/performance.md)
UNTHREADED_PRODUCT = 1 << 19


def unthreaded_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` in column blocks of ``b`` small enough for OpenBLAS to compute each on
    the calling thread (``UNTHREADED_PRODUCT``); ``a @ b`` up to rounding."""
    m, k = a.shape
    width = max(1, (UNTHREADED_PRODUCT - 1) // max(1, m * k))
    if width >= b.shape[1]:
        return a @ b
    return np.hstack([a @ b[:, i:i + width] for i in range(0, b.shape[1], width)])


class _Stacked:
    """A CasADi function of ``(psi, params)`` evaluated in place on NumPy buffers: one
    stacked input, its outputs densified into one vector (each array that crosses from
    NumPy into CasADi, or back, costs tens of microseconds); called like the Function,
    it returns the outputs as NumPy arrays of their shapes."""

    def __init__(self, name, psi, params, outputs):
        import casadi as ca

        self.n_psi = psi.shape[0]
        stacked = ca.MX.sym("stacked", self.n_psi + params.shape[0])
        inner = ca.Function(f"{name}_inner", [psi, params], outputs)
        results = inner(stacked[:self.n_psi], stacked[self.n_psi:])
        self.shapes = [o.shape for o in outputs]
        self.cut = np.cumsum([0] + [rows * cols for rows, cols in self.shapes])
        self.function = InPlace(ca.Function(name, [stacked], [ca.vertcat(*[ca.vec(ca.densify(r)) for r in results])]))

    def __call__(self, psi, params) -> list[np.ndarray]:
        flat = self.function(np.concatenate([psi, params]))
        return [flat[a:b].reshape(shape, order="F") for (a, b), shape in zip(zip(self.cut, self.cut[1:]), self.shapes)]


@dataclass
class Nominal:
    """A plan's exact values: headings (H, N), scaled merit, positions (H, N, 2), and its
    largest clearance (or hard-threat) violation relative to the radius."""

    psi: np.ndarray
    merit: float
    positions: np.ndarray
    violation: float


class StepModel:
    """The exact model of one planning step of the convexified planner: the request's
    parameters (``spec.parameter_vector``), its clearance centres and circles (the spec's
    radii, stage by stage, and its keep-out circles), and on them ``evaluate`` (a plan's
    exact merit) and ``linearise`` (the subproblem's values at a nominal plan), on the
    problem's ``lin`` (``Linearisation``) and ``layout`` (``conic.Layout``)."""

    def __init__(self, lin: Linearisation, layout, spec, request):
        self.lin, self.layout, self.spec, self.request = lin, layout, spec, request
        self.params = spec.parameter_vector(request)
        self.centres = spec.clearance_centres(request)  # (H, 2)
        self.radii = spec.clearance_radii_m()[:, None]  # (H, 1): d_min's (under "chance" the least radius)
        self.threat_circles = [(circle.centre_m, circle.radius_m) for circle in spec.keep_out_circles]

    def circles(self, positions) -> list:
        """The circles a plan's positions (H, N, 2) keep out of, as ``(centre, radius)``: the
        clearance circles' centres (H, 1, 2) and radii ((H, 1); under the scenario's chance
        clearance (H, N), each platform's own radius at its position, ``spec.clearance_radii_m``),
        then each keep-out circle's (2,) and number."""
        radii = self.spec.clearance_radii_m(self.request, positions) if self.spec.chance else self.radii
        return [(self.centres[:, None, :], radii), *self.threat_circles]

    def evaluate(self, psi: np.ndarray) -> Nominal:
        """The exact scaled merit of headings ``psi`` (H, N): the cost plus the exact penalty
        on the violation of each circle (distance / radius, ``circles``)."""
        J, positions = self.lin.cost(psi.ravel(), self.params)
        positions = np.asarray(positions).reshape(psi.shape[0], psi.shape[1], 2)
        gaps = [1.0 - np.linalg.norm(positions - c, axis=-1) / rho for c, rho in self.circles(positions)]
        violation = float(sum(np.maximum(g, 0.0).sum() for g in gaps))
        merit = float(J[0, 0]) + self.spec.slack_weight * violation
        if not np.isfinite(merit):
            raise RuntimeError("non-finite cost")
        return Nominal(psi, merit, positions, float(max(np.maximum(g, 0.0).max() for g in gaps)))

    def linearise(self, current: Nominal, radius: float, curvature=None) -> tuple[dict, float]:
        """The subproblem's values at the nominal plan ``current`` (``Layout.value_shapes``)
        with the trust region ``radius``, and the model's value at ``d = 0`` (for the
        predicted decrease); ``curvature``: the qp model's ``(R, hess)`` to use instead of
        the Hessian at ``current`` (the gradient is still the one at ``current``), or None."""
        spec, layout, request, params = self.spec, self.layout, self.request, self.params
        turn = np.diff(np.vstack([request.headings_rad, current.psi]), axis=0).ravel()
        if layout.form == "lifted":
            return self._lifted_values(current, turn, radius, curvature)
        H, N = spec.horizon, spec.n_platforms
        n = H * N
        if curvature is not None:
            grad, jac = self.lin.gradient(current.psi.ravel(), params)
            out = [grad, None, jac]
        else:
            out = [np.asarray(v) for v in self.lin.linearise(current.psi.ravel(), params)]
        positions, jac = current.positions, out[-1].reshape(H, N, 2, n)
        (centres, radii), *threats = self.circles(positions)
        A, b = half_planes(positions, jac, centres, radii)
        values = {"turn0": turn, "radius": radius, "A_clear": A, "b_clear": b, **self._bend(radii)}
        model0 = spec.slack_weight * np.maximum(1.0 - b, 0.0).sum()
        if threats:
            planes = [half_planes(positions, jac, c, rho) for c, rho in threats]
            # rows ordered (step, platform, threat), as the subproblem's bend_threat
            planes = [np.stack(x, axis=1).reshape(-1, *x[0].shape[1:]) for x in zip(*planes)]
            values["A_threat"], values["b_threat"] = planes
            model0 += spec.slack_weight * np.maximum(1.0 - planes[1], 0.0).sum()
        if layout.model == "qp":
            grad, hess = out[:2]
        else:
            grad, hess, model0 = out[2], out[3], model0 + self._information_values(values, out[0], out[1])
        if layout.quadratic:  # qp: the cost's model; sdp: the soft threat term's
            if curvature is None:
                R = psd_factor(hess)
                curvature = R, unthreaded_matmul(R.T, R)
            values["grad"], (values["R"], values["hess"]) = grad.ravel(), curvature
        return values, model0

    def _bend(self, radii) -> dict:
        """Under the chance clearance, ``bend_clear``: each clearance row's tightening
        coefficient ``(v T / 2) / r`` with ``r`` its radius at the nominal point (held over
        the subproblem, as the half-plane's: the exact positions are judged with their own)."""
        return {"bend_clear": (self.layout.half_step_m / radii).ravel()} if self.spec.chance else {}

    def _lifted_values(self, current: Nominal, turn, radius: float, curvature) -> tuple[dict, float]:
        """``linearise`` for the lifted subproblem (``conic.LiftedLayout``): the stage
        model's values (``convex_stages.LiftedLinearisation``) and the half-planes on the
        position increments, in units of the lifted positions."""
        lin, spec = self.lin.linearise, self.spec
        values = {"turn0": turn, "radius": radius, **lin(current.psi.ravel(), self.params, curvature)}
        (centres, radii), *threats = self.circles(current.positions)
        values.update(self._bend(radii))
        model0 = 0.0
        for name, planes in (("clear", [tangents(current.positions, centres, radii)]),
                             ("threat", [tangents(current.positions, c, rho) for c, rho in threats])):
            if not planes:
                continue
            # rows ordered (step, platform[, threat]), as the subproblem's
            a, b = (np.stack(x, axis=2).reshape(-1, *x[0].shape[2:]) for x in zip(*planes))
            values[f"a_{name}"], values[f"b_{name}"] = a * lin.unit_m, b
            model0 += spec.slack_weight * np.maximum(1.0 - b, 0.0).sum()
        return values, model0

    def _information_values(self, values: dict, m, dm) -> float:
        """The sdp model's values (``S``, ``C``, ``B``; with ``logdet`` ``C``, ``B`` and
        ``stage_weight``) put in ``values`` from the stages' information ``m`` and its
        Jacobian ``dm``; the model's value at ``d = 0``."""
        spec, layout = self.spec, self.layout
        H, n = spec.horizon, spec.n_headings
        scale = float(spec.parameters.read(self.params, "tracking_scale"))  # the tracking term's divisor
        S, C, B, G = information(self.request, scale, H, m.reshape(H, 3), dm.reshape(H, 3, n))
        S, C, B, G = (x[layout.stages] for x in (S, C, B, G))  # the objective's stages
        k = len(layout.stages)
        if layout.logdet:
            C, B = position_coordinates(G, C, B)
            values.update(C=C.reshape(4 * k, 4), B=B.reshape(16 * k, n), stage_weight=1.0 / scale)
            return -sum(np.linalg.slogdet(schur_position(c))[1] for c in C) / scale
        values.update(S=S.reshape(2 * k, 4), C=C.reshape(4 * k, 4), B=B.reshape(16 * k, n))
        return sum(np.trace(s @ np.linalg.solve(c, s.T)) for s, c in zip(S, C))


def tangents(positions, center, rho):
    """``(a, b)`` with ``a . dp + b >= 1`` the half-plane tangent to the circle of radius
    ``rho`` (a number, or (H, 1): one a step) around ``center`` at the radial projection
    of each nominal point (positions (H, N, 2)), ``dp`` the point's move: ``a`` the unit
    normal over ``rho`` (H, N, 2), ``b`` the distance over ``rho`` (H, N)."""
    offset = positions - center
    dist = np.linalg.norm(offset, axis=-1)
    rho = np.asarray(rho)
    return offset / (dist * rho)[..., None], dist / rho


def half_planes(positions, jac, center, rho):
    """``A d + b >= 1``: the ``tangents`` half-planes with the positions linear in the
    increments (``jac``: (H, N, 2, H*N)), rows (step, platform)."""
    a, b = tangents(positions, center, rho)
    A = np.einsum("hnc,hncl->hnl", a, jac)
    return A.reshape(-1, jac.shape[-1]), b.ravel()


def psd_factor(hess: np.ndarray) -> np.ndarray:
    """``R`` with ``R' R`` the symmetric ``hess`` with its negative eigenvalues set to zero."""
    import scipy.linalg

    # scipy's LAPACK: numpy's eigh is many times slower here when other processes keep the cores busy
    eigenvalues, vectors = scipy.linalg.eigh(0.5 * (hess + hess.T), check_finite=False)
    return np.sqrt(np.maximum(eigenvalues, 0.0))[:, None] * vectors.T
