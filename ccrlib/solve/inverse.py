"""Inverse statics: the inputs u that put the markers where a target says, within box bounds.

``solve_inputs(model, {"markers": target}, bounds=(lo, hi))`` minimises the marker misfit

    phi(u) = 1/2 sum_k w_k ||p_k(q*(u)) - p_k^target||^2,   lo <= u <= hi,

over the inputs, where q*(u) is the equilibrium (exact model) or a network's prediction (``net``),
by a projected Levenberg-Marquardt iteration on the bounded box. The residuals are exact (full
equilibrium solves, or the network's q); the Jacobian dp/du is the markers' analytic Jacobian (one
kinematics pass with the markers) times dq/du: for the exact model the implicit derivative of the
KKT system with the model's interpolated table of KKT Jacobians (``jacobian="table"`` of
:func:`~ccrlib.solve.sensitivity.equilibrium_sensitivity`, about 2e-4 relative off the exact dq/du and
ten times cheaper; a reached target is still met exactly, and an unreachable one's misfit is
stationary to that accuracy), for a network its forward-mode Jacobian. Variables at a bound whose
gradient pushes outwards are held there; every step is clipped into the box. Markers whose target
is NaN are not targeted (w_k = 0). Several starts (the box's centre and seeded random points) run
as one batch and the best is kept, because the misfit is not convex. With a network and
``refine=True`` the network's answer is refined with the exact model.

Whatever the method, ``markers`` and ``error`` of the result are the *exact model's* at the returned
u, so the error a user reads is the true one. A target outside the reachable set gives the best
in-bounds u found and ``reachable=False``; nothing raises for it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from .arguments import require_static_model
from .equilibrium import solve_equilibrium
from .sensitivity import equilibrium_sensitivity
from .threads import threads_for

__all__ = ["InverseResult", "solve_inputs"]

_F64 = torch.float64


@dataclass
class InverseResult:
    """Result of :func:`solve_inputs`, one entry per target (the leading dimensions of the target).

    Attributes:
        u: (..., n_u) the inputs found, inside the bounds.
        markers: (..., M, 3) [m] the exact model's markers at u.
        error: (...) [m] RMS distance over the targeted markers, exact model.
        max_error: (...) [m] largest distance of a targeted marker, exact model.
        converged: (...) the iteration stopped on its tolerance (a stationary point of the misfit).
        reachable: (...) error below ``reach_tol``.
        iterations: (...) iterations of the best start.
        seconds: wall time of the whole call [s].
    """

    u: torch.Tensor
    markers: torch.Tensor
    error: torch.Tensor
    max_error: torch.Tensor
    converged: torch.Tensor
    reachable: torch.Tensor
    iterations: torch.Tensor
    seconds: float


def _check(model, target, bounds, net):
    if not isinstance(target, dict) or set(target) != {"markers"}:
        raise ValueError("target must be a dict {'markers': (..., M, 3) array [m]}")
    p = torch.as_tensor(target["markers"], dtype=_F64)
    M = len(model.marker_names)
    if p.ndim < 2 or p.shape[-2:] != (M, 3):
        raise ValueError(f"target['markers'] must have shape (..., {M}, 3), got {tuple(p.shape)}")
    mask = torch.isfinite(p).all(dim=-1)                                    # (..., M)
    if torch.isinf(p).any():
        raise ValueError("target['markers'] contains infinite values (NaN marks a marker as not targeted)")
    if not bool(mask.any(dim=-1).all()):
        raise ValueError("target['markers']: every target needs at least one marker that is not NaN")
    if not (isinstance(bounds, (tuple, list)) and len(bounds) == 2):
        raise ValueError(f"bounds must be a pair (lower, upper) of scalars or ({model.n_u},) arrays, got {bounds!r}")
    lo, hi = (torch.as_tensor(b, dtype=_F64) for b in bounds)
    for name, b in (("lower", lo), ("upper", hi)):
        if b.ndim > 1 or (b.ndim == 1 and len(b) != model.n_u):
            raise ValueError(f"bounds: {name} must be a scalar or have {model.n_u} entries (inputs "
                             f"{list(model.input_names)}), got shape {tuple(b.shape)}")
    lo, hi = lo.expand(model.n_u).clone(), hi.expand(model.n_u).clone()
    if not (torch.isfinite(lo).all() and torch.isfinite(hi).all()):
        raise ValueError(f"bounds must be finite, got {bounds}")
    if bool((lo > hi).any()):
        raise ValueError(f"bounds: lower must not exceed upper, got {bounds}")
    if net is not None:
        if not callable(getattr(net, "physical_jacobian", None)):
            raise TypeError(f"net must be a loaded network (ccrlib.load_model(path)), got {type(net).__name__}")
        cfg = getattr(net, "config", None)
        if cfg is None or getattr(cfg, "n_inputs", None) != model.n_u or getattr(cfg, "n_outputs", None) != model.n:
            raise ValueError(f"net maps {getattr(cfg, 'n_inputs', '?')} inputs to {getattr(cfg, 'n_outputs', '?')} "
                             f"coordinates; this model has n_u = {model.n_u}, n = {model.n}: a network trained for "
                             "another platform?")
    return p, mask, lo, hi


def _lm(fun_and_jac, u0, lo, hi, max_iter, tol):
    """Projected Levenberg-Marquardt on the box, batched. fun_and_jac(u) -> residuals (B, m), J (B, m, n_u)."""
    u = u0.clone()
    B, nu = u.shape
    mu = torch.full((B,), 1e-3, dtype=_F64)
    r, J = fun_and_jac(u)
    cost = 0.5 * (r ** 2).sum(-1)
    iters = torch.zeros(B, dtype=torch.long)
    done = torch.zeros(B, dtype=torch.bool)
    eye = torch.eye(nu, dtype=_F64)
    for _ in range(max_iter):
        g = (J.transpose(-1, -2) @ r[..., None])[..., 0]                      # (B, n_u)
        held = ((u <= lo + 1e-12) & (g > 0)) | ((u >= hi - 1e-12) & (g < 0))
        free = (~held).to(_F64)
        gf = g * free
        # Stationary (projected gradient small relative to the misfit's scale) or no misfit left.
        done |= (gf.norm(dim=-1) <= tol * (1.0 + cost.sqrt())) | (cost <= 1e-30)
        if bool(done.all()):
            break
        JtJ = J.transpose(-1, -2) @ J
        A = JtJ * free[:, :, None] * free[:, None, :] + torch.diag_embed(1.0 - free)
        scale = torch.diagonal(JtJ, dim1=-2, dim2=-1).clamp(min=1e-300)
        A = A + mu[:, None, None] * torch.diag_embed(scale * free) + 1e-300 * eye
        step = -torch.linalg.solve(A, gf[..., None])[..., 0]
        trial = torch.minimum(torch.maximum(u + step, lo), hi)
        r_t, J_t = fun_and_jac(trial)
        cost_t = 0.5 * (r_t ** 2).sum(-1)
        better = (cost_t < cost) & ~done
        u = torch.where(better[:, None], trial, u)
        r = torch.where(better[:, None], r_t, r)
        J = torch.where(better[:, None, None], J_t, J)
        small_change = better & ((cost - cost_t) <= 1e-9 * cost)       # no longer worth a solve
        cost = torch.where(better, cost_t, cost)
        mu = torch.where(better, mu / 3, mu * 4).clamp(1e-12, 1e12)
        iters += (~done).long()
        done |= small_change | (mu >= 1e12)
    return u, cost, done, iters


def solve_inputs(model, target: dict, bounds=None, net=None, refine: bool = True, starts: int = 4,
                 max_iter: int = 60, tol: float = 1e-10, reach_tol: float = 1e-6, seed: int = 0) -> InverseResult:
    """The inputs u in ``bounds`` whose markers best match ``target`` (see the module docstring).

    Args:
        model: a chain model (the exact statics, and the markers' kinematics).
        target: {"markers": (..., M, 3) [m]} world positions; NaN entries are not targeted.
        bounds: (lower, upper), scalars or (n_u,) each; default: the model's input ranges.
        net: optional network u -> q (``net.physical(u)``, differentiable; its ``config`` must match
            the model); the search then runs on it.
        refine: with a network, finish with the exact model from the network's answer.
        starts: starts per target: the centre of the box, then (for targets it does not reach) ``starts - 1``
            seeded random points, the best kept.
        max_iter: iterations per stage; tol: stationarity tolerance; reach_tol: [m] RMS error under
            which a target counts as reachable.

    Returns:
        :class:`InverseResult`, batched over the target's leading dimensions.
    """
    t0 = time.perf_counter()
    require_static_model(model, "solve_inputs")
    for name, v in (("tol", tol), ("reach_tol", reach_tol)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive finite number, got {v!r}")
    for name, v in (("starts", starts), ("max_iter", max_iter)):
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "starts" else 0):
            raise ValueError(f"{name} must be an integer >= {1 if name == 'starts' else 0}, got {v!r}")
    if bounds is None:
        bounds = (model.input_ranges[:, 0], model.input_ranges[:, 1])
    p, mask, lo, hi = _check(model, target, bounds, net)
    batch = p.shape[:-2]
    M = p.shape[-2]
    T = int(torch.Size(batch).numel())
    if T == 0:                      # no target: empty results of the shapes of a non-empty call
        z = p.new_empty
        return InverseResult(z((*batch, model.n_u)), z((*batch, M, 3)), z(batch), z(batch),
                             torch.zeros(batch, dtype=torch.bool), torch.zeros(batch, dtype=torch.bool),
                             torch.zeros(batch, dtype=torch.long), time.perf_counter() - t0)
    with threads_for(T):             # one target: one thread (ccrlib.solve.threads)
        p, mask = p.reshape(T, M, 3), mask.reshape(T, M)
        nu = model.n_u
        gen = torch.Generator().manual_seed(seed)
        centre = (0.5 * (lo + hi)).expand(T, 1, nu)
        rand = lo + (hi - lo) * torch.rand(T, max(starts - 1, 0), nu, dtype=_F64, generator=gen)
        u_starts = torch.cat([centre, rand], dim=1)                               # (T, S, n_u)

        def kinematics(q, pp, mm):
            """Weighted residuals (B, 3M) and their Jacobian d r/d q (B, 3M, n), one kinematics pass."""
            m, Jq = model.marker_kinematics(q.detach())
            r = ((m - torch.nan_to_num(pp)) * mm[..., None]).reshape(len(q), -1)
            return r, Jq.reshape(len(q), 3 * M, model.n) * mm.repeat_interleave(3, -1)[..., None]

        last = {"sol": None}            # the exact stage's last solve: the final check reuses it at the same u

        def exact(pp, mm):
            state = {"sol": None}

            def fun_and_jac(u):
                sol = solve_equilibrium(model, u, q0=state["sol"], warn=False)      # warm after the first
                state["sol"] = last["sol"] = sol
                r, Jq = kinematics(sol.q, pp, mm)
                return r, Jq @ equilibrium_sensitivity(model, sol, jacobian="table")
            return fun_and_jac

        def network(pp, mm):
            def fun_and_jac(u):
                q, G = net.physical_jacobian(u)                                     # forward mode, (B, n, n_u)
                r, Jq = kinematics(q, pp, mm)
                return r, Jq @ G
            return fun_and_jac

        # The centre of the box first; only targets it does not reach try the other starts (all at once).
        search = network if net is not None else exact
        u, cost, done, iters = _lm(search(p, mask), u_starts[:, 0], lo.expand(T, nu), hi.expand(T, nu), max_iter, tol)
        rms = torch.sqrt(2 * cost / (3 * mask.sum(-1)))
        again = (rms > reach_tol).nonzero()[:, 0]
        if len(again) and u_starts.shape[1] > 1:
            S = u_starts.shape[1] - 1
            u0 = u_starts[again, 1:].reshape(-1, nu)
            pS, mS = p[again].repeat_interleave(S, 0), mask[again].repeat_interleave(S, 0)
            u2, c2, d2, i2 = _lm(search(pS, mS), u0, lo.expand(len(u0), nu), hi.expand(len(u0), nu), max_iter, tol)
            best = c2.reshape(-1, S).argmin(dim=1)
            pick = torch.arange(len(again)) * S + best
            better = c2[pick] < cost[again]
            take = again[better]
            u[take], cost[take], done[take], iters[take] = u2[pick][better], c2[pick][better], d2[pick][better], \
                i2[pick][better]
        if net is not None and refine:
            u, _, done, it2 = _lm(exact(p, mask), u, lo.expand(T, nu), hi.expand(T, nu), max_iter, tol)
            iters = iters + it2
        sol = last["sol"]
        if sol is None or not (sol.u.shape == u.shape and torch.equal(sol.u, u) and bool(sol.converged.all())):
            sol = solve_equilibrium(model, u, warn=False)
        m = model.markers(sol.q).detach()
        d = torch.linalg.vector_norm(m - torch.nan_to_num(p), dim=-1) * mask                   # (T, M)
        rms = torch.sqrt((d ** 2).sum(-1) / mask.sum(-1))
        return InverseResult(u.reshape(*batch, nu), m.reshape(*batch, M, 3), rms.reshape(batch),
                             d.max(dim=-1).values.reshape(batch), done.reshape(batch),
                             (rms <= reach_tol).reshape(batch), iters.reshape(batch), time.perf_counter() - t0)
