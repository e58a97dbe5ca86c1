"""One input on a model whose statics are compiled (``model.prepare()``): the first steps of
:func:`ccrlib.solve.tension_driven.solve_tension_driven` in NumPy, without torch.

The same continuation: the first-order prediction from the unloaded equilibrium with the
interpolated KKT Jacobian at the midpoint of the step, then simplified-Newton steps with the
interpolated Jacobian at the input (:func:`ccrlib.solve.kkt.jacobian_model`), each evaluated by
the compiled model. A warm start (an ``EquilibriumSolution``) goes straight to the simplified
steps: the first of them is the prediction from its equilibrium, with the Jacobian at the input
for the one at the midpoint (the steps are short; it saves two evaluations). Where the general
path would leave the simplified steps (an iteration that does not halve the KKT norm, or the
budget spent), this gives up and the general path solves the input from the start, so the result
is always the general path's or one that meets the same acceptance test (both residual norms of
eq. 18 below tol at the returned q). A q start (not a solution) is left to the general path.

Why: with the residual compiled, a warm solve of the paper's platform costs some 50 us of
arithmetic, and torch's operations around it (interpolation, LU, norms, bookkeeping) cost 1.5 ms;
here they are a few NumPy and SciPy calls.
"""

from __future__ import annotations

import weakref

import numpy as np
import torch

from .kkt import reference_equilibrium
from .solution import EquilibriumSolution

__all__ = ["solve_single_compiled"]

_F64 = torch.float64
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class _Prepared:
    """The NumPy copies of a model's reference equilibrium and Jacobian table."""

    def __init__(self, model):
        # LAPACK's LU through SciPy's raw wrappers: some 3 us a call at these sizes, against 20 us for
        # scipy.linalg.lu_factor's checks and 40 us for torch's. Imported here: importing SciPy's
        # linalg costs 50 ms that a model without compiled statics need not pay.
        from scipy.linalg.lapack import dgetrf, dgetrs

        def lu_factor(J):
            lu, piv, info = dgetrf(J)
            return (lu, piv) if info == 0 else (np.full_like(lu, np.nan), piv)    # singular: NaN steps

        self.lu_factor = lu_factor
        self.lu_solve = lambda lu, b: dgetrs(lu[0], lu[1], b)[0]
        ref = reference_equilibrium(model)
        self.x0, self.u0 = ref.x.numpy(), ref.u.numpy()
        self.lo, self.hi = model.input_ranges[:, 0].numpy(), model.input_ranges[:, 1].numpy()
        self.centre, self.half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        N = len(self.x0)
        self.table = None if ref.table is None else ref.table.reshape(len(ref.table), N * N).numpy()
        self.lu0 = self.lu_factor(ref.jacobian.numpy())
        self.N = N
        self.F0 = None          # the KKT residual's first n entries at the reference, once needed

    def factors(self, u: np.ndarray):
        """LU of the interpolated KKT Jacobian at u (n_u,) (kkt.jacobian_model's multilinear weights)."""
        if self.table is None:
            return self.lu0
        t = (np.minimum(np.maximum(u, self.lo), self.hi) - self.centre) / self.half
        W = np.ones(1)
        for tk in t:            # last input fastest, as the table's nodes
            W = np.multiply.outer(W, [max(-tk, 0.0), 1.0 - abs(tk), max(tk, 0.0)]).ravel()
        return self.lu_factor((W @ self.table).reshape(self.N, self.N))


def solve_single_compiled(model, u: torch.Tensor, q0, tol: float, max_iter: int) -> EquilibriumSolution | None:
    """The equilibrium at one input u (n_u,) or (1, n_u) of a model with ``model.compiled``, or None
    where the general path must solve it (no compiled statics, a q start, a slow contraction).
    ``q0``: None or an EquilibriumSolution of one input (a warm start)."""
    c = getattr(model, "compiled", None)
    if c is None or not (q0 is None or isinstance(q0, EquilibriumSolution)):
        return None
    prep = _CACHE.get(model)
    if prep is None:
        prep = _CACHE[model] = _Prepared(model)
    n, nc = model.n, model.n_c
    where = c.fields(True)
    kkt, Ep, e = where["kkt"], where["E_phys"], where["e"]
    ui = u.reshape(-1).numpy()
    if q0 is None:
        x_from, u_from = prep.x0, prep.u0
    else:
        if q0.q.numel() != n or q0.lam.numel() != nc:
            return None
        x_from = np.concatenate([q0.q.reshape(-1).numpy(), q0.lam.reshape(-1).numpy()])
    if q0 is None:
        # The first-order prediction x0 + J_mid^-1 [B_q(q0) (u - u0); 0], from the difference of the KKT
        # residuals at x0 (those at u0 are cached).
        at = slice(kkt.start, kkt.start + n)
        if prep.F0 is None:
            prep.F0 = c.evaluation(x_from[:n], u_from, x_from[n:])[at]
        tau = prep.F0 - c.evaluation(x_from[:n], ui, x_from[n:])[at]
        x = x_from + prep.lu_solve(prep.factors(0.5 * (ui + u_from)), np.concatenate([tau, np.zeros(nc)]))
    else:
        # A warm start is near: its first simplified step is the prediction, with J(u) for J_mid.
        x = x_from.copy()
    lu = prep.factors(ui)
    newton_tol = 0.1 * tol
    out = c.evaluation(x[:n], ui, x[n:])
    norm, iters = np.linalg.norm(out[kkt]), 0
    while not norm <= newton_tol:
        if iters == max_iter:
            return None
        xn = x - prep.lu_solve(lu, out[kkt])
        on = c.evaluation(xn[:n], ui, xn[n:])
        nn = np.linalg.norm(on[kkt])
        if not nn < 0.5 * norm:                 # slow (or NaN): the general path takes over
            return None
        x, out, norm, iters = xn, on, nn, iters + 1
    Ep_norm, e_norm = np.linalg.norm(out[Ep]), np.linalg.norm(out[e])
    if not (Ep_norm < tol and e_norm < tol):
        return None
    batch = u.shape[:-1]
    return EquilibriumSolution(torch.from_numpy(x[:n].copy()).reshape(*batch, n),
                               torch.from_numpy(x[n:].copy()).reshape(*batch, nc),
                               torch.ones(batch, dtype=torch.bool), torch.full(batch, float(Ep_norm), dtype=_F64),
                               torch.full(batch, float(e_norm), dtype=_F64),
                               torch.full(batch, iters, dtype=torch.long), u)
