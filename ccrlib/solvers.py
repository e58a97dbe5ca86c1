"""Equilibrium solves of the closed chain: the arch initial guess and a damped Newton on the KKT system.

The unknowns are ``x = [q; lambda]`` (n + n_c) and the equations ``[K q - B_q u - F_g - A^T lambda; e(q)]
= 0`` (paper, eqs. 13, 15). The Jacobian comes from autograd, batched over samples. A sample counts as
converged only when both ``||E_phys||`` and ``||e||`` of the paper's residual (eq. 18) are below ``tol``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch

from .lie import log_se3

__all__ = ["EquilibriumSolution", "arch_guess", "solve_equilibrium", "newton_batched"]

_F64 = torch.float64


@dataclass
class EquilibriumSolution:
    """Result of :func:`solve_equilibrium`, one entry per input (leading dims of u).

    Attributes: q (..., n) coordinates; lam (..., n_c) reaction wrenches; converged (...) bool;
    E_phys_norm, e_norm (...) the residual norms of eq. (18) at q; iterations (...) Newton steps used.
    """

    q: torch.Tensor
    lam: torch.Tensor
    converged: torch.Tensor
    E_phys_norm: torch.Tensor
    e_norm: torch.Tensor
    iterations: torch.Tensor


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


def solve_equilibrium(model, u, q0=None, tol: float = 1e-10, max_iter: int = 50) -> EquilibriumSolution:
    """Equilibrium configurations for tendon inputs u, by damped Newton on the KKT system.

    Args:
        model: a :class:`~ccrlib.chain.ClosedChainModel`.
        u: inputs (..., 4) [N].
        q0: initial guesses (..., n) or (n,); default the arch of :func:`arch_guess`.
        tol: acceptance threshold on both ||E_phys|| and ||e|| (eq. 18).
        max_iter: Newton iteration budget.

    Returns an :class:`EquilibriumSolution`; samples that did not reach ``tol`` have
    ``converged = False``, and a warning says how many.
    """
    u = model._as_u(u)
    batch = u.shape[:-1]
    q0 = arch_guess(model) if q0 is None else model._as_q(q0)
    n, nc = model.n, model.n_c
    u_flat = u.reshape(-1, 4)
    q_flat = q0.expand(*batch, n).reshape(-1, n)
    # Least-squares multipliers at the guess: A^T lam ~ -(B u + F_g - K q).
    with torch.no_grad():
        st = model._state(q_flat)
        f = model._generalized_force(st, u_flat)
        lam0 = -torch.linalg.solve(st.A @ st.A.transpose(-1, -2), (st.A @ f[..., None]))[..., 0]

    def kkt(x, idx):
        return model._kkt_residual(x[:, :n], x[:, n:], u_flat[idx])

    x, _, iters = newton_batched(kkt, torch.cat([q_flat, lam0], dim=-1), 1e-3 * tol, max_iter)
    q, lam = x[:, :n], x[:, n:]
    with torch.no_grad():
        E = model._residual(q, u_flat)
    E_phys_norm = torch.linalg.vector_norm(E[:, :n], dim=-1)
    e_norm = torch.linalg.vector_norm(E[:, n:], dim=-1)
    converged = (E_phys_norm < tol) & (e_norm < tol)
    if not converged.all():
        warnings.warn(f"solve_equilibrium: {int((~converged).sum())} of {len(converged)} samples did not "
                      f"converge to tol={tol:g}; see EquilibriumSolution.converged", RuntimeWarning,
                      stacklevel=2)
    return EquilibriumSolution(q.reshape(*batch, n), lam.reshape(*batch, nc), converged.reshape(batch),
                               E_phys_norm.reshape(batch), e_norm.reshape(batch), iters.reshape(batch))
