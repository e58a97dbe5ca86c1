"""Equilibrium solves of the closed chain: the arch initial guess and a damped Newton on the KKT system.

The unknowns are ``x = [q; lambda]`` (n + n_c) and the equations ``[K q - B_q u - F_g - A^T lambda; e(q)]
= 0`` (paper, eqs. 13, 15). The Jacobian comes from autograd, batched over samples. A sample counts as
converged only when both ``||E_phys||`` and ``||e||`` of the paper's residual (eq. 18) are below ``tol``.
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass

import torch

from ..model.chain import _CHUNK
from ..model.lie import log_se3

__all__ = ["EquilibriumSolution", "arch_guess", "solve_equilibrium", "newton_batched", "kkt_jacobian",
           "reference_equilibrium", "jacobian_model", "solve_lm_baseline", "BaselineResult"]

_F64 = torch.float64


@dataclass
class EquilibriumSolution:
    """Result of :func:`solve_equilibrium`, one entry per input (leading dims of u).

    Attributes: q (..., n) coordinates; lam (..., n_c) reaction wrenches; converged (...) bool;
    E_phys_norm, e_norm (...) the residual norms of eq. (18) at q; iterations (...) Newton steps used;
    u (..., 4) the inputs [N].
    """

    q: torch.Tensor
    lam: torch.Tensor
    converged: torch.Tensor
    E_phys_norm: torch.Tensor
    e_norm: torch.Tensor
    iterations: torch.Tensor
    u: torch.Tensor | None = None


def _arch_angles(L: float, L_o: float, span: float) -> tuple[float, float]:
    """Tip angle of each constant-curvature arm and turning angle of the object that close the arch.

    Each arm turns by theta towards the other, reaching x = L (1 - cos theta) / theta; the object
    turns by phi = pi - 2 theta with chord 2 (L_o / phi) sin(phi / 2); their sum must equal the span.
    """
    def gap(th):
        phi = math.pi - 2 * th
        return 2 * L * (1 - math.cos(th)) / th + 2 * L_o / phi * math.sin(phi / 2) - span

    lo, hi = 1e-6, math.pi / 2 - 1e-6
    if gap(lo) * gap(hi) > 0:
        raise ValueError(f"no symmetric arch closes a span of {span} m with arms of {L} m and an "
                         f"object of {L_o} m")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gap(lo) * gap(mid) > 0 else (lo, mid)
    th = 0.5 * (lo + hi)
    return th, math.pi - 2 * th


def arch_guess(model) -> torch.Tensor:
    """The symmetric constant-curvature arch that closes the chain: an initial guess. Returns (n,).

    The arms bend in-plane about their local z by the same angle, the object continues the arc, and
    the free joint is placed on CR1's tip, so both connections close exactly up to the arc's shape.
    """
    p = model.params
    th, phi = _arch_angles(p.arm_length, p.object_length, p.base_separation)
    q = torch.zeros(model.n, dtype=_F64)
    kz = model.arm_basis.column("bend_z", 0)
    q[model.slices["CR1"].start + kz] = th
    q[model.slices["CR2"].start + kz] = th
    q[model.slices["obj"].start + model.object_basis.column("bend_z", 0)] = phi
    st = model.state(q, jacobian=False)
    q[model.slices["pose"]] = log_se3(st.g[0, model._tip[0]])
    return q


def newton_batched(fun, x0: torch.Tensor, tol: float = 1e-12, max_iter: int = 50,
                   max_backtracks: int = 30):
    """Damped Newton with backtracking on ||F||, batched over the samples of x0 (B, N).

    ``fun(x, idx)`` evaluates the residuals (len(idx), N) of the samples ``idx`` at ``x`` (len(idx), N);
    samples are independent. The Jacobian is computed by reverse-mode autograd with batched
    cotangents. A sample stops when ||F|| <= tol or when no step along the Newton direction reduces
    ||F||. Returns x (B, N), ||F(x)|| (B,), iterations (B,).
    """
    x = x0.clone()
    B, N = x.shape
    every = torch.arange(B)
    iters = torch.zeros(B, dtype=torch.long)
    stalled = torch.zeros(B, dtype=torch.bool)
    with torch.no_grad():
        norm = torch.linalg.vector_norm(fun(x, every), dim=-1)
    for _ in range(max_iter):
        active = (norm > tol) & ~stalled
        if not active.any():
            break
        idx = active.nonzero()[:, 0]
        xa = x[idx].detach().requires_grad_(True)
        with torch.enable_grad():
            F = fun(xa, idx)
            eye = torch.eye(N, dtype=_F64)[:, None, :].expand(N, len(idx), N)
            (J,) = torch.autograd.grad(F, xa, eye, is_grads_batched=True)
        J, F = J.permute(1, 0, 2), F.detach()
        dx = torch.nan_to_num(-(torch.linalg.pinv(J) @ F[..., None])[..., 0])
        alpha = torch.ones(len(idx), dtype=_F64)
        done = torch.zeros(len(idx), dtype=torch.bool)
        x0a, na = x[idx], norm[idx]
        new_x, new_n = x0a.clone(), na.clone()
        with torch.no_grad():
            for _ in range(max_backtracks):
                trial = x0a + alpha[:, None] * dx
                nt = torch.linalg.vector_norm(fun(trial, idx), dim=-1)
                ok = (~done) & torch.isfinite(nt) & (nt < (1 - 1e-4 * alpha) * na)
                new_x[ok], new_n[ok] = trial[ok], nt[ok]
                done |= ok
                if done.all():
                    break
                alpha = torch.where(done, alpha, 0.5 * alpha)
        x[idx], norm[idx] = new_x, new_n
        iters[idx] += done.long()
        stalled[idx[~done]] = True
    return x, norm, iters


def kkt_jacobian(model, q: torch.Tensor, lam: torch.Tensor, u: torch.Tensor, chunk: int = 512) -> torch.Tensor:
    """Exact Jacobian of the KKT residual w.r.t. x = [q; lambda], by reverse-mode autograd.

    q (B, n), lam (B, n_c), u (B, 4) -> (B, n + n_c, n + n_c); in chunks of ``chunk`` samples.
    """
    n, N = model.n, model.n + model.n_c
    out = []
    for i in range(0, len(q), chunk):
        x = torch.cat([q[i:i + chunk], lam[i:i + chunk]], dim=-1).detach().requires_grad_(True)
        with torch.enable_grad():
            F = model._kkt_residual(x[:, :n], x[:, n:], u[i:i + chunk])
            eye = torch.eye(N, dtype=_F64)[:, None, :].expand(N, len(x), N)
            (J,) = torch.autograd.grad(F, x, eye, is_grads_batched=True)
        out.append(J.permute(1, 0, 2))
    return torch.cat(out)


@dataclass
class _Reference:
    """The zero-input equilibrium of a model and its KKT Jacobian: the origin of the continuation.

    Also a table of KKT Jacobians at the equilibria of the inputs {-a, 0, a}^4 (a = ``TABLE_LEVEL``),
    interpolated multilinearly by :func:`jacobian_model`: a per-input Jacobian for the simplified
    Newton steps, about 1e-5 from the exact one on the paper's input range (J_0 alone: 1e-2).
    """

    x: torch.Tensor          # (n + n_c,)
    jacobian: torch.Tensor   # (n + n_c, n + n_c)
    lu: tuple
    table: torch.Tensor | None = None    # (81, n + n_c, n + n_c), nodes in itertools.product order


TABLE_LEVEL = 5.0            # [N] the table's outer nodes: the paper's input range
_REFERENCES: dict = {}


def reference_equilibrium(model) -> _Reference:
    """The model's zero-input equilibrium (from the arch), its exact KKT Jacobian and the Jacobian
    table of :func:`jacobian_model`; cached per model."""
    key = model.params
    if key not in _REFERENCES:
        u0 = torch.zeros(1, 4, dtype=_F64)
        q, lam, _, _ = _newton_exact(model, arch_guess(model)[None], None, u0, 1e-13, 50)
        E = model._residual(q, u0)
        if not bool((E.abs().max() < 1e-9)):
            raise RuntimeError("the zero-input equilibrium did not converge from the arch guess")
        J = kkt_jacobian(model, q, lam, u0)[0]
        ref = _Reference(torch.cat([q[0], lam[0]]), J, torch.linalg.lu_factor(J))
        ref.table = _jacobian_table(model, ref)
        _REFERENCES[key] = ref
    return _REFERENCES[key]


def _table_nodes() -> torch.Tensor:
    """The 81 inputs {-a, 0, a}^4 of the Jacobian table, (81, 4), last pair fastest."""
    lv = torch.tensor([-TABLE_LEVEL, 0.0, TABLE_LEVEL], dtype=_F64)
    return torch.cartesian_prod(lv, lv, lv, lv)


def _jacobian_table(model, ref: _Reference, h: float = 1e-7) -> torch.Tensor:
    """KKT Jacobians at the equilibria of the table's nodes, (81, N, N), N = n + n_c.

    The equilibria come from the first-order prediction refined with J_0 (exact Newton for any that
    contract slowly). The q-columns are forward differences of one batched KKT evaluation (about
    1e-8 relative error, far below the interpolation error of 1e-5, and a fraction of the cost of
    autograd Jacobians); the lambda-columns are exact: d/dlambda [-f - A^T lambda; e] = [-A^T; 0].
    """
    n, nc = model.n, model.n_c
    u = _table_nodes()
    B = len(u)
    x = _predict(model, ref, ref.x.expand(B, n + nc), torch.zeros(B, 4, dtype=_F64), u, ref.lu)
    x, norm, _, _, _, _, _ = _chord(model, x, u, ref.lu, 1e-12, 50)
    bad = norm > 1e-12
    if bad.any():
        idx = bad.nonzero()[:, 0]
        q, lam, norm_i, _ = _newton_exact(model, x[idx, :n], x[idx, n:], u[idx], 1e-12, 50)
        x[idx] = torch.cat([q, lam], dim=-1)
        norm[idx] = norm_i
    if not bool((norm < 1e-9).all()):
        raise RuntimeError("the equilibria of the Jacobian table's nodes did not converge")
    q, lam = x[:, :n], x[:, n:]
    with torch.no_grad():
        st = model._state(q)
        step = h * torch.clamp(q.abs(), min=1.0)                                   # (B, n)
        qp = (q[:, None, :] + torch.diag_embed(step)).reshape(-1, n)               # (B n, n)
        Fp = model._kkt_residual(qp, lam.repeat_interleave(n, 0), u.repeat_interleave(n, 0))
        F0 = model._kkt_residual(q, lam, u)
        dq = (Fp.reshape(B, n, n + nc) - F0[:, None, :]) / step[..., None]          # (B, n, N): rows = d/dq_j
    J = torch.zeros(B, n + nc, n + nc, dtype=_F64)
    J[:, :, :n] = dq.transpose(-1, -2)
    J[:, :n, n:] = -st.A.transpose(-1, -2)
    return J


def jacobian_model(model, u: torch.Tensor) -> torch.Tensor:
    """Approximate KKT Jacobians at the equilibria of inputs u: multilinear interpolation in u of
    the model's Jacobian table. u (B, 4) -> (B, N, N), N = n + n_c.

    Inputs outside [-a, a]^4 use the nearest point of the box. Only the rate of the simplified
    Newton steps depends on it: their fixed point is the exact KKT solution.
    """
    ref = reference_equilibrium(model)
    a = TABLE_LEVEL
    t = u.clamp(-a, a) / a
    w = torch.stack([torch.relu(-t), 1 - t.abs(), torch.relu(t)], dim=-1)         # (B, 4, 3) hat weights
    W = (w[:, 0, :, None, None, None] * w[:, 1, None, :, None, None] * w[:, 2, None, None, :, None]
         * w[:, 3, None, None, None, :]).reshape(len(u), 81)                       # (B, 81)
    N = ref.table.shape[-1]
    return (W @ ref.table.reshape(81, N * N)).reshape(len(u), N, N)


def _tension_force(model, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """B_q(q) u, the tendons' generalised force (the part of the KKT residual that u drives)."""
    return model._actuation_force(q, u)


def _least_squares_multipliers(model, q, u):
    st = model._state(q)
    f = model._generalized_force(st, u)
    return -torch.linalg.solve(st.A @ st.A.transpose(-1, -2), (st.A @ f[..., None]))[..., 0]


def _kkt_with_residual_block(model, q, lam, u):
    """The KKT residual and E_phys at once: [K q - B_q u - F_g - A^T lam; e(q); E_phys(q)], (B, 2 n + n_c).

    The same operations as ``model._kkt_block`` and ``model._residual_block``, sharing one state, so
    each solver iteration also yields the paper's residual norms at its point (identical values).
    """
    st = model._state(q)
    f = model._generalized_force(st, u)
    r = -f - (st.A.transpose(-1, -2) @ lam[..., None])[..., 0]
    return torch.cat([r, st.e.expand(*r.shape[:-1], model.n_c), model._project(st.A, f)], dim=-1)


def _multiplier_block(model, q, u):
    """At q alone: the least-squares multipliers lam = -(A A^T)^-1 A f (those of
    ``_least_squares_multipliers``) with the KKT residual at (q, lam) and E_phys(q), from one state.
    Returns [r; e; E_phys; lam], (B, 2 n + 2 n_c)."""
    st = model._state(q)
    f = model._generalized_force(st, u)
    At = st.A.transpose(-1, -2)
    y = torch.linalg.solve(st.A @ At, (st.A @ f[..., None]))       # as in model._project
    E_phys = f - (At @ y)[..., 0]
    lam = -y[..., 0]
    r = -f - (At @ lam[..., None])[..., 0]
    return torch.cat([r, st.e.expand(*r.shape[:-1], model.n_c), E_phys, lam], dim=-1)


def _evaluate(model, key: str, block, *args) -> torch.Tensor:
    """``block(model, *args)`` without autograd; one input replays a TorchScript trace of it
    (``model._traced``: the same values as eager, a fraction of the dispatch cost)."""
    with torch.no_grad():
        if model.fast_single_input and len(args[0]) == 1:
            return model._traced(key, lambda *a: block(model, *a), *args)
        if len(args[0]) > _CHUNK:
            # In the blocks of model._residual: the same shapes give the same rounding.
            return torch.cat([block(model, *(a[i:i + _CHUNK] for a in args)) for i in range(0, len(args[0]), _CHUNK)])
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
    """First-order (implicit-function) step from equilibria x_from (B, N) at u_from (B, 4) to u (B, 4):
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
        return model._kkt_residual(x[:, :n], x[:, n:], u[idx])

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
    """Equilibrium configurations for tendon inputs u, batched: Newton on the KKT system.

    Args:
        model: a :class:`~ccrlib.model.chain.ClosedChainModel`.
        u: inputs (..., 4) [N]; an empty batch gives an empty solution of the same shapes.
        q0: initial guesses (..., n) with the batch shape of u, or one (n,) for all, or an
            :class:`EquilibriumSolution` to warm-start from (a first-order step from its q, lambda
            and u). Default: continuation from the model's zero-input equilibrium. A q start (e.g.
            a network's prediction) gets the least-squares multipliers of the projected equation
            at it. An error about q0 names it.
        tol: acceptance threshold on both ||E_phys|| and ||e|| (eq. 18).
        max_iter: iteration budget of each stage.
        progress: show a progress bar.
        warn: warn when samples do not converge.

    Without q0, every input starts from the first-order (implicit-function) prediction
    ``x(u) = x_0 + J^-1 [B_q u; 0]`` around the zero-input equilibrium x_0; a warm start from an
    EquilibriumSolution takes the same step from its equilibrium. Every start is refined by
    simplified-Newton steps with a fixed Jacobian per input, interpolated from the model's cached
    table of exact KKT Jacobians (:func:`jacobian_model`; the predictions use the one at the
    midpoint of the step). They converge to the exact solution, in one to three steps on the
    paper's input range. Samples that contract slowly get damped Newton with their own exact
    (autograd) Jacobians; samples that still fail are retried from the arch and from the nearest
    converged input's solution.
    A sample counts as converged only when both residual norms at the returned q are below tol;
    the norms returned are those at the returned q and lambda.
    """
    from tqdm.auto import tqdm

    u = model._as_u(u)
    batch = u.shape[:-1]
    n, nc = model.n, model.n_c
    if isinstance(q0, EquilibriumSolution):
        _check_start(q0.q, batch, "q0 (EquilibriumSolution)")
    elif q0 is not None:
        q0 = model._as_q(q0, "q0")
        _check_start(q0, batch, "q0")
    u_flat = u.reshape(-1, 4)
    B = len(u_flat)
    if B == 0:                      # an empty batch: empty results of the shapes of a non-empty one
        return EquilibriumSolution(u.new_empty((*batch, n)), u.new_empty((*batch, nc)),
                                   torch.zeros(batch, dtype=torch.bool), u.new_empty(batch), u.new_empty(batch),
                                   torch.zeros(batch, dtype=torch.long), u)
    bar = tqdm(total=B, desc="equilibria", unit="input", disable=not progress, leave=False)
    newton_tol = 0.1 * tol      # on the KKT norm, which bounds both ||E_phys|| and ||e||
    ref = reference_equilibrium(model)
    lu = torch.linalg.lu_factor(jacobian_model(model, u_flat))
    start = None
    if q0 is None:
        mid = torch.linalg.lu_factor(jacobian_model(model, 0.5 * u_flat))
        x = _predict(model, ref, ref.x.expand(B, n + nc), torch.zeros(B, 4, dtype=_F64), u_flat, mid)
    elif isinstance(q0, EquilibriumSolution):
        x_from = torch.cat([q0.q.expand(*batch, n).reshape(-1, n), q0.lam.expand(*batch, nc).reshape(-1, nc)], -1)
        if q0.u is None:
            x = x_from.clone()
        else:
            u_from = q0.u.expand(*batch, 4).reshape(-1, 4)
            mid = torch.linalg.lu_factor(jacobian_model(model, 0.5 * (u_flat + u_from)))
            x = _predict(model, ref, x_from, u_from, u_flat, mid)
    else:
        q_start = q0.expand(*batch, n).reshape(-1, n)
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
    # Retries: from the arch, then from the solution of the nearest converged input.
    for attempt in ("arch", "neighbour"):
        bad = ~converged
        if not bad.any() or (attempt == "neighbour" and not converged.any()):
            continue
        bar.set_postfix_str(f"retry from {attempt}")
        idx = bad.nonzero()[:, 0]
        if attempt == "arch":
            q_start = arch_guess(model).expand(len(idx), n)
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
    return EquilibriumSolution(x[:, :n].reshape(*batch, n), x[:, n:].reshape(*batch, nc), converged.reshape(batch),
                               Ep.reshape(batch), en.reshape(batch), iters.reshape(batch), u)


def _check_start(q0: torch.Tensor, batch: tuple, name: str) -> None:
    """A start must be one configuration (n,) or have the batch shape of u."""
    if q0.ndim > 1 and q0.shape[:-1] != tuple(batch):
        raise ValueError(f"{name} has batch shape {tuple(q0.shape[:-1])}, but u has {tuple(batch)}; "
                         "give one start (n,) or one per input")


def check_subset(model, x, u):
    """||E_phys|| and ||e|| of the paper's residual at x = [q; lambda] (B, n + n_c). Returns two (B,)."""
    n = model.n
    with torch.no_grad():
        E = model.residual(x[0, :n], u[0])[None] if len(x) == 1 else model._residual(x[:, :n], u)
    return torch.linalg.vector_norm(E[:, :n], dim=-1), torch.linalg.vector_norm(E[:, n:], dim=-1)


@dataclass
class BaselineResult:
    """Result of :func:`solve_lm_baseline`, per input: q (N, n), accepted (N,), ||E|| and ||e|| (N,),
    residual evaluations (N,), finite differences included, and wall time [s] (N,); the message of
    the returned solve per input (scipy's, or that the evaluation budget was used up)."""

    q: torch.Tensor
    accepted: torch.Tensor
    E_norm: torch.Tensor
    e_norm: torch.Tensor
    nfev: torch.Tensor
    seconds: torch.Tensor
    messages: list


class _BudgetSpent(Exception):
    """Raised inside scipy's callbacks when an input's evaluation budget cannot pay the next call."""


def _lm_starts(model, q0, N: int, batch: tuple):
    """The LM's initial guesses from q0: None (continuation from the arch), one start (n,) or (1, n)
    (continuation from it), or one per input, (N, n) or u's batch shape. Returns (one (n,) or None,
    per-input (N, n) or None), as NumPy arrays."""
    if q0 is None:
        return None, None
    q0 = model._as_q(q0, "q0")
    n = model.n
    if q0.ndim == 1 or q0.shape[:-1] == (1,):
        return q0.reshape(n).numpy().copy(), None
    if q0.shape[:-1] == tuple(batch) or q0.shape[:-1] == (N,):
        return None, q0.reshape(N, n).numpy().copy()
    raise ValueError(f"q0 has shape {tuple(q0.shape)}, but u has the batch shape {tuple(batch)} ({N} inputs): "
                     f"give one start ({n},) or (1, {n}), or one per input ({N}, {n})")


def solve_lm_baseline(model, u, q0=None, tol: float = 1e-12, max_nfev: int = 20000, accept: float = 1e-5,
                      extra_guesses: int = 2, warn: bool = True) -> BaselineResult:
    """The paper's solver (Sec. IV-A, IV-C), faithfully: Levenberg-Marquardt on the complete residual.

    For each input in turn, ``scipy.optimize.least_squares(method="lm")`` on E(q, u) of eq. (18)
    (28 equations, 16 unknowns) with a three-point finite-difference Jacobian (scipy's
    ``approx_derivative(method="3-point")`` passed as ``jac``: the 'lm' method's own differences
    are two-point), ``ftol = xtol = gtol = tol``. The previous accepted equilibrium is the first
    initial guess (``q0`` or the arch for the first input; with one q0 per input, that input's);
    up to ``extra_guesses`` further guesses (the arch, then the zero-input equilibrium) are tried
    when a solve is not accepted. A solution is accepted when scipy reports convergence and both
    ||E|| and ||e|| are below ``accept``.

    Args:
        u: inputs (..., 4) [N], solved in turn (flattened: the results have one row per input).
            An empty batch gives empty results.
        q0: the first input's initial guess, (n,) or (1, n), from which the continuation goes on;
            or one initial guess per input, (N, n) or of u's batch shape, each input's first guess
            (no continuation then).
        max_nfev: the budget of residual evaluations of each input, over all its guesses, the
            finite differences included (a 3-point Jacobian costs 2 n evaluations; so does the one
            scipy evaluates at the point it returns, which is kept in reserve). A solve that would
            exceed it stops at its best point so far, is not accepted, and its message says so;
            no further guess is started without the budget for a Jacobian. ``nfev`` reports the
            evaluations made. (Passed on as scipy's ``max_nfev``, it would cap each guess's solve
            separately and count neither the differences nor scipy's extra Jacobians.)
        warn: warn when inputs are not accepted.

    If no guess of an input is accepted, the result of the guess with the least ||E|| is returned.
    The norms returned are those at the q returned.
    """
    import time

    import numpy as np
    from scipy.optimize import least_squares
    from scipy.optimize._numdiff import approx_derivative

    u = model._as_u(u)
    batch = tuple(u.shape[:-1])
    u = u.reshape(-1, 4)
    n, N = model.n, len(u)
    if isinstance(max_nfev, bool) or not isinstance(max_nfev, numbers.Integral) or max_nfev < 1:
        raise ValueError(f"max_nfev must be a positive integer (the evaluations per input), got {max_nfev!r}")
    first, per_input = _lm_starts(model, q0, N, batch)
    f64 = torch.float64
    if N == 0:
        empty = torch.zeros(0, dtype=f64)
        return BaselineResult(torch.zeros(0, n, dtype=f64), torch.zeros(0, dtype=torch.bool), empty, empty.clone(),
                              torch.zeros(0, dtype=torch.long), empty.clone(), [])
    guesses_fixed = [arch_guess(model).numpy()]
    ref = reference_equilibrium(model)
    guesses_fixed.append(ref.x[:n].numpy())
    prev = (first if first is not None else guesses_fixed[0]).copy()
    jac_cost = 2 * n
    out_q, acc, En, en, nfev, secs, msgs = [], [], [], [], [], [], []
    budget_stops = 0
    for k, uk in enumerate(u):
        used = 0                        # residual evaluations of this input, all guesses

        def evaluate(qv, uk=uk):
            nonlocal used
            used += 1
            with torch.no_grad():
                return model.residual(torch.from_numpy(qv), uk).numpy()

        t0 = time.perf_counter()
        best, stopped = None, False
        starts = [per_input[k] if per_input is not None else prev] + guesses_fixed[:extra_guesses]
        for i, guess in enumerate(starts):
            if i > 0 and max_nfev - used < 1 + jac_cost:
                break                   # not even one Jacobian left: no further guess
            seen = {}                   # x bytes -> residual, of this solve's evaluations
            trial = {"norm": math.inf}  # its best point

            def fun(qv):
                # The first evaluation of a guess is always made; later ones keep a Jacobian in
                # reserve, which scipy evaluates at the solution when MINPACK returns.
                if seen and max_nfev - used < 1 + jac_cost or max_nfev - used < 1:
                    raise _BudgetSpent
                f = evaluate(qv)
                seen[qv.tobytes()] = f
                nf = float(np.linalg.norm(f))
                if nf < trial["norm"]:
                    trial.update(norm=nf, x=qv.copy(), f=f.copy())
                return f

            def jac(qv):
                f0 = seen.get(qv.tobytes())   # f0 only checks shapes in the central differences
                if max_nfev - used < jac_cost + (f0 is None):
                    raise _BudgetSpent
                return approx_derivative(evaluate, qv, method="3-point", f0=f0)

            try:
                res = least_squares(fun, guess, jac=jac, method="lm", ftol=tol, xtol=tol, gtol=tol,
                                    max_nfev=max_nfev - used)
                x, f, success, message = res.x, res.fun, res.success, res.message
            except _BudgetSpent:
                stopped = True
                x, f, success = trial["x"], trial["f"], False
                message = (f"stopped: the budget of max_nfev={max_nfev} function evaluations of this input "
                           f"(finite differences included) was used up")
            E = float(np.linalg.norm(f))
            ok = success and E < accept and float(np.linalg.norm(f[n:])) < accept
            if ok or best is None or E < best[2]:
                best = (x, f, E, ok, message)
            if ok:
                break
        x, f, E, ok, message = best
        secs.append(time.perf_counter() - t0)
        out_q.append(x)
        acc.append(ok)
        En.append(E)
        en.append(float(np.linalg.norm(f[n:])))
        nfev.append(used)
        msgs.append(message)
        budget_stops += int(stopped and not ok)
        if ok:
            prev = x.copy()
    if warn and not all(acc):
        bad = acc.count(False)
        warnings.warn(f"solve_lm_baseline: {bad} of {N} inputs were not accepted ({budget_stops} of them used up "
                      f"max_nfev={max_nfev} evaluations); see BaselineResult.accepted and .messages",
                      RuntimeWarning, stacklevel=2)
    return BaselineResult(torch.tensor(np.array(out_q), dtype=f64), torch.tensor(acc), torch.tensor(En, dtype=f64),
                          torch.tensor(en, dtype=f64), torch.tensor(nfev), torch.tensor(secs, dtype=f64), msgs)
