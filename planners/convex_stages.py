"""The convexified planner's ``qp`` model on the stage-structured problem, for the lifted
subproblem (``conic.LiftedLayout``): at the states lifted from a nominal plan, the
cost's gradient in the stage variables, each stage's curvature block convexified by the
real-time iteration's Riccati recursion (``rti_stages.StageRiccati``) and its factor, and
the linearised dynamics ``[A_j B_j]`` of each stage, all linear in H."""

from __future__ import annotations

import numpy as np

from .casadi_util import InPlace
from .rti_stages import StageRiccati, block_sparsity
from .stages import stage_problem


class LiftedLinearisation:
    """The lifted ``qp`` model's values at a nominal plan, built once per (scenario,
    options) on the stage-structured problem of ``spec`` (``stages.stage_problem``, its
    positions in units of one step, ``spec.step_m``, so that every lifted variable is
    about 1).

    At the states lifted from the headings (``HorizonNLP.complete_function``), with the
    gaps' multipliers of the adjoint recursion (``costates_function``, the path rows' set
    to zero, as ``convex_model.StageCurvature``), the Lagrangian's Hessian W (block
    diagonal, one block a stage) and the gaps' Jacobians go through ``StageRiccati``,
    whose stage blocks are positive semidefinite and equal W on the linearised dynamics
    up to the convexification of the reduced Hessian (unchanged where the recursion meets
    nothing indefinite).  ``n_curved``: the state entries the blocks hold (the positions,
    then the covariance entries; the last headings, read by the turn rows alone, are
    not); ``gap_pattern`` the entries of ``[A_j B_j]`` any stage holds."""

    def __init__(self, spec, cost):
        import casadi as ca

        self.unit_m = spec.step_m
        problem = stage_problem(spec, cost, self.unit_m)
        layout, x, g = problem.layout, problem.x, problem.g
        H, N = spec.horizon, spec.n_platforms
        h_sp, where, flat = block_sparsity(problem.n_x, problem.curvature_blocks())
        flat_nz = where[flat, flat]
        lam = ca.SX.sym("lam", problem.n_g)
        exact = ca.hessian(problem.cost + ca.dot(lam, g), x)[0]
        jac = ca.jacobian(g, x)
        self.riccati = riccati = StageRiccati(problem, h_sp, jac.sparsity(), flat_nz, exact.sparsity())
        # each stage block's variables (the curved entries of s_j, then the headings u_j)
        rows = np.array(h_sp.get_triplet()[0])
        stage_vars = rows[riccati.blocks[:, :, 0]]  # (H, block)
        self.n_curved = c = riccati.n_c
        offsets = stage_vars[0, :c] - layout.state(0).start
        assert np.array_equal(offsets[:2 * N], np.arange(2 * N))  # the positions first
        curved = [layout.state(j).start + offsets for j in range(1, H + 1)]
        selected = np.concatenate([layout.index("headings"), *curved])  # [d; z]
        self.gap_pattern = (riccati.gaps < jac.nnz()).any(axis=0)
        grad = ca.gradient(problem.cost, x)[selected.tolist()]
        hess = ca.project(exact, h_sp)
        full = ca.Function("lifted_inner", [x, problem.p, lam], [ca.vertcat(
            grad, ca.vertcat(*jac.nonzeros()), ca.vertcat(*hess.nonzeros()))])
        stacked = ca.MX.sym("stacked", H * N + problem.n_p)
        psi, p = stacked[:H * N], stacked[H * N:]
        lifted = problem.complete_function(psi, p)
        costates = problem.costates_function(lifted, p, ca.MX.zeros(problem.n_g))
        # the nominal states' curved entries (s_1..s_H): the scale of each stage's increments
        states = lifted[np.concatenate(curved).tolist()]
        self.full = InPlace(ca.Function("lifted_model", [stacked], [ca.vertcat(states, full(lifted, p, costates))]))
        # the gradient and the Jacobians alone: a subproblem that re-uses a step's curvature
        light = ca.Function("lifted_light_inner", [x, problem.p], [ca.vertcat(grad, ca.vertcat(*jac.nonzeros()))])
        self.light = InPlace(ca.Function("lifted_gradient", [stacked], [ca.vertcat(states, light(lifted, p))]))
        self.n_grad, self.n_jac, self.n_states = selected.size, jac.nnz(), H * c
        self.H, self.N, self.covariance = H, N, slice(2 * N, c)

    def __call__(self, psi: np.ndarray, params: np.ndarray, curvature=None) -> dict:
        """``grad`` (on ``[d; z]``), ``gap`` (H, n_curved, block), ``hess`` (H, block,
        block) and ``R`` (H, N, block; ``R_j' R_j`` is stage j's convexified block) at the
        headings ``psi`` (H*N); with ``curvature`` (a former call's ``(R, hess)``) those
        two are re-used and only the gradient and the dynamics computed."""
        stacked = np.concatenate([psi, params])
        flat = (self.full if curvature is None else self.light)(stacked)
        H, c = self.H, self.n_curved
        states, flat = flat[:self.n_states].reshape(H, c), flat[self.n_states:]
        n_grad, n_jac = self.n_grad, self.n_jac
        jac_nz = flat[n_grad:n_grad + n_jac]
        # z in units of each stage's own covariance (the positions' unit is fixed): the covariance
        # shrinks by orders of magnitude over a long horizon, and its curvature grows as much
        scale = np.ones((H + 1, c))
        scale[1:, self.covariance] = np.maximum(np.abs(states[:, self.covariance]).max(axis=1), 1e-12)[:, None]
        gap = -np.append(jac_nz, 0.0)[self.riccati.gaps]  # (H, c, block): rows s_{j+1}, columns (s_j, u_j)
        gap[:, :, :c] *= scale[:-1, None, :]
        gap /= scale[1:, :, None]
        grad = flat[:n_grad].copy()
        grad[self.H * self.N:] *= scale[1:].ravel()
        values = {"grad": grad, "gap": gap}
        if curvature is None:
            W = self.riccati.convexified(flat[n_grad + n_jac:], jac_nz)[self.riccati.blocks]
            stage_scale = np.concatenate([scale[:-1], np.ones((H, self.N))], axis=1)  # (H, block)
            curvature = stage_factors(W * stage_scale[:, :, None] * stage_scale[:, None, :], c)
        values["R"], values["hess"] = curvature
        return values


def stage_factors(W: np.ndarray, n_curved: int) -> tuple[np.ndarray, np.ndarray]:
    """``(R, R' R)`` of the stage blocks ``W`` (H, block, block), each
    ``[[Sb' Rt^-1 Sb, Sb'], [Sb, Rt]]`` with ``Rt`` (its heading block, the last N rows
    and columns) positive definite: ``R_j = C_j^-1 [Sb_j, Rt_j]`` with ``C_j C_j' = Rt_j``
    (Cholesky), so ``R_j' R_j`` is the block (its state block ``Sb' Rt^-1 Sb`` to
    rounding), of rank N."""
    lower = W[:, n_curved:]  # (H, N, block): [Sb, Rt]
    C = np.linalg.cholesky(0.5 * (lower[:, :, n_curved:] + np.swapaxes(lower[:, :, n_curved:], 1, 2)))
    R = np.linalg.solve(C, lower)
    return R, np.matmul(np.swapaxes(R, 1, 2), R)
