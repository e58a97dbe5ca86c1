"""The KKT machinery of the equilibrium solves: the unloaded reference equilibrium and its table of
KKT Jacobians, first-order predictions, simplified and exact Newton, load stepping, residual norms.

The unknowns are ``x = [q; lambda]`` (n + n_c) and the equations ``F(x, u) = [K q - B_q u - F_g -
A^T lambda; e(q)] = 0`` (paper, eqs. 13, 15); every value and Jacobian comes from the model's one
evaluation entry (:meth:`ccrlib.model.contract.StaticModel.evaluate`), which traces and batches.
Everything here works on flat batches: x (B, n + n_c), u (B, n_u).
"""

from __future__ import annotations

import math
import warnings
import weakref
from dataclasses import dataclass

import numpy as np
import torch

from .guesses import initial_guess
from .newton import newton_batched

__all__ = ["ReferenceEquilibrium", "TABLE_MAX_INPUTS", "reference_equilibrium", "kkt_jacobian", "jacobian_model",
           "jacobian_factors", "predict", "newton_exact", "simplified_newton", "load_stepping", "residual_norms"]

_F64 = torch.float64


def kkt_jacobian(model, q: torch.Tensor, lam: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Exact Jacobian of the KKT residual w.r.t. x = [q; lambda] (the model's, by autograd).

    q (B, n), lam (B, n_c), u (B, n_u) -> (B, n + n_c, n + n_c).
    """
    return model.evaluate(q, u, lam, kkt_jacobian=True).kkt_jacobian


@dataclass
class ReferenceEquilibrium:
    """The unloaded equilibrium of a model and its KKT Jacobian: the origin of the continuation.

    ``u`` is the reference input: zero, clipped into the description's input ranges. Also, where it
    applies (at most ``TABLE_MAX_INPUTS`` inputs, all with finite ranges), a table of KKT Jacobians at
    the equilibria of the inputs {lo, mid, hi}^n_u of the input ranges, interpolated multilinearly by
    :func:`jacobian_model`: a per-input Jacobian for the simplified Newton steps, about 1e-5 from the
    exact one on the paper's input range (J_0 alone: 1e-2).
    """

    x: torch.Tensor          # (n + n_c,)
    u: torch.Tensor          # (n_u,)
    jacobian: torch.Tensor   # (n + n_c, n + n_c)
    lu: tuple
    table: torch.Tensor | None = None    # (3^n_u, n + n_c, n + n_c), nodes in itertools.product order


TABLE_MAX_INPUTS = 5         # 3^5 = 243 table nodes at most
_REFERENCES: dict = {}       # (model type, description) -> ReferenceEquilibrium
# The same, by model object: hashing a description costs about 10 us, and a solve asks several times.
_BY_MODEL: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def reference_equilibrium(model) -> ReferenceEquilibrium:
    """The model's unloaded equilibrium (from its initial guess, :func:`ccrlib.solve.guesses.initial_guess`),
    its exact KKT Jacobian and, where it applies, the Jacobian table of :func:`jacobian_model`; cached
    per description."""
    ref = _BY_MODEL.get(model)
    if ref is not None:
        return ref
    key = (type(model), model.description)
    if key not in _REFERENCES:
        u0 = torch.zeros(1, model.n_u, dtype=_F64).clamp(model.input_ranges[:, 0], model.input_ranges[:, 1])
        q_start = initial_guess(model)[None]
        _check_constraint_rank(model, q_start)
        q, lam, _, _ = newton_exact(model, q_start, None, u0, 1e-13, 50)
        E = model.residual(q, u0)
        if not bool((E.abs().max() < 1e-9)):
            raise RuntimeError(f"the unloaded equilibrium of {model.name!r} did not converge from its initial guess "
                               f"(max |E| = {float(E.abs().max()):.3g})")
        J = kkt_jacobian(model, q, lam, u0)[0]
        ref = ReferenceEquilibrium(torch.cat([q[0], lam[0]]), u0[0], J, torch.linalg.lu_factor(J))
        if _table_applies(model):
            try:
                ref.table = _jacobian_table(model, ref)
            except RuntimeError as exc:
                # Solves still work without it (the reference Jacobian for every input), more slowly.
                warnings.warn(f"{model.name!r}: no Jacobian table ({exc}); the solver uses the reference "
                              "Jacobian for every input", RuntimeWarning, stacklevel=2)
        _REFERENCES[key] = ref
    _BY_MODEL[model] = _REFERENCES[key]
    return _REFERENCES[key]


def _check_constraint_rank(model, q: torch.Tensor) -> None:
    """The connections must be independent at the start: a connection whose six equations add no
    rank to the constraint Jacobian makes the reactions non-unique and the KKT system singular."""
    if not model.n_c:
        return
    with torch.no_grad():
        A = model.evaluate(q, torch.zeros(model.n_u, dtype=_F64), constraint_jacobian=True).A[0]
    rank, names = 0, [c.name for c in model.description.connections]
    for i, name in enumerate(names):
        r = int(torch.linalg.matrix_rank(A[:6 * (i + 1)]))
        if r < 6 * (i + 1) and r - rank < 6:
            raise ValueError(f"platform {model.name!r}: connection {name!r} is redundant or degenerate at the "
                             f"initial guess (its six equations add {r - rank} to the rank of the constraint "
                             "Jacobian); the reaction wrenches would not be unique")
        rank = r


def _table_applies(model) -> bool:
    return 1 <= model.n_u <= TABLE_MAX_INPUTS and bool(torch.isfinite(model.input_ranges).all())


def _input_box(model) -> tuple[torch.Tensor, torch.Tensor]:
    """Centre and half-width (n_u,) of the model's input ranges."""
    lo, hi = model.input_ranges[:, 0], model.input_ranges[:, 1]
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def _table_nodes(model) -> torch.Tensor:
    """The 3^n_u inputs {lo, mid, hi}^n_u of the Jacobian table, (3^n_u, n_u), last input fastest."""
    c, a = _input_box(model)
    levels = [torch.stack([c[k] - a[k], c[k], c[k] + a[k]]) for k in range(model.n_u)]
    return torch.cartesian_prod(*levels).reshape(-1, model.n_u)


def _jacobian_table(model, ref: ReferenceEquilibrium, h: float = 1e-7) -> torch.Tensor:
    """KKT Jacobians at the equilibria of the table's nodes, (3^n_u, N, N), N = n + n_c.

    With compiled statics (``model.prepare()``), the exact Jacobians of the compiled model at
    equilibria found by its exact Newton, node by node (some 50 ms for the paper's 81 nodes);
    otherwise, as follows.

    The equilibria come from the first-order prediction refined with J_0 (exact Newton for any that
    contract slowly). The q-columns are forward differences of one batched KKT evaluation (about
    1e-8 relative error, far below the interpolation error of 1e-5, and a fraction of the cost of
    autograd Jacobians); the lambda-columns are exact: d/dlambda [-f - A^T lambda; e] = [-A^T; 0].
    """
    if getattr(model, "compiled", None) is not None and model.compiled.kkt_fn is not None:
        table = _compiled_jacobian_table(model, ref)
        if table is not None:
            return table
    n, nc = model.n, model.n_c
    u = _table_nodes(model)
    B = len(u)
    x = predict(model, ref, ref.x.expand(B, n + nc), ref.u.expand(B, model.n_u), u, ref.lu)
    x, norm, _, _, _, _, _ = simplified_newton(model, x, u, ref.lu, 1e-12, 50)
    bad = norm > 1e-12
    if bad.any():
        idx = bad.nonzero()[:, 0]
        q, lam, norm_i, _ = newton_exact(model, x[idx, :n], x[idx, n:], u[idx], 1e-12, 50)
        x[idx] = torch.cat([q, lam], dim=-1)
        norm[idx] = norm_i
    bad = norm > 1e-12
    if bad.any():                   # far from the reference (large or unusual inputs): load stepping
        idx = bad.nonzero()[:, 0]
        x[idx], norm[idx] = load_stepping(model, ref, u[idx], 1e-12, 50)
    if not bool((norm < 1e-9).all()):
        raise RuntimeError("the equilibria of the Jacobian table's nodes did not converge")
    q, lam = x[:, :n], x[:, n:]
    with torch.no_grad():
        step = h * torch.clamp(q.abs(), min=1.0)                                   # (B, n)
        qp = (q[:, None, :] + torch.diag_embed(step)).reshape(-1, n)               # (B n, n)
        Fp = model.evaluate(qp, u.repeat_interleave(n, 0), lam.repeat_interleave(n, 0), check=False).kkt
        ev = model.evaluate(q, u, lam, constraint_jacobian=True, check=False)
        dq = (Fp.reshape(B, n, n + nc) - ev.kkt[:, None, :]) / step[..., None]      # (B, n, N): rows = d/dq_j
    J = torch.zeros(B, n + nc, n + nc, dtype=_F64)
    J[:, :, :n] = dq.transpose(-1, -2)
    J[:, :n, n:] = -ev.A.transpose(-1, -2)
    return J


def _compiled_jacobian_table(model, ref: ReferenceEquilibrium, tol: float = 1e-12, max_iter: int = 30):
    """The table from the compiled model (exact Newton from the first-order prediction of each node,
    exact Jacobians at the equilibria); None if a node does not converge (the torch path then builds it)."""
    import scipy.linalg  # here: importing it costs 50 ms, which a model that is not prepared need not pay
    c, n = model.compiled, model.n
    lu0 = scipy.linalg.lu_factor(ref.jacobian.numpy())
    x0, u0 = ref.x.numpy(), ref.u.numpy()
    F0 = c.kkt(x0[:n], x0[n:], u0)[0]
    out = []
    for u in _table_nodes(model).numpy():
        F, J, _ = c.kkt(x0[:n], x0[n:], u)
        x = x0 - scipy.linalg.lu_solve(lu0, F - F0)        # the first-order prediction: J0 dx = -(F(u) - F(u0))
        for _ in range(max_iter):
            F, J, _ = c.kkt(x[:n], x[n:], u)
            if not np.linalg.norm(F) > tol:
                break
            x = x - np.linalg.solve(J, F)
        else:
            return None
        if not np.isfinite(J).all():
            return None
        out.append(J)
    return torch.from_numpy(np.stack(out))


def jacobian_model(model, u: torch.Tensor) -> torch.Tensor | None:
    """Approximate KKT Jacobians at the equilibria of inputs u: multilinear interpolation in u of
    the model's Jacobian table. u (B, n_u) -> (B, N, N), N = n + n_c; None where the model has no
    table (more than ``TABLE_MAX_INPUTS`` inputs, or unbounded ones).

    Inputs outside the input ranges use the nearest point of the box. Only the rate of the simplified
    Newton steps depends on it: their fixed point is the exact KKT solution.
    """
    ref = reference_equilibrium(model)
    if ref.table is None:
        return None
    c, a = _input_box(model)
    t = (torch.minimum(torch.maximum(u, model.input_ranges[:, 0]), model.input_ranges[:, 1]) - c) / a
    w = torch.stack([torch.relu(-t), 1 - t.abs(), torch.relu(t)], dim=-1)         # (B, n_u, 3) hat weights
    W = w[:, 0, :]
    for k in range(1, model.n_u):
        W = W[..., None] * w[:, k].reshape(len(u), *([1] * k), 3)
    W = W.reshape(len(u), -1)                                                     # (B, 3^n_u)
    N = ref.table.shape[-1]
    return (W @ ref.table.reshape(len(ref.table), N * N)).reshape(len(u), N, N)


def jacobian_factors(model, u: torch.Tensor) -> tuple:
    """LU factors for the simplified Newton steps at inputs u (B, n_u): one per input from the
    Jacobian table, or the reference Jacobian's one (shared) where the model has no table."""
    J = jacobian_model(model, u)
    return reference_equilibrium(model).lu if J is None else torch.linalg.lu_factor(J)


def load_stepping(model, ref: ReferenceEquilibrium, u: torch.Tensor, tol: float, max_iter: int,
                   steps: int = 8):
    """Equilibria at inputs u (B, n_u) by continuation from the reference: the inputs go from the
    reference's to u in ``steps`` equal stages, each solved by damped Newton (exact Jacobians) from a
    first-order prediction off the previous stage. Returns x (B, n + n_c) and ||F|| (B,)."""
    n = model.n
    B = len(u)
    x = ref.x.expand(B, -1).clone()
    u_prev = ref.u.expand(B, model.n_u)
    norm = torch.full((B,), math.inf, dtype=_F64)
    for k in range(1, steps + 1):
        u_k = u_prev + (u - ref.u) / steps if k < steps else u
        x = predict(model, ref, x, u_prev, u_k, ref.lu)
        q, lam, norm, _ = newton_exact(model, x[:, :n], x[:, n:], u_k, tol, max_iter)
        x = torch.cat([q, lam], dim=-1)
        u_prev = u_k
    return x, norm


def _norms(ev) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """KKT residual F (B, n + n_c) and the norms ||E_phys||, ||e|| (B,) of an evaluation."""
    return ev.kkt, torch.linalg.vector_norm(ev.E_phys, dim=-1), torch.linalg.vector_norm(ev.e, dim=-1)


def _lu_solve(lu: tuple, F: torch.Tensor) -> torch.Tensor:
    """J^-1 F for F (B, N) with one shared LU (N, N) or one LU per sample (B, N, N)."""
    if lu[0].ndim == 2:
        return torch.linalg.lu_solve(*lu, F.T).T
    return torch.linalg.lu_solve(*lu, F[..., None])[..., 0]


def predict(model, ref, x_from, u_from, u, lu):
    """First-order (implicit-function) step from equilibria x_from (B, N) at u_from (B, n_u) to u (B, n_u):
    J dx = [B_q(q_from) (u - u_from); 0], J given by its LU ``lu`` (shared or per sample)."""
    n, nc = model.n, model.n_c
    with torch.no_grad():
        q_from = x_from[..., :n]
        # The solver's own float64 tensors: no argument checks (they cost as much as the step).
        tau = model.actuation_force(q_from, u, check=False) - model.actuation_force(q_from, u_from, check=False)
        rhs = torch.cat([tau, torch.zeros(len(u), nc, dtype=_F64)], dim=-1)
        return x_from + _lu_solve(lu, rhs)


def newton_exact(model, q0, lam0, u, tol, max_iter):
    """Damped Newton with the model's exact Jacobians on the KKT system; batched. Returns q, lam, ||F||, iters.
    lam0 None: the least-squares reactions at q0."""
    n = model.n
    with torch.no_grad():
        lam0 = model.evaluate(q0, u, multipliers=True, check=False).lam if lam0 is None else lam0

    def kkt(x, idx):
        return model.evaluate(x[:, :n], u[idx], x[:, n:], check=False).kkt

    def kkt_and_jacobian(x, idx):
        ev = model.evaluate(x[:, :n], u[idx], x[:, n:], kkt_jacobian=True, check=False)
        return ev.kkt, ev.kkt_jacobian

    x, norm, iters = newton_batched(kkt, torch.cat([q0, lam0], dim=-1), tol, max_iter, jacobian=kkt_and_jacobian)
    return x[:, :n], x[:, n:], norm, iters


def simplified_newton(model, x, u, lu, tol, max_iter, progress=None, start=None):
    """Simplified Newton: x <- x - J^-1 F(x) with fixed Jacobians J (LU ``lu``: one for all samples,
    or one per sample, e.g. from :func:`jacobian_model`).

    The fixed point is the exact KKT solution; J only sets the contraction rate. A sample leaves
    when ||F|| <= tol, or is flagged slow when an iteration reduces ||F|| by less than half (its x
    stays at the last accepted point). Each evaluation also gives ||E_phys|| and ||e|| (eq. 18) at
    its point, so they need no separate check. ``start``: the model's evaluation (with ``kkt``) at x,
    if already made. x (B, N) may be updated in place.
    While every sample is active the whole batch is evaluated at once (no gathers); later, only the
    active ones. Returns x, ||F||, iterations, slow (bool), ||E_phys||, ||e||, all at the returned
    x, and whether a sample's last accepted evaluation was of a subset (bool).
    """
    n = model.n
    B = len(x)
    iters = torch.zeros(B, dtype=torch.long)
    slow = torch.zeros(B, dtype=torch.bool)
    subset = torch.zeros(B, dtype=torch.bool)
    with torch.no_grad():
        if start is None:
            start = model.evaluate(x[:, :n], u, x[:, n:], check=False)
        F, Ep, en = _norms(start)
        norm = torch.linalg.vector_norm(F, dim=-1)
        if progress is not None:
            progress.update(int((norm <= tol).sum()))
        per_sample = lu[0].ndim == 3
        for _ in range(max_iter):
            active = (norm > tol) & ~slow
            if not active.any():
                break
            if bool(active.all()):              # the common case, and always for one input: no gathers
                idx, lu_a, Fa = slice(None), lu, F
            else:
                idx = active.nonzero()[:, 0]
                lu_a = (lu[0][idx], lu[1][idx]) if per_sample else lu
                Fa = F[idx]
            xn = x[idx] - _lu_solve(lu_a, Fa)
            Fn, Ep_n, en_n = _norms(model.evaluate(xn[:, :n], u[idx], xn[:, n:], check=False))
            nn = torch.linalg.vector_norm(Fn, dim=-1)
            ok = torch.isfinite(nn) & (nn < 0.5 * norm[idx])
            if isinstance(idx, slice) and bool(ok.all()):
                x, F, norm, Ep, en = xn, Fn, nn, Ep_n, en_n
                iters += 1
            else:
                idx = torch.arange(B)[idx]
                take = idx[ok]
                x[take], F[take], norm[take], Ep[take], en[take] = xn[ok], Fn[ok], nn[ok], Ep_n[ok], en_n[ok]
                iters[take] += 1
                slow[idx[~ok]] = True
                subset[take] = len(idx) < B
            if progress is not None:
                progress.update(int((nn[ok] <= tol).sum()))
    return x, norm, iters, slow, Ep, en, subset


def residual_norms(model, x, u):
    """||E_phys|| and ||e|| of the paper's residual at x = [q; lambda] (B, n + n_c). Returns two (B,).

    A sample whose x is not finite (a diverged iteration) gets infinite norms: it has not converged.
    """
    n = model.n
    ok = torch.isfinite(x).all(dim=-1)
    Ep = torch.full((len(x),), math.inf, dtype=_F64)
    en = torch.full((len(x),), math.inf, dtype=_F64)
    if ok.any():
        xf, uf = (x, u) if bool(ok.all()) else (x[ok], u[ok])
        with torch.no_grad():
            ev = model.evaluate(xf[:, :n], uf, check=False)
        Ep[ok], en[ok] = torch.linalg.vector_norm(ev.E_phys, dim=-1), torch.linalg.vector_norm(ev.e, dim=-1)
    return Ep, en


