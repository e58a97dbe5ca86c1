"""Calibration: the parameters of a model fitted to measured positions by least squares.

Measured points p_k (capture frame) are compared with a model's points x_k(theta) (its own world
frame) moved by an unknown rigid pose (R, t):

    min over theta, R, t of  sum_k || p_k - (R x_k(theta) + t) ||^2.

For every theta the best pose has a closed form (:func:`rigid_fit`, the SVD solution of the
orthogonal Procrustes problem), so the search runs over theta alone on the *projected* residual
(variable projection): Levenberg-Marquardt in scaled coordinates, with the Jacobian by forward
differences of full model evaluations (each a batch of equilibrium solves, differentiable or not).
The parameters' covariance is sigma^2 (J^T J)^-1 of the projected problem at the optimum (it
accounts for the pose being fitted too), sigma^2 = RSS / (3 N - p - 6). It assumes independent
residuals: with correlated ones (hysteresis, a model error that varies slowly over the inputs) it is
optimistic, which the notebook says where it reports them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["CalibrationResult", "rigid_fit", "calibrate"]

_F64 = torch.float64


@dataclass
class CalibrationResult:
    """Result of :func:`calibrate`.

    Attributes:
        values, std: {name: fitted value, its standard deviation} (the parameters' own units).
        covariance: (p, p) in the parameters' units, in the order of ``names``.
        names: the parameters, in order.
        rotation (3, 3), translation (3,) [m]: the pose of the model's frame in the capture frame.
        rmse: [m] RMS distance of the fit; residuals (N, 3) [m] measured minus fitted.
        iterations, converged, seconds, history (the RMSE [m] after each iteration).
    """

    values: dict
    std: dict
    covariance: np.ndarray
    names: list
    rotation: torch.Tensor
    translation: torch.Tensor
    rmse: float
    residuals: torch.Tensor
    iterations: int
    converged: bool
    seconds: float
    history: list

    def place(self, x: torch.Tensor) -> torch.Tensor:
        """Model-frame points (..., 3) [m] in the capture frame: R x + t."""
        return x @ self.rotation.T + self.translation


def rigid_fit(x: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The rotation R (3, 3) and translation t (3,) minimising sum ||p_k - (R x_k + t)||^2, for points
    x, p (N, 3) (the SVD solution, a proper rotation: det R = +1)."""
    x, p = torch.as_tensor(x, dtype=_F64), torch.as_tensor(p, dtype=_F64)
    if x.shape != p.shape or x.ndim != 2 or x.shape[-1] != 3 or len(x) < 3:
        raise ValueError(f"rigid_fit needs two (N, 3) point sets, N >= 3, got {tuple(x.shape)} and {tuple(p.shape)}")
    cx, cp = x.mean(0), p.mean(0)
    H = (x - cx).T @ (p - cp)
    U, _, Vt = torch.linalg.svd(H)
    d = torch.sign(torch.linalg.det(Vt.T @ U.T))
    D = torch.diag(torch.tensor([1.0, 1.0, float(d)], dtype=_F64))
    R = Vt.T @ D @ U.T
    return R, cp - R @ cx


def calibrate(points: Callable[[dict], torch.Tensor], theta0: dict, scales: dict, measured, bounds: dict | None = None,
              max_iter: int = 30, tol: float = 1e-8, fd_step: float = 1e-4, progress: Callable | None = None,
              log: frozenset = frozenset()) -> CalibrationResult:
    """Fit the parameters ``theta`` of ``points`` to ``measured`` (see the module docstring).

    Args:
        points: theta (dict name -> float) -> model points (N, 3) [m] in the model's frame, in the
            order of ``measured``; a non-finite point (an equilibrium that did not converge) makes the
            trial step fail (it is rejected and the damping raised), never the fit.
        theta0: the start; scales: a typical change of each parameter (its search unit; the forward
            difference step is ``fd_step`` of it).
        measured: (N, 3) [m] capture-frame positions.
        bounds: optional {name: (lo, hi)}: steps are clipped into them.
        log: names of positive parameters searched in log space (their scale is then relative, e.g.
            0.1 for 10 %), for ones that may change by factors.
        max_iter, tol: iterations, and the relative decrease of the RSS under which it stops.
        progress: optional callable(iteration, rmse) after each iteration.

    Returns:
        :class:`CalibrationResult`.

    :raises ValueError: mismatched names, non-positive scales, or a start whose points are not finite.
    """
    t0 = time.perf_counter()
    names = list(theta0)
    if set(scales) != set(names):
        raise ValueError(f"scales must name the same parameters as theta0 ({names}), got {sorted(scales)}")
    s = np.array([float(scales[k]) for k in names])
    if not (s > 0).all():
        raise ValueError(f"scales must be positive, got {scales}")
    bounds = bounds or {}
    unknown = set(bounds) - set(names)
    if unknown:
        raise ValueError(f"bounds name unknown parameters {sorted(unknown)}")
    is_log = np.array([k in log for k in names])
    if any(float(theta0[k]) <= 0 for k in log):
        raise ValueError(f"log-space parameters must start positive: {[k for k in log if float(theta0[k]) <= 0]}")

    def internal(v, k):
        return math.log(v) if k in log and v > 0 else (-math.inf if k in log else v)

    lo = np.array([internal(bounds.get(k, (-math.inf, math.inf))[0], k) for k in names], dtype=float)
    hi = np.array([internal(bounds.get(k, (-math.inf, math.inf))[1], k) for k in names], dtype=float)
    p = torch.as_tensor(measured, dtype=_F64)
    if p.ndim != 2 or p.shape[-1] != 3:
        raise ValueError(f"measured must be (N, 3) positions, got {tuple(p.shape)}")
    N, P = len(p), len(names)
    base = np.array([internal(float(theta0[k]), k) for k in names])

    def theta_of(z):
        v = base + s * z
        return {k: float(math.exp(x) if lg else x) for k, x, lg in zip(names, v, is_log)}

    def residual(z):
        x = torch.as_tensor(points(theta_of(z)), dtype=_F64)
        if x.shape != p.shape:
            raise ValueError(f"points returned shape {tuple(x.shape)}, expected {tuple(p.shape)}")
        if not torch.isfinite(x).all():
            return None, None
        R, t = rigid_fit(x, p)
        return (p - (x @ R.T + t)).reshape(-1).numpy(), (R, t)

    z = np.zeros(P)
    r, pose = residual(z)
    if r is None:
        raise ValueError("the model's points at theta0 are not all finite (a solve did not converge): start elsewhere")
    cost = float(r @ r)
    mu = 1e-2
    history = [math.sqrt(cost / N)]
    converged = False
    it = 0
    J = None
    for it in range(1, max_iter + 1):
        J = np.empty((len(r), P))
        for j in range(P):
            dz = np.zeros(P)
            dz[j] = fd_step if base[j] + s[j] * (z[j] + fd_step) <= hi[j] else -fd_step
            rj, _ = residual(z + dz)
            if rj is None:
                raise RuntimeError(f"calibrate: the model failed at a finite-difference step of {names[j]!r}")
            J[:, j] = (rj - r) / dz[j]
        g = J.T @ r
        A = J.T @ J
        improved = False
        while mu < 1e10:
            step = -np.linalg.solve(A + mu * np.diag(np.diag(A) + 1e-12), g)
            z_t = np.clip(z + step, (lo - base) / s, (hi - base) / s)
            r_t, pose_t = residual(z_t)
            if r_t is not None and float(r_t @ r_t) < cost:
                rel = (cost - float(r_t @ r_t)) / cost
                z, r, pose, cost = z_t, r_t, pose_t, float(r_t @ r_t)
                mu = max(mu / 3, 1e-9)
                improved = True
                break
            mu *= 4
        history.append(math.sqrt(cost / N))
        if progress is not None:
            progress(it, history[-1])
        if not improved or rel < tol:
            converged = True
            break
    # Covariance at the optimum (the last Jacobian is at the point before the last small step).
    dof = max(len(r) - P - 6, 1)
    sigma2 = cost / dof
    cov_z = sigma2 * np.linalg.pinv(J.T @ J)
    # d theta / d z: s for a plain parameter, s theta for a log-space one (the delta method).
    values = theta_of(z)
    dth = np.array([s[i] * (values[k] if is_log[i] else 1.0) for i, k in enumerate(names)])
    cov = cov_z * np.outer(dth, dth)
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    return CalibrationResult(values, {k: float(v) for k, v in zip(names, std)}, cov, names, pose[0], pose[1],
                             math.sqrt(cost / N), torch.as_tensor(r.reshape(N, 3)), it, converged,
                             time.perf_counter() - t0, history)
