"""The start of every ``planners.nlp`` solve: the previous plan and its multipliers shifted
by one step (the lifted states rolled out from the shifted headings, the gaps' multipliers
the costates there), or the horizon planners' shared first guess when there is none.
Knows the problem only through its sizes, its layout and its ``complete``/``costates``."""

from __future__ import annotations

import numpy as np

from .base import PlanRequest
from .horizon import SHIFTED_PLAN, anchor, clamp_plan, shift_blocks, shift_plan
from .stages import shift_stage_multipliers


def shifted_plan(psi: np.ndarray, request: PlanRequest, turn_limit_rad: float | None) -> np.ndarray:
    """The previous plan one step on, anchored at the last headings; with a
    ``turn_limit_rad`` (a real-time iteration) also turn-clamped (``clamp_plan``) to it.
    A real-time iteration's line search moves along the QP step from this point, and the
    turn bounds are linear in the headings, so a start within them keeps every step
    length within them; a replayed or disturbed request starts the shifted plan off the
    limits, and steps shorter than one then left a turn up to 2.5 times the limit."""
    if turn_limit_rad is None:
        return anchor(shift_plan(psi), request.headings_rad)
    return clamp_plan(shift_plan(psi), request.headings_rad, turn_limit_rad)


def initial_guess(problem, previous, request: PlanRequest, params: np.ndarray, turn_limit_rad: float | None,
                  first_guess):
    """``(x0, lam_x, lam_g, source)`` of one solve of ``problem`` (an ``nlp._NlpProblem``):
    ``previous`` (psi (H, N), lam_x, lam_g of the last solve) shifted by one step
    (``shifted_plan``), else ``first_guess(request)``'s plan with zero multipliers."""
    H, N = problem.H, problem.N
    lam_x = np.zeros(problem.n_x)
    lam_g = np.zeros(problem.n_g)
    if previous is not None:
        psi, prev_lam_x, prev_lam_g = previous
        if problem.stage is None:
            lam_x[:] = shift_blocks(prev_lam_x, H, N)  # headings, then each block of slacks
            lam_g[:] = shift_blocks(prev_lam_g, H, N)
        else:  # states, controls, gaps and path rows, each by its stage blocks
            lam_x[:], lam_g[:] = shift_stage_multipliers(problem.stage, prev_lam_x, prev_lam_g)
        psi, source = shifted_plan(psi, request, turn_limit_rad), SHIFTED_PLAN
    else:
        psi, source = first_guess(request)
    if problem.stage is None:
        x0 = np.concatenate([psi.ravel(), np.zeros(problem.n_x - H * N)])
    else:  # the lifted states rolled out from the headings (dynamics met exactly), and
        # the gaps' multipliers that the path rows' imply there
        x0 = problem.complete(psi, params)
        lam_g = problem.costates(x0, params, lam_g)
    return x0, lam_x, lam_g, source
