"""Cosserat rods in the GVS form: sections, quadrature, kinematics, Jacobian and statics (paper, Sec. II).

A :class:`RodStack` integrates several rods at once (the two arms and the object of the platform), in
each rod's own base frame: the poses it returns are ``g_0^-1 g(X)`` and its Jacobians hold only the
rod's own strain coordinates. The closed chain (``ccrlib.model.chain``) places the rods in the world and adds
the free joint's columns. All tensors are float64; leading dimensions of ``q`` are batch dimensions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .bases import StrainBasis
from .lie import Ad_dexp_apply, Ad_inv_apply, ad, ad_apply, dexp_apply, exp_se3, se3_coefficients, skew

__all__ = ["RodSection", "quadrature_grid", "RodStack", "OpenRod", "REFERENCE_STRAIN"]

_F64 = torch.float64
REFERENCE_STRAIN = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0)   # xi*: straight, unstretched, local x tangent


@dataclass(frozen=True)
class RodSection:
    """A rod of solid circular section and linear elastic, isotropic material.

    Attributes: length L [m], diameter d [m], Young's modulus E [Pa], Poisson's ratio nu [-],
    density rho [kg/m^3] (the effective one where attachments add mass).
    """

    length: float
    diameter: float
    youngs_modulus: float
    poisson_ratio: float
    density: float

    def __post_init__(self):
        for name in ("length", "diameter", "youngs_modulus"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be a positive finite number, got {getattr(self, name)}")
        if not (math.isfinite(self.density) and self.density >= 0):
            raise ValueError(f"density must be a finite number >= 0, got {self.density}")
        if not -1.0 < self.poisson_ratio < 0.5:
            raise ValueError(f"poisson_ratio must lie in (-1, 0.5), got {self.poisson_ratio}")

    @property
    def area(self) -> float:
        """A = pi d^2 / 4 [m^2]."""
        return math.pi * self.diameter ** 2 / 4

    @property
    def second_moment(self) -> float:
        """J_y = J_z = pi d^4 / 64 [m^4]."""
        return math.pi * self.diameter ** 4 / 64

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)) [Pa]."""
        return self.youngs_modulus / (2 * (1 + self.poisson_ratio))

    @property
    def bending_stiffness(self) -> float:
        """E J_y [N m^2]."""
        return self.youngs_modulus * self.second_moment

    @property
    def stiffness_density(self) -> tuple[float, ...]:
        """Diagonal of the section stiffness, diag(G J_x, E J_y, E J_z, E A, G A, G A) (eq. 6)."""
        E, G, A, J = self.youngs_modulus, self.shear_modulus, self.area, self.second_moment
        return (G * 2 * J, E * J, E * J, E * A, G * A, G * A)

    @property
    def inertia_density(self) -> tuple[float, ...]:
        """Diagonal of the screw inertia density, rho diag(J_x, J_y, J_z, A, A, A)."""
        r, A, J = self.density, self.area, self.second_moment
        return (r * 2 * J, r * J, r * J, r * A, r * A, r * A)


def quadrature_grid(n_gauss: int, extra: tuple[float, ...] = (), breaks: tuple[float, ...] = ()
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Stations and weights on [0, 1]: the end points, n_gauss Gauss-Legendre nodes, extra stations.

    The end points and extra stations (markers, say) carry zero weight, so ``sum(w f(x)) * L`` is the
    n_gauss-point Gauss rule for the integral of f over the rod. ``breaks`` (normalised, in (0, 1))
    split the rod into pieces with n_gauss nodes each (a composite rule), so that an integral over a
    piece, e.g. along a tendon that ends inside the rod, is a Gauss rule too; each break is a station.
    Returns (xbar (S,), weights (S,)), sorted, with duplicates of existing stations removed.
    """
    if int(n_gauss) != n_gauss or n_gauss < 1:
        raise ValueError(f"n_gauss must be a positive integer, got {n_gauss}")
    nodes, weights = np.polynomial.legendre.leggauss(int(n_gauss))
    cuts = sorted({0.0, 1.0, *(float(b) for b in breaks if 1e-12 < b < 1.0 - 1e-12)})
    xs, ws = [], []
    for a, b in zip(cuts[:-1], cuts[1:]):
        xs += list(a + (b - a) * 0.5 * (nodes + 1))
        ws += list((b - a) * 0.5 * weights)
    xs += cuts
    ws += [0.0] * len(cuts)
    for x in extra:
        if not 0.0 <= x <= 1.0:
            raise ValueError(f"extra stations must lie in [0, 1] (normalised), got {x}")
        if min(abs(x - y) for y in xs) > 1e-12:
            xs.append(float(x))
            ws.append(0.0)
    order = np.argsort(xs)
    return np.asarray(xs)[order], np.asarray(ws)[order]


class RodStack:
    """R rods integrated together, each in its own base frame (paper, eqs. 2-7, 9).

    Args:
        sections: the R rods' :class:`RodSection`.
        bases: the R rods' :class:`StrainBasis`; each rod's coordinates are padded to
            ``m = max(basis.n)`` columns, so its local coordinate vector is ``q_loc[..., r, :m]``.
        grids: the R rods' (xbar, weights) from :func:`quadrature_grid`. Shorter grids are padded
            with zero-length, zero-weight steps at the tip, which change nothing.
        zanna_order: 4 (two-point Zanna/Magnus collocation, the default) or 2 (midpoint).
    """

    def __init__(self, sections, bases, grids, zanna_order: int = 4):
        if not len(sections) == len(bases) == len(grids):
            raise ValueError("sections, bases and grids must have the same length")
        if zanna_order not in (2, 4):
            raise ValueError(f"zanna_order must be 2 or 4, got {zanna_order}")
        for sec, basis in zip(sections, bases):
            if abs(basis.length - sec.length) > 1e-15 * sec.length:
                raise ValueError("each basis must be built for its rod's length")
        self.sections = tuple(sections)
        self.bases = tuple(bases)
        self.zanna_order = zanna_order
        self.R = len(sections)
        self.m = max(b.n for b in bases)
        self.S = max(len(g[0]) for g in grids)
        self.K = self.S - 1
        self.grids = tuple((np.asarray(x, float), np.asarray(w, float)) for x, w in grids)
        c = (0.5 - math.sqrt(3) / 6, 0.5 + math.sqrt(3) / 6) if zanna_order == 4 else (0.5, 0.5)
        self._magnus_c = math.sqrt(3) / 12 if zanna_order == 4 else 0.0
        h = torch.zeros(self.R, self.K, dtype=_F64)
        phi_z = torch.zeros(self.R, self.K, 2, 6, self.m, dtype=_F64)
        phi_s = torch.zeros(self.R, self.S, 6, self.m, dtype=_F64)
        w = torch.zeros(self.R, self.S, dtype=_F64)
        for r, (sec, basis, (xs, ws)) in enumerate(zip(sections, bases, self.grids)):
            L, k = sec.length, len(xs) - 1
            xa, xb = xs[:-1], xs[1:]
            h[r, :k] = torch.as_tensor((xb - xa) * L)
            for i in range(2):
                phi_z[r, :k, i, :, :basis.n] = basis(torch.as_tensor(xa + c[i] * (xb - xa)))
            phi_s[r, :k + 1, :, :basis.n] = basis(torch.as_tensor(xs))
            phi_s[r, k + 1:, :, :basis.n] = basis(torch.as_tensor(xs[-1:]))
            w[r, :k + 1] = torch.as_tensor(ws * L)
        self.h, self.phi_z, self.phi_s, self.weights = h, phi_z, phi_s, w
        self.xi_star = torch.tensor(REFERENCE_STRAIN, dtype=_F64)
        self.sigma = torch.tensor([s.stiffness_density for s in sections], dtype=_F64)   # (R, 6)
        self.rho_area = torch.tensor([s.density * s.area for s in sections], dtype=_F64)  # (R,)
        # Block-diagonal flattened bases, so that strains are one matrix product for all rods.
        self._phi_z_flat = torch.block_diag(*phi_z.permute(0, 4, 1, 2, 3).reshape(self.R, self.m, -1))
        self._phi_s_flat = torch.block_diag(*phi_s.permute(0, 3, 1, 2).reshape(self.R, self.m, -1))
        # Z = dOmega/dq is affine in q: Z = Z0 + sum_j q_j Z1_j (ad is bilinear), precomputed.
        p1, p2 = phi_z[:, :, 0], phi_z[:, :, 1]                          # (R, K, 6, m)
        ch2 = (self._magnus_c * h * h)[..., None, None]
        xs = self.xi_star.expand(self.R, self.K, 6)
        self._z0 = 0.5 * h[..., None, None] * (p1 + p2) + ch2 * (ad(xs) @ (p2 - p1))
        z1 = torch.stack([ch2 * (ad(p1[..., j]) @ p2 - ad(p2[..., j]) @ p1) for j in range(self.m)], 1)
        self._z1_flat = torch.block_diag(*z1.reshape(self.R, self.m, -1))  # (R*m, R*K*6*m)

    # -- stations -------------------------------------------------------------------------------
    def station(self, r: int, xbar: float) -> int:
        """Index of the station of rod r at normalised position xbar (must be a grid station)."""
        xs = self.grids[r][0]
        i = int(np.argmin(np.abs(xs - xbar)))
        if abs(xs[i] - xbar) > 1e-12:
            raise ValueError(f"X/L = {xbar} is not a station of rod {r}; add it as an extra station")
        return i

    def tip(self, r: int) -> int:
        """Index of the tip station (X = L) of rod r."""
        return len(self.grids[r][0]) - 1

    # -- strains and kinematics -----------------------------------------------------------------
    def strains(self, q_loc: torch.Tensor) -> torch.Tensor:
        """Strain twists xi = B_xi q + xi* at the stations (eq. 3). (..., R, m) -> (..., R, S, 6)."""
        xi = q_loc.reshape(*q_loc.shape[:-2], -1) @ self._phi_s_flat
        return xi.reshape(*q_loc.shape[:-1], self.S, 6) + self.xi_star

    def magnus(self, q_loc: torch.Tensor, jacobian: bool = True):
        """Zanna/Magnus increments of every step and their derivatives (eq. 4).

        ``Omega = h/2 (xi1 + xi2) + sqrt(3) h^2 / 12 ad_xi1 xi2`` with xi at the two Gauss points of the
        step; ``Z = dOmega/dq``. Returns Omega (..., R, K, 6) and Z (..., R, K, 6, m) (or None).
        """
        q_flat = q_loc.reshape(*q_loc.shape[:-2], -1)
        xi = (q_flat @ self._phi_z_flat).reshape(*q_loc.shape[:-1], self.K, 2, 6) + self.xi_star
        xi1, xi2 = xi[..., 0, :], xi[..., 1, :]
        h = self.h[..., None]
        omega = 0.5 * h * (xi1 + xi2) + (self._magnus_c * h * h) * ad_apply(xi1, xi2[..., None])[..., 0]
        if not jacobian:
            return omega, None
        Z = self._z0 + (q_flat @ self._z1_flat).reshape(*q_loc.shape[:-1], self.K, 6, self.m)
        return omega, Z

    def poses_and_increments(self, q_loc: torch.Tensor, jacobian: bool = True, base_twist=None):
        """Local poses at the stations and each step's contribution to the Jacobian.

        ``g_{s+1} = g_s exp(Omega_s)`` from ``g_0 = I``. The step increments, in the base frame, are
        ``Y_k = Ad_{g_k} T(Omega_k) Z_k`` (T the spatial-form dexp, so the perturbation enters at
        g_k), so that the base-frame Jacobian of station s is ``sum_{k<s} Y_k`` and its body
        Jacobian ``Ad_{g_s}^-1 sum_{k<s} Y_k`` (eq. 5: J(X) = Ad_{g(X)}^-1 int_0^X Ad_g B_xi ds,
        integrated step by step with the Magnus increments).

        ``base_twist`` (..., F, 6), optional: the exponential coordinates of F free joints (the
        object's), exponentiated in the same call (one batched exp instead of two). Returns g
        (..., R, S, 4, 4), Y (..., R, K, 6, m) (or None), and with base twists also exp(base_twist)
        (..., F, 4, 4) and the free joints' body Jacobians dexp(-base_twist) (..., F, 6, 6) (or None).
        """
        omega, Z = self.magnus(q_loc, jacobian)
        lead = omega.shape[:-3]
        if base_twist is None:
            twists = omega
        else:
            F = base_twist.shape[-2]
            twists = torch.cat([omega.reshape(*lead, -1, 6), base_twist], dim=-2)
        coef = se3_coefficients(twists)                 # exp and dexp share the angle functions
        E_all = exp_se3(twists, coef)
        if base_twist is None:
            E = E_all
        else:
            E, E_base = E_all[..., :-F, :, :].reshape(*omega.shape[:-1], 4, 4), E_all[..., -F:, :, :]
        g = [torch.eye(4, dtype=_F64).expand(*lead, self.R, 4, 4)]
        for k in range(self.K):
            g.append(g[-1] @ E[..., k, :, :])
        g = torch.stack(g, dim=-3)
        Y = T_base = None
        if jacobian:
            f_steps = coef if base_twist is None else coef[..., :-F, :].reshape(*omega.shape[:-1], 7)
            Y = Ad_dexp_apply(g[..., :-1, :, :], omega, Z, f_steps)
            if base_twist is not None:
                # dexp(-x) has the coefficients of dexp(x): they are even in the angle.
                T_base = dexp_apply(-base_twist, torch.eye(6, dtype=_F64).expand(*lead, F, 6, 6), coef[..., -F:, :])
        if base_twist is None:
            return g, Y
        return g, Y, E_base, T_base

    def kinematics(self, q_loc: torch.Tensor, jacobian: bool = True):
        """Local poses and geometric (body) Jacobians at every station (eqs. 4-5).

        Returns g (..., R, S, 4, 4) and J (..., R, S, 6, m) (or None); J maps the rod's own
        coordinate rates to the body twist of each section.
        """
        g, Y = self.poses_and_increments(q_loc, jacobian)
        if not jacobian:
            return g, None
        Js = torch.cat([torch.zeros_like(Y[..., :1, :, :]), torch.cumsum(Y, dim=-3)], dim=-3)
        return g, Ad_inv_apply(g, Js)

    # -- statics --------------------------------------------------------------------------------
    def stiffness(self) -> torch.Tensor:
        """Generalised stiffness of each rod, K_r = int B^T diag(Sigma) B dX (eq. 7). (R, m, m)."""
        wphi = self.phi_s * (self.weights[..., None, None] * self.sigma[:, None, :, None])
        return torch.einsum("rsim,rsin->rmn", self.phi_s, wphi)

    def elastic_energy(self, q_loc: torch.Tensor) -> torch.Tensor:
        """U = 1/2 int (xi - xi*)^T Sigma (xi - xi*) dX per rod [J]. (..., R, m) -> (..., R)."""
        d = self.strains(q_loc) - self.xi_star
        return 0.5 * (self.weights * (d * d * self.sigma[:, None, :]).sum(-1)).sum(-1)

    def gravity_local(self, g: torch.Tensor, Y: torch.Tensor, gravity: torch.Tensor) -> torch.Tensor:
        """Own-coordinate part of F_g = int rho A (dp/dq)^T g dX (eq. 9).

        Args: local poses g (..., R, S, 4, 4) and increments Y (..., R, K, 6, m) from
        :meth:`poses_and_increments`; gravity acceleration in each rod's base frame (..., R, 3)
        [m/s^2]. The weight of the stations beyond each step, as a wrench about the base origin,
        is accumulated from the tip: ``F = sum_k Y_k^T W_{k+1}``. Returns (..., R, m).
        """
        f = (self.weights * self.rho_area[:, None])[..., None] * gravity[..., None, :]   # (..., R, S, 3)
        w = torch.cat([torch.linalg.cross(g[..., :3, 3], f, dim=-1), f], dim=-1)        # (..., R, S, 6)
        w_beyond = torch.flip(torch.cumsum(torch.flip(w[..., 1:, :], [-2]), dim=-2), [-2])
        return (Y.transpose(-1, -2) @ w_beyond[..., None])[..., 0].sum(-2)

    def tendon_geometry(self, q_loc: torch.Tensor, offsets: torch.Tensor, rods: slice = slice(None)):
        """Tendon lengths and generalised forces per unit tension, for tendons parallel to the backbone.

        A tendon at constant section offset r runs along ``p + R r``; its length is
        ``l = int |gamma + kappa x r| dX`` and the virtual work of a tension T >= 0 gives the
        generalised force ``-T (dl/dq)^T = -T int B^T [r^ t; t] dX`` with t the unit tangent
        (eq. 8; SoRoSim's cable formula with SoRoSim's negative tension sign folded in).

        Args: q_loc (..., R, m); offsets (R', T, 3) [m] for the rods selected by ``rods`` (all by
        default). Returns lengths (..., R', T) [m] and forces per unit tension (..., R', T, m).
        """
        phi, weights = self.phi_s[rods], self.weights[rods]
        xi = self.strains(q_loc)[..., rods, None, :, :]                 # (..., R', 1, S, 6)
        r_hat = skew(offsets)[:, :, None, :, :]                       # (R, T, 1, 3, 3)
        v = xi[..., 3:] - (r_hat @ xi[..., :3, None])[..., 0]          # gamma + kappa x r, (..., R, T, S, 3)
        norm = torch.linalg.vector_norm(v, dim=-1)                    # (..., R, T, S)
        lengths = (weights[:, None, :] * norm).sum(-1)
        t = v / norm[..., None]
        dl_dxi = torch.cat([(r_hat @ t[..., None])[..., 0], t], dim=-1)
        dl_dq = torch.einsum("rs,rsim,...rtsi->...rtm", weights, phi, dl_dxi)
        return lengths, -dl_dq


    def tendon_geometry_of(self, q_loc: torch.Tensor, rods: torch.Tensor, offsets: torch.Tensor,
                           weights: torch.Tensor):
        """Tendon lengths and generalised forces per unit tension, one tendon per row (any rods).

        As :meth:`tendon_geometry`, for T tendons on rods ``rods`` (T,) (long), at section offsets
        ``offsets`` (T, 3) [m], integrated with ``weights`` (T, S) [m] (the rod's quadrature weights,
        zero outside the tendon's span). Returns lengths (..., T) [m] and forces (..., T, m).
        """
        phi = self.phi_s[rods]                                          # (T, S, 6, m)
        xi = self.strains(q_loc)[..., rods, :, :]                       # (..., T, S, 6)
        r_hat = skew(offsets)[:, None, :, :]                            # (T, 1, 3, 3)
        v = xi[..., 3:] - (r_hat @ xi[..., :3, None])[..., 0]
        norm = torch.linalg.vector_norm(v, dim=-1)                      # (..., T, S)
        lengths = (weights * norm).sum(-1)
        t = v / norm[..., None]
        dl_dxi = torch.cat([(r_hat @ t[..., None])[..., 0], t], dim=-1)
        dl_dq = torch.einsum("ts,tsim,...tsi->...tm", weights, phi, dl_dxi)
        return lengths, -dl_dq


class OpenRod:
    """One clamped rod with its base at a fixed world pose: a cantilever or a single free arm.

    Statics ``K q = B u + F_g + J_tip^T [0; R_tip^T f_tip]`` with tendon tensions u >= 0 and a dead
    tip force f_tip [N] in the world. Used for the analytical checks (arc, cantilever, elastica).
    """

    def __init__(self, section: RodSection, basis: StrainBasis, n_gauss: int = 5, base=None,
                 gravity=(0.0, 0.0, -9.81), tendon_offsets=(), zanna_order: int = 4, extra=()):
        self.stack = RodStack([section], [basis], [quadrature_grid(n_gauss, extra)], zanna_order)
        self.n = basis.n
        self.base = torch.eye(4, dtype=_F64) if base is None else torch.as_tensor(base, dtype=_F64)
        self.gravity = torch.as_tensor(gravity, dtype=_F64)
        self.offsets = torch.as_tensor(tendon_offsets, dtype=_F64).reshape(1, -1, 3)
        self.K = self.stack.stiffness()[0]

    def poses(self, q: torch.Tensor) -> torch.Tensor:
        """World poses at the stations. (..., n) -> (..., S, 4, 4)."""
        return self.base @ self.stack.kinematics(q[..., None, :], jacobian=False)[0][..., 0, :, :, :]

    def residual(self, q: torch.Tensor, tensions=None, tip_force=None) -> torch.Tensor:
        """Static residual ``B u + F_g + J_tip^T w_tip - K q``. (..., n) -> (..., n)."""
        q_loc = q[..., None, :]
        g, Y = self.stack.poses_and_increments(q_loc)
        g_base = (self.base[:3, :3].T @ self.gravity).expand(*q_loc.shape[:-1], 3)
        out = self.stack.gravity_local(g, Y, g_base)[..., 0, :] - q @ self.K
        if tensions is not None and self.offsets.shape[1]:
            _, b = self.stack.tendon_geometry(q_loc, self.offsets)
            out = out + (torch.as_tensor(tensions, dtype=_F64)[..., None] * b[..., 0, :, :]).sum(-2)
        if tip_force is not None:
            # Base-frame Jacobian of the tip: linear velocity of the tip point is J_lin - p^ J_ang.
            Js = Y[..., 0, :, :, :].sum(-3)
            p = g[..., 0, -1, :3, 3]
            dp = Js[..., 3:, :] - torch.linalg.cross(p[..., :, None].expand_as(Js[..., :3, :]), Js[..., :3, :], dim=-2)
            f = self.base[:3, :3].T @ torch.as_tensor(tip_force, dtype=_F64)
            out = out + (dp.transpose(-1, -2) @ f[..., None])[..., 0]
        return out
