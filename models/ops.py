"""Array namespaces that let one piece of mathematics run on NumPy and CasADi.

The covariance map, the bearing Jacobian, the noise model and the threat
penalty are each written once, as functions taking an ``ops`` namespace first.
``NUMPY`` evaluates them on (batched) arrays: matrices are the last two axes,
any leading axes are a batch.  ``casadi_ops()`` evaluates the same code on
CasADi symbols (SX or MX), so an optimiser can differentiate it exactly.

Only what the shared model needs is here; every function is elementwise or
works on the last two axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


@dataclass(frozen=True)
class Ops:
    """A minimal array namespace: the operations the shared model uses."""

    name: str
    matmul: Callable[[Any, Any], Any]
    transpose: Callable[[Any], Any]  # swap the last two axes
    solve: Callable[[Any, Any], Any]  # A^-1 B for symmetric positive definite A
    diag: Callable[[Any], Any]  # vector (..., n) -> diagonal matrix (..., n, n)
    columns: Callable[[list], Any]  # n vectors (..., m) -> matrix (..., m, n)
    sum_last: Callable[[Any], Any]  # sum over the last axis of a vector
    entry: Callable[[Any, int, int], Any]  # matrix entry (i, j) of (..., n, n)
    sqrt: Callable[[Any], Any]
    exp: Callable[[Any], Any]
    expm1: Callable[[Any], Any]  # exp(x) - 1, accurate for small x
    log: Callable[[Any], Any]
    power: Callable[[Any, float], Any]
    zeros_like: Callable[[Any], Any]
    eye: Callable[[int], Any]
    position_columns: Callable[[Any], Any]  # columns 0 and 2 (x, y) of (..., 4, 4)
    sym2: Callable[[Any, Any, Any], Any]  # (a, b, c) -> [[a, b], [b, c]], (..., 2, 2)


def _np_diag(v):
    n = v.shape[-1]
    return v[..., :, None] * np.eye(n)


NUMPY = Ops(
    name="numpy",
    matmul=np.matmul,
    transpose=lambda a: np.swapaxes(a, -1, -2),
    solve=np.linalg.solve,
    diag=_np_diag,
    columns=lambda cols: np.stack(cols, axis=-1),
    sum_last=lambda v: np.add.reduce(v, axis=-1),
    entry=lambda a, i, j: a[..., i, j],
    sqrt=np.sqrt,
    exp=np.exp,
    expm1=np.expm1,
    log=np.log,
    power=np.power,
    zeros_like=np.zeros_like,
    eye=np.eye,
    position_columns=lambda a: a[..., [0, 2]],
    sym2=lambda a, b, c: np.stack([np.stack([a, b], axis=-1), np.stack([b, c], axis=-1)], axis=-2),
)


def casadi_ops() -> Ops:
    """The CasADi namespace (imported here, so numpy-only users never load it).

    Vectors are CasADi column vectors (n x 1); matrices are n x m.
    """
    import casadi as ca

    return Ops(
        name="casadi",
        matmul=ca.mtimes,
        transpose=lambda a: a.T,
        solve=lambda a, b: ca.solve(a, b),
        diag=ca.diag,
        columns=lambda cols: ca.horzcat(*cols),
        sum_last=ca.sum1,
        entry=lambda a, i, j: a[i, j],
        sqrt=ca.sqrt,
        exp=ca.exp,
        expm1=ca.expm1,
        log=ca.log,
        power=lambda a, p: a**p,
        zeros_like=lambda a: ca.DM.zeros(*a.shape) if isinstance(a, ca.DM) else 0 * a,
        eye=lambda n: ca.DM.eye(n),
        position_columns=lambda a: a[:, [0, 2]],
        sym2=lambda a, b, c: ca.blockcat([[a, b], [b, c]]),
    )
