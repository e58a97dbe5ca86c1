"""Equilibrium solves of a chain model: continuation from the unloaded equilibrium, simplified and damped
Newton on the KKT system.

The unknowns are ``x = [q; lambda]`` (n + n_c) and the equations ``[K q - B_q u - F_g - A^T lambda; e(q)]
= 0`` (paper, eqs. 13, 15). The Jacobian comes from autograd, batched over samples. A sample counts as
converged only when both ``||E_phys||`` and ``||e||`` of the paper's residual (eq. 18) are below ``tol``.
"""

from __future__ import annotations

import math
import warnings
import weakref
from dataclasses import dataclass

import torch

from .guesses import initial_guess
from .newton import newton_batched

__all__ = ["EquilibriumSolution", "solve_equilibrium", "newton_batched", "kkt_jacobian", "reference_equilibrium",
           "ReferenceEquilibrium", "jacobian_model", "check_subset"]

_F64 = torch.float64


@dataclass
class EquilibriumSolution:
    """Result of :func:`solve_equilibrium`, one entry per input (leading dims of u).

    Attributes: q (..., n) coordinates; lam (..., n_c) reaction wrenches; converged (...) bool;
    E_phys_norm, e_norm (...) the residual norms of eq. (18) at q; iterations (...) Newton steps used;
    u (..., n_u) the inputs; tensions (..., T_d) [N] of the displacement-driven tendons (models with
    such tendons, :mod:`ccrlib.solve.displacement`; None otherwise).
    """

    q: torch.Tensor
    lam: torch.Tensor
    converged: torch.Tensor
    E_phys_norm: torch.Tensor
    e_norm: torch.Tensor
    iterations: torch.Tensor
    u: torch.Tensor | None = None
    tensions: torch.Tensor | None = None


def kkt_jacobian(model, q: torch.Tensor, lam: torch.Tensor, u: torch.Tensor, chunk: int = 512) -> torch.Tensor:
    """Exact Jacobian of the KKT residual w.r.t. x = [q; lambda], by reverse-mode autograd.

    q (B, n), lam (B, n_c), u (B, n_u) -> (B, n + n_c, n + n_c); in chunks of ``chunk`` samples.
    """
    n, N = model.n, model.n + model.n_c
    out = []
    for i in range(0, len(q), chunk):
        x = torch.cat([q[i:i + chunk], lam[i:i + chunk]], dim=-1).detach().requires_grad_(True)
        with torch.enable_grad():
            F = model.kkt_block(x[:, :n], x[:, n:], u[i:i + chunk])
            eye = torch.eye(N, dtype=_F64)[:, None, :].expand(N, len(x), N)
            (J,) = torch.autograd.grad(F, x, eye, is_grads_batched=True)
        out.append(J.permute(1, 0, 2))
    return torch.cat(out)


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
        q, lam, _, _ = _newton_exact(model, q_start, None, u0, 1e-13, 50)
        E = model.residual_batched(q, u0)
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
        A = model.state(q).A[0]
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

    The equilibria come from the first-order prediction refined with J_0 (exact Newton for any that
    contract slowly). The q-columns are forward differences of one batched KKT evaluation (about
    1e-8 relative error, far below the interpolation error of 1e-5, and a fraction of the cost of
    autograd Jacobians); the lambda-columns are exact: d/dlambda [-f - A^T lambda; e] = [-A^T; 0].
    """
    n, nc = model.n, model.n_c
    u = _table_nodes(model)
    B = len(u)
    x = _predict(model, ref, ref.x.expand(B, n + nc), ref.u.expand(B, model.n_u), u, ref.lu)
    x, norm, _, _, _, _, _ = _chord(model, x, u, ref.lu, 1e-12, 50)
    bad = norm > 1e-12
    if bad.any():
        idx = bad.nonzero()[:, 0]
        q, lam, norm_i, _ = _newton_exact(model, x[idx, :n], x[idx, n:], u[idx], 1e-12, 50)
        x[idx] = torch.cat([q, lam], dim=-1)
        norm[idx] = norm_i
    bad = norm > 1e-12
    if bad.any():                   # far from the reference (large or unusual inputs): load stepping
        idx = bad.nonzero()[:, 0]
        x[idx], norm[idx] = _load_stepping(model, ref, u[idx], 1e-12, 50)
    if not bool((norm < 1e-9).all()):
        raise RuntimeError("the equilibria of the Jacobian table's nodes did not converge")
    q, lam = x[:, :n], x[:, n:]
    with torch.no_grad():
        st = model.state_block(q)
        step = h * torch.clamp(q.abs(), min=1.0)                                   # (B, n)
        qp = (q[:, None, :] + torch.diag_embed(step)).reshape(-1, n)               # (B n, n)
        Fp = model.kkt_block(qp, lam.repeat_interleave(n, 0), u.repeat_interleave(n, 0))
        F0 = model.kkt_block(q, lam, u)
        dq = (Fp.reshape(B, n, n + nc) - F0[:, None, :]) / step[..., None]          # (B, n, N): rows = d/dq_j
    J = torch.zeros(B, n + nc, n + nc, dtype=_F64)
    J[:, :, :n] = dq.transpose(-1, -2)
    J[:, :n, n:] = -st.A.transpose(-1, -2)
    return J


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


def _jacobian_lu(model, u: torch.Tensor) -> tuple:
    """LU factors for the simplified Newton steps at inputs u (B, n_u): one per input from the
    Jacobian table, or the reference Jacobian's one (shared) where the model has no table."""
    J = jacobian_model(model, u)
    return reference_equilibrium(model).lu if J is None else torch.linalg.lu_factor(J)


def _load_stepping(model, ref: ReferenceEquilibrium, u: torch.Tensor, tol: float, max_iter: int,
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
        x = _predict(model, ref, x, u_prev, u_k, ref.lu)
        q, lam, norm, _ = _newton_exact(model, x[:, :n], x[:, n:], u_k, tol, max_iter)
        x = torch.cat([q, lam], dim=-1)
        u_prev = u_k
    return x, norm


def _tension_force(model, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """B_q(q) u, the tendons' generalised force (the part of the KKT residual that u drives)."""
    return model.actuation_block(q, u)


def _least_squares_multipliers(model, q, u):
    st = model.state_block(q)
    f = model.force_block(st, u)
    return -torch.linalg.solve(st.A @ st.A.transpose(-1, -2), (st.A @ f[..., None]))[..., 0]


def _kkt_with_residual_block(model, q, lam, u):
    """The KKT residual and E_phys at once: [K q - B_q u - F_g - A^T lam; e(q); E_phys(q)], (B, 2 n + n_c).

    The same operations as ``model.kkt_block`` and ``model.residual_block``, sharing one state, so
    each solver iteration also yields the paper's residual norms at its point (identical values).
    """
    st = model.state_block(q)
    f = model.force_block(st, u)
    r = -f - (st.A.transpose(-1, -2) @ lam[..., None])[..., 0]
    return torch.cat([r, st.e.expand(*r.shape[:-1], model.n_c), model.project(st.A, f)], dim=-1)


def _multiplier_block(model, q, u):
    """At q alone: the least-squares multipliers lam = -(A A^T)^-1 A f (those of
    ``_least_squares_multipliers``) with the KKT residual at (q, lam) and E_phys(q), from one state.
    Returns [r; e; E_phys; lam], (B, 2 n + 2 n_c)."""
    st = model.state_block(q)
    f = model.force_block(st, u)
    At = st.A.transpose(-1, -2)
    y = torch.linalg.solve(st.A @ At, (st.A @ f[..., None]))       # as in model.project
    E_phys = f - (At @ y)[..., 0]
    lam = -y[..., 0]
    r = -f - (At @ lam[..., None])[..., 0]
    return torch.cat([r, st.e.expand(*r.shape[:-1], model.n_c), E_phys, lam], dim=-1)


def _evaluate(model, key: str, block, *args) -> torch.Tensor:
    """``block(model, *args)`` without autograd; one input replays a TorchScript trace of it
    (``model.traced``: the same values as eager, a fraction of the dispatch cost)."""
    with torch.no_grad():
        if model.fast_single_input and len(args[0]) == 1:
            return model.traced(key, lambda *a: block(model, *a), *args)
        c = model.batch_block
        if len(args[0]) > c:
            # In the blocks of model.residual_batched: the same shapes give the same rounding.
            return torch.cat([block(model, *(a[i:i + c] for a in args)) for i in range(0, len(args[0]), c)])
        return block(model, *args)


def _split(out: torch.Tensor, n: int, nc: int):
    """KKT residual F (B, n + n_c) and the norms ||E_phys||, ||e|| (B,) from an evaluation."""
    F = out[:, :n + nc]
    E_norm = torch.linalg.vector_norm(out[:, n + nc:2 * n + nc], dim=-1)
    return F, E_norm, torch.linalg.vector_norm(out[:, n:n + nc], dim=-1)


def _lu_solve(lu: tuple, F: torch.Tensor) -> torch.Tensor:
    """J^-1 F for F (B, N) with one shared LU (N, N) or one LU per sample (B, N, N)."""
    if lu[0].ndim == 2:
        return torch.linalg.lu_solve(*lu, F.T).T
    return torch.linalg.lu_solve(*lu, F[..., None])[..., 0]


def _predict(model, ref, x_from, u_from, u, lu):
    """First-order (implicit-function) step from equilibria x_from (B, N) at u_from (B, n_u) to u (B, n_u):
    J dx = [B_q(q_from) (u - u_from); 0], J given by its LU ``lu`` (shared or per sample)."""
    n, nc = model.n, model.n_c
    with torch.no_grad():
        q_from = x_from[..., :n]
        rhs = torch.cat([_tension_force(model, q_from, u) - _tension_force(model, q_from, u_from),
                         torch.zeros(len(u), nc, dtype=_F64)], dim=-1)
        return x_from + _lu_solve(lu, rhs)


def _newton_exact(model, q0, lam0, u, tol, max_iter):
    """Damped Newton with exact (autograd) Jacobians on the KKT system; batched. Returns q, lam, ||F||, iters."""
    n = model.n
    with torch.no_grad():
        lam0 = _least_squares_multipliers(model, q0, u) if lam0 is None else lam0

    def kkt(x, idx):
        return model.kkt_block(x[:, :n], x[:, n:], u[idx])

    x, norm, iters = newton_batched(kkt, torch.cat([q0, lam0], dim=-1), tol, max_iter)
    return x[:, :n], x[:, n:], norm, iters


def _chord(model, x, u, lu, tol, max_iter, progress=None, start=None):
    """Simplified Newton: x <- x - J^-1 F(x) with fixed Jacobians J (LU ``lu``: one for all samples,
    or one per sample, e.g. from :func:`jacobian_model`).

    The fixed point is the exact KKT solution; J only sets the contraction rate. A sample leaves
    when ||F|| <= tol, or is flagged slow when an iteration reduces ||F|| by less than half (its x
    stays at the last accepted point). Each evaluation also gives ||E_phys|| and ||e|| (eq. 18) at
    its point, so they need no separate check. ``start``: an evaluation (B, >= 2 n + n_c) at x
    already made (e.g. by ``_multiplier_block``). x (B, N) may be updated in place.
    While every sample is active the whole batch is evaluated at once (no gathers); later, only the
    active ones. Returns x, ||F||, iterations, slow (bool), ||E_phys||, ||e||, all at the returned
    x, and whether a sample's last accepted evaluation was of a subset (bool).
    """
    n, nc = model.n, model.n_c
    B = len(x)
    iters = torch.zeros(B, dtype=torch.long)
    slow = torch.zeros(B, dtype=torch.bool)
    subset = torch.zeros(B, dtype=torch.bool)
    with torch.no_grad():
        if start is None:
            start = _evaluate(model, "solver-kkt", _kkt_with_residual_block, x[:, :n], x[:, n:], u)
        F, Ep, en = _split(start, n, nc)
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
            Fn, Ep_n, en_n = _split(_evaluate(model, "solver-kkt", _kkt_with_residual_block,
                                              xn[:, :n], xn[:, n:], u[idx]), n, nc)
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


def solve_equilibrium(model, u, q0=None, tol: float = 1e-10, max_iter: int = 50, progress: bool = False,
                      warn: bool = True) -> EquilibriumSolution:
    """Equilibrium configurations for inputs u, batched: Newton on the KKT system.

    Args:
        model: a :class:`~ccrlib.model.chain.ChainModel` (any description).
        u: inputs (..., n_u); an empty batch gives an empty solution of the same shapes.
        q0: initial guesses (..., n) with the batch shape of u, or one (n,) for all, or an
            :class:`EquilibriumSolution` to warm-start from (a first-order step from its q, lambda
            and u). Default: continuation from the model's unloaded equilibrium. A q start (e.g.
            a network's prediction) gets the least-squares multipliers of the projected equation
            at it. An error about q0 names it.
        tol: acceptance threshold on both ||E_phys|| and ||e|| (eq. 18).
        max_iter: iteration budget of each stage.
        progress: show a progress bar.
        warn: warn when samples do not converge.

    Without q0, every input starts from the first-order (implicit-function) prediction
    ``x(u) = x_0 + J^-1 [B_q (u - u_0); 0]`` around the unloaded equilibrium x_0 (at u_0, zero
    clipped into the input ranges; :func:`reference_equilibrium`); a warm start from an
    EquilibriumSolution takes the same step from its equilibrium. Every start is refined by
    simplified-Newton steps with a fixed Jacobian per input, interpolated from the model's cached
    table of exact KKT Jacobians (:func:`jacobian_model`; the predictions use the one at the
    midpoint of the step; models with more than ``TABLE_MAX_INPUTS`` inputs use x_0's Jacobian).
    They converge to the exact solution, in one to three steps on the paper's input range.
    Samples that contract slowly get damped Newton with their own exact
    (autograd) Jacobians; samples that still fail are retried from the model's initial guess
    (:func:`ccrlib.solve.guesses.initial_guess`, the arch for the paper's platform), from the nearest
    converged input's solution, and by load stepping from x_0.
    A sample counts as converged only when both residual norms at the returned q are below tol;
    the norms returned are those at the returned q and lambda.

    A model with displacement-driven tendons (:class:`~ccrlib.model.displacement.DisplacementDrivenModel`)
    is solved by :func:`ccrlib.solve.displacement.solve_displacement` (strokes in, tensions out).

    When u requires grad, the returned q is a differentiable function of u (implicit differentiation
    of the KKT system, :mod:`ccrlib.solve.sensitivity`): ``torch.autograd`` gives d(f(q))/du, and
    markers computed from q are differentiable too. The explicit dq/du is
    :func:`ccrlib.solve.sensitivity.equilibrium_sensitivity`.
    """
    from tqdm.auto import tqdm

    from ..model.displacement import DisplacementDrivenModel

    if isinstance(model, DisplacementDrivenModel):     # strokes in: the tensions are unknowns too
        from .displacement import solve_displacement
        return solve_displacement(model, u, q0=q0, tol=tol, max_iter=max_iter, progress=progress, warn=warn)
    u = model.check_u(u)
    u_grad = u if (u.requires_grad and torch.is_grad_enabled()) else None
    u = u.detach()
    batch = u.shape[:-1]
    n, nc = model.n, model.n_c
    if isinstance(q0, EquilibriumSolution):
        _check_start(q0.q, batch, "q0 (EquilibriumSolution)")
    elif q0 is not None:
        q0 = model.check_q(q0, "q0")
        _check_start(q0, batch, "q0")
    nu = model.n_u
    u_flat = u.reshape(math.prod(batch), nu)
    B = len(u_flat)
    if B == 0:                      # an empty batch: empty results of the shapes of a non-empty one
        return EquilibriumSolution(u.new_empty((*batch, n)), u.new_empty((*batch, nc)),
                                   torch.zeros(batch, dtype=torch.bool), u.new_empty(batch), u.new_empty(batch),
                                   torch.zeros(batch, dtype=torch.long), u)
    bar = tqdm(total=B, desc="equilibria", unit="input", disable=not progress, leave=False)
    newton_tol = 0.1 * tol      # on the KKT norm, which bounds both ||E_phys|| and ||e||
    ref = reference_equilibrium(model)
    lu = _jacobian_lu(model, u_flat)
    start = None
    if q0 is None:
        u_ref = ref.u.expand(B, nu)
        mid = _jacobian_lu(model, 0.5 * (u_flat + u_ref))
        x = _predict(model, ref, ref.x.expand(B, n + nc), u_ref, u_flat, mid)
    elif isinstance(q0, EquilibriumSolution):
        x_from = torch.cat([q0.q.expand(*batch, n).reshape(B, n), q0.lam.expand(*batch, nc).reshape(B, nc)], -1)
        if q0.u is None:
            x = x_from.clone()
        else:
            u_from = q0.u.expand(*batch, nu).reshape(len(u_flat), nu)
            mid = _jacobian_lu(model, 0.5 * (u_flat + u_from))
            x = _predict(model, ref, x_from, u_from, u_flat, mid)
    else:
        q_start = q0.expand(*batch, n).reshape(B, n)
        # One evaluation gives the least-squares multipliers and the residuals at (q, lambda).
        start = _evaluate(model, "solver-multipliers", _multiplier_block, q_start, u_flat)
        x = torch.cat([q_start, start[:, 2 * n + nc:]], dim=-1)
    bar.set_postfix_str("simplified Newton")
    x, norm, iters, slow, Ep, en, subset = _chord(model, x, u_flat, lu, newton_tol, max_iter, bar, start)
    redo = norm > newton_tol
    bar.set_postfix_str("Newton")
    if redo.any():
        idx = redo.nonzero()[:, 0]
        q, lam, _, it = _newton_exact(model, x[idx, :n], x[idx, n:], u_flat[idx], newton_tol, max_iter)
        x[idx] = torch.cat([q, lam], dim=-1)
        iters[idx] += it
        Ep[idx], en[idx] = check_subset(model, x[idx], u_flat[idx])
        subset[idx] = len(idx) < B
        bar.update(len(idx))
    if subset.any():
        # Norms from evaluations of a part of the batch can differ from those of the whole batch in
        # the last bits (the kernels depend on the batch size): recompute them as model.residual
        # does, so that they are reproducible from the returned q.
        Ep, en = check_subset(model, x, u_flat)

    converged = (Ep < tol) & (en < tol)
    # Retries: from the model's initial guess (the arch for the paper's platform), from the solution
    # of the nearest converged input, then by load stepping from the unloaded equilibrium.
    for attempt in ("initial guess", "neighbour", "load stepping"):
        bad = ~converged
        if not bad.any() or max_iter == 0 or (attempt == "neighbour" and not converged.any()):
            continue
        bar.set_postfix_str(f"retry: {attempt}")
        idx = bad.nonzero()[:, 0]
        if attempt == "load stepping":
            xi, _ = _load_stepping(model, ref, u_flat[idx], newton_tol, max_iter)
            it = torch.zeros(len(idx), dtype=torch.long)
        else:
            if attempt == "initial guess":
                q_start = initial_guess(model).expand(len(idx), n)
            else:
                good = converged.nonzero()[:, 0]
                nearest = good[torch.cdist(u_flat[idx], u_flat[good]).argmin(dim=1)]
                q_start = x[nearest, :n]
            q, lam, _, it = _newton_exact(model, q_start, None, u_flat[idx], newton_tol, max_iter)
            xi = torch.cat([q, lam], dim=-1)
        Ep_i, en_i = check_subset(model, xi, u_flat[idx])
        better = (Ep_i < tol) & (en_i < tol)
        x[idx[better]] = xi[better]
        iters[idx] += it
        if better.any():
            Ep, en = check_subset(model, x, u_flat)
        converged = (Ep < tol) & (en < tol)
    bar.close()
    if warn and not converged.all():
        warnings.warn(f"solve_equilibrium: {int((~converged).sum())} of {B} samples did not converge to "
                      f"tol={tol:g}; see EquilibriumSolution.converged", RuntimeWarning, stacklevel=2)
    q_out, lam_out = x[:, :n].reshape(*batch, n), x[:, n:].reshape(*batch, nc)
    if u_grad is not None:          # q as a differentiable function of u (implicit differentiation)
        from .sensitivity import differentiable

        q_out = differentiable(model, q_out, lam_out, u_grad)
    return EquilibriumSolution(q_out, lam_out, converged.reshape(batch), Ep.reshape(batch), en.reshape(batch),
                               iters.reshape(batch), u)


def _check_start(q0: torch.Tensor, batch: tuple, name: str) -> None:
    """A start must be one configuration (n,) or have the batch shape of u."""
    if q0.ndim > 1 and q0.shape[:-1] != tuple(batch):
        raise ValueError(f"{name} has batch shape {tuple(q0.shape[:-1])}, but u has {tuple(batch)}; "
                         "give one start (n,) or one per input")


def check_subset(model, x, u):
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
            E = model.residual(xf[0, :n], uf[0])[None] if len(xf) == 1 else model.residual_batched(xf[:, :n], uf)
        Ep[ok], en[ok] = torch.linalg.vector_norm(E[:, :n], dim=-1), torch.linalg.vector_norm(E[:, n:], dim=-1)
    return Ep, en


