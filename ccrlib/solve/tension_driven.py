"""Equilibria of tension-driven models: continuation from the unloaded equilibrium, simplified and
damped Newton on the KKT system.

The unknowns are ``x = [q; lambda]`` (n + n_c) and the equations ``[K q - B_q u - F_g - A^T lambda; e(q)]
= 0`` (paper, eqs. 13, 15), evaluated by the model (:meth:`~ccrlib.model.contract.StaticModel.evaluate`).
A sample counts as converged only when both ``||E_phys||`` and ``||e||`` of the paper's residual
(eq. 18) are below ``tol``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import torch
from tqdm.auto import tqdm

from .guesses import initial_guess
from .kkt import (
    jacobian_factors,
    load_stepping,
    newton_exact,
    predict,
    reference_equilibrium,
    residual_norms,
    simplified_newton,
)
from .single_input import solve_single_compiled
from .solution import EquilibriumSolution

__all__ = ["solve_tension_driven", "check_start"]

_F64 = torch.float64


def solve_tension_driven(model, u, q0=None, tol: float = 1e-10, max_iter: int = 50, progress: bool = False,
                         warn: bool = True, retries: bool = True) -> EquilibriumSolution:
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
        retries: retry the samples that do not converge (from the initial guess, a neighbour, by
            load stepping); without, a failed sample costs at most the exact Newton's budget.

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

    The returned q is not differentiable (``solve_equilibrium`` adds that).
    """
    u = model.check_u(u).detach()
    batch = u.shape[:-1]
    n, nc = model.n, model.n_c
    if isinstance(q0, EquilibriumSolution):
        if q0.q.shape[-1:] != (n,) or q0.lam.shape[-1:] != (nc,):
            raise ValueError(f"q0 is an EquilibriumSolution with q (..., {q0.q.shape[-1]}) and lam "
                             f"(..., {q0.lam.shape[-1]}), but {model.name!r} has n = {n}, n_c = {nc}: "
                             "a solution of another model")
        check_start(q0.q, batch, "q0 (EquilibriumSolution)")
        # Its fields go into the iterations unchecked from here: float64 and finite first.
        lam_from = torch.as_tensor(q0.lam, dtype=_F64)
        if not torch.isfinite(lam_from).all():
            raise ValueError("q0 (EquilibriumSolution): lam contains NaN or infinite values")
        q0 = dataclasses.replace(q0, q=model.check_q(q0.q, "q0 (EquilibriumSolution): q"), lam=lam_from,
                                 u=None if q0.u is None else model.check_u(q0.u, "q0 (EquilibriumSolution): u"))
    elif q0 is not None:
        q0 = model.check_q(q0, "q0")
        check_start(q0, batch, "q0")
    nu = model.n_u
    u_flat = u.reshape(math.prod(batch), nu)
    B = len(u_flat)
    if B == 0:                      # an empty batch: empty results of the shapes of a non-empty one
        return EquilibriumSolution(u.new_empty((*batch, n)), u.new_empty((*batch, nc)),
                                   torch.zeros(batch, dtype=torch.bool), u.new_empty(batch), u.new_empty(batch),
                                   torch.zeros(batch, dtype=torch.long), u)
    if B == 1 and getattr(model, "compiled", None) is not None:    # model.prepare(): NumPy and compiled C
        sol = solve_single_compiled(model, u, q0, tol, max_iter)
        if sol is not None:
            return sol
    bar = tqdm(total=B, desc="equilibria", unit="input", disable=not progress, leave=False)
    newton_tol = 0.1 * tol      # on the KKT norm, which bounds both ||E_phys|| and ||e||
    ref = reference_equilibrium(model)
    lu = jacobian_factors(model, u_flat)
    start = None
    if q0 is None:
        u_ref = ref.u.expand(B, nu)
        mid = jacobian_factors(model, 0.5 * (u_flat + u_ref))
        x = predict(model, ref, ref.x.expand(B, n + nc), u_ref, u_flat, mid)
    elif isinstance(q0, EquilibriumSolution):
        x_from = torch.cat([q0.q.expand(*batch, n).reshape(B, n), q0.lam.expand(*batch, nc).reshape(B, nc)], -1)
        if q0.u is None:
            x = x_from.clone()
        else:
            u_from = q0.u.expand(*batch, nu).reshape(len(u_flat), nu)
            mid = jacobian_factors(model, 0.5 * (u_flat + u_from))
            x = predict(model, ref, x_from, u_from, u_flat, mid)
    else:
        q_start = q0.expand(*batch, n).reshape(B, n)
        # One evaluation gives the least-squares multipliers and the residuals at (q, lambda).
        start = model.evaluate(q_start, u_flat, multipliers=True)
        x = torch.cat([q_start, start.lam], dim=-1)
    bar.set_postfix_str("simplified Newton")
    x, norm, iters, slow, Ep, en, subset = simplified_newton(model, x, u_flat, lu, newton_tol, max_iter, bar, start)
    redo = ~(norm <= newton_tol)        # NaN norms (a diverged start) too
    bar.set_postfix_str("Newton")
    if redo.any():
        idx = redo.nonzero()[:, 0]
        q, lam, _, it = newton_exact(model, x[idx, :n], x[idx, n:], u_flat[idx], newton_tol, max_iter)
        x[idx] = torch.cat([q, lam], dim=-1)
        iters[idx] += it
        Ep[idx], en[idx] = residual_norms(model, x[idx], u_flat[idx])
        subset[idx] = len(idx) < B
        bar.update(len(idx))
    if subset.any():
        # Norms from evaluations of a part of the batch can differ from those of the whole batch in
        # the last bits (the kernels depend on the batch size): recompute them as model.residual
        # does, so that they are reproducible from the returned q.
        Ep, en = residual_norms(model, x, u_flat)

    converged = (Ep < tol) & (en < tol)
    # Retries: from the model's initial guess (the arch for the paper's platform), from the solution
    # of the nearest converged input, then by load stepping from the unloaded equilibrium.
    for attempt in ("initial guess", "neighbour", "load stepping") if retries else ():
        bad = ~converged
        if not bad.any() or max_iter == 0 or (attempt == "neighbour" and not converged.any()):
            continue
        bar.set_postfix_str(f"retry: {attempt}")
        idx = bad.nonzero()[:, 0]
        if attempt == "load stepping":
            xi, _ = load_stepping(model, ref, u_flat[idx], newton_tol, max_iter)
            it = torch.zeros(len(idx), dtype=torch.long)
        else:
            if attempt == "initial guess":
                q_start = initial_guess(model).expand(len(idx), n)
            else:
                good = converged.nonzero()[:, 0]
                nearest = good[torch.cdist(u_flat[idx], u_flat[good]).argmin(dim=1)]
                q_start = x[nearest, :n]
            q, lam, _, it = newton_exact(model, q_start, None, u_flat[idx], newton_tol, max_iter)
            xi = torch.cat([q, lam], dim=-1)
        Ep_i, en_i = residual_norms(model, xi, u_flat[idx])
        better = (Ep_i < tol) & (en_i < tol)
        x[idx[better]] = xi[better]
        iters[idx] += it
        if better.any():
            Ep, en = residual_norms(model, x, u_flat)
        converged = (Ep < tol) & (en < tol)
    bar.close()
    if warn and not converged.all():
        warnings.warn(f"solve_equilibrium: {int((~converged).sum())} of {B} samples did not converge to "
                      f"tol={tol:g}; see EquilibriumSolution.converged", RuntimeWarning, stacklevel=3)
    q_out, lam_out = x[:, :n].reshape(*batch, n), x[:, n:].reshape(*batch, nc)
    return EquilibriumSolution(q_out, lam_out, converged.reshape(batch), Ep.reshape(batch), en.reshape(batch),
                               iters.reshape(batch), u)


def check_start(q0: torch.Tensor, batch: tuple, name: str) -> None:
    """A start must be one configuration (n,) or have the batch shape of u."""
    if q0.ndim > 1 and q0.shape[:-1] != tuple(batch):
        raise ValueError(f"{name} has batch shape {tuple(q0.shape[:-1])}, but u has {tuple(batch)}; "
                         "give one start (n,) or one per input")
