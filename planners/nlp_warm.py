"""The start of every ``planners.nlp`` solve: the previous plan and its multipliers shifted
by one step (the lifted states rolled out from the shifted headings, the gaps' multipliers
the costates there), or the horizon planners' shared first guess when there is none, and
on the steps that ask for it the start search's plan from there (``planners.nlp_search``).
Knows the problem only through its ``HorizonNLP``."""

from __future__ import annotations

import numpy as np

from .base import PlanRequest
from .heading_plans import anchor, clamp_plan, shift_plan
from .horizon import SHIFTED_PLAN
from .horizon_nlp import HorizonNLP
from .nlp_search import StartSearch

SEARCHED = ", searched"  # a start's name in the diagnostics when the start search replaced it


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


def initial_guess(nlp: HorizonNLP, previous, request: PlanRequest, params: np.ndarray, turn_limit_rad: float | None,
                  first_guess, search: StartSearch | None = None):
    """``(x0, lam_x, lam_g, source)`` of one solve of ``nlp``: ``previous`` (psi (H, N),
    lam_x, lam_g of the last solve) shifted by one step (``shifted_plan``, and the
    multipliers by ``nlp.shifted_multipliers``), else ``first_guess(request)``'s plan with
    zero multipliers; with a ``search``, its plan from there instead where that lowers the
    exact merit (``source`` then ends in ``SEARCHED``; the multipliers stay).  In single
    shooting the slacks start at zero; the lifted problem starts at the states that follow
    the headings (its dynamics met exactly) and the gaps' multipliers the path rows' imply
    there (``nlp.costates``)."""
    if previous is not None:
        psi, prev_lam_x, prev_lam_g = previous
        lam_x, lam_g = nlp.shifted_multipliers(prev_lam_x, prev_lam_g)
        psi, source = shifted_plan(psi, request, turn_limit_rad), SHIFTED_PLAN
    else:
        lam_x, lam_g = np.zeros(nlp.n_x), np.zeros(nlp.n_g)
        psi, source = first_guess(request)
    if search is not None:
        found = search.search(psi, request.headings_rad, params, nlp.spec.turn_limit_rad)
        if found.merit < found.start_merit:
            psi, source = found.psi, source + SEARCHED
    if nlp.layout is None:
        x0 = np.zeros(nlp.n_x)
        x0[nlp.heading_index] = np.ravel(psi)
    else:
        x0 = nlp.complete(psi, params)
        lam_g = nlp.costates(x0, params, lam_g)
    return x0, lam_x, lam_g, source
