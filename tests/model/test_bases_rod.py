"""Strain bases, quadrature, and the single-rod mechanics of ``ccrlib.model.bases`` / ``ccrlib.model.rod``.

Issue items 2-7 (rod part). References: numpy's Legendre module, exact polynomial integrals, the
closed-form section properties, the circular arc of a tendon-bent arm (T1; T1..T4 head the sections
below), linear cantilever theory (T2), shooting solutions of the elastica (scipy), the exact tip of a
rod with linear curvature (T3, scipy quad / ODE), and finite differences of the kinematics (T4).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from numpy.polynomial import legendre as npleg
from scipy.integrate import quad

from ccrlib.model import lie
from ccrlib.model.bases import STRAIN_COMPONENTS, StrainBasis, bending_basis, legendre
from ccrlib.model.rod import OpenRod, RodSection, RodStack, quadrature_grid
from helpers import (
    ARM_D,
    ARM_E,
    ARM_EI,
    ARM_L,
    ARM_NU,
    ARM_RHO,
    EPS,
    F64,
    R_T,
    central_difference,
    elastica,
    newton_solve,
    path_tol,
    rod_tip_ode,
    t64,
)

# Tolerances. Absolute ones of 1e-15..1e-13 compare closed forms with O(0.1-10) numbers made by
# elementwise operations (Legendre recurrences, strains, arcs) or by a few 4x4 products and quadrature
# sums: IEEE-rounded, so a few ulps on any CPU. Out-of-plane components of planar problems are exact
# zeros (products with exact zeros). Two evaluations along different code paths (batched vs single,
# a stack vs separate rods, analytic vs autograd) use helpers.path_tol, relative to their magnitude.


def arm(density: float = ARM_RHO) -> RodSection:
    return RodSection(ARM_L, ARM_D, ARM_E, ARM_NU, density)


def stack(basis, n_gauss=5, zanna_order=4, section=None, extra=()):
    return RodStack([section or arm()], [basis], [quadrature_grid(n_gauss, extra)], zanna_order)


def legval(x, j):
    c = np.zeros(j + 1)
    c[j] = 1.0
    return npleg.legval(x, c)


# =============================================================================================
# Strain basis and quadrature (item 2)
# =============================================================================================

def test_legendre_matches_numpy():
    x = np.concatenate([np.linspace(-1, 1, 41), np.random.default_rng(0).uniform(-1, 1, 20)])
    for order in range(0, 9):
        P = legendre(t64(x), order).numpy()
        assert P.shape == (len(x), order + 1)
        for j in range(order + 1):
            np.testing.assert_allclose(P[:, j], legval(x, j), rtol=0, atol=1e-14)    # |P| <= 1: 1.7e-15 seen


def test_legendre_batched_shape():
    x = t64(np.random.default_rng(1).uniform(-1, 1, (2, 3)))
    P = legendre(x, 4)
    assert P.shape == (2, 3, 5)
    np.testing.assert_allclose(P[1, 2].numpy(), [legval(float(x[1, 2]), j) for j in range(5)], rtol=0, atol=1e-14)


@pytest.mark.parametrize("n_gauss", [1, 3, 5, 8])
def test_legendre_orthogonal_under_gauss(n_gauss):
    """sum_k w_k P_i(2 x_k - 1) P_j(2 x_k - 1) = delta_ij / (2 i + 1) whenever i + j <= 2 N - 1."""
    xs, ws = quadrature_grid(n_gauss)
    P = legendre(t64(2 * xs - 1), 2 * n_gauss).numpy()
    for i in range(2 * n_gauss):
        for j in range(2 * n_gauss - i):
            ref = 1.0 / (2 * i + 1) if i == j else 0.0
            assert abs(np.sum(ws * P[:, i] * P[:, j]) - ref) < 1e-14, (i, j)   # sums of O(1) terms: 8e-16 seen


@pytest.mark.parametrize("n_gauss", [1, 2, 5, 10])
def test_quadrature_grid(n_gauss):
    xs, ws = quadrature_grid(n_gauss)
    assert len(xs) == len(ws) == n_gauss + 2
    assert xs[0] == 0.0 and xs[-1] == 1.0 and ws[0] == 0.0 and ws[-1] == 0.0
    assert np.all(np.diff(xs) > 0)
    # sums of at most 12 positive O(1) terms (numpy normalises the weights): a few ulps, 3e-16 seen
    assert abs(ws.sum() - 1.0) < 8 * EPS
    assert np.all(ws[1:-1] > 0)
    for k in range(2 * n_gauss):                      # exact up to degree 2N - 1
        assert abs(np.sum(ws * xs ** k) - 1.0 / (k + 1)) < 8 * EPS, k
    # ... and not beyond: for x^(2N) the Gauss error is (N!)^4 / ((2N + 1) ((2N)!)^2) (so it really is
    # the N-point Gauss-Legendre rule)
    k = 2 * n_gauss
    err = 1.0 / (k + 1) - np.sum(ws * xs ** k)
    ref = math.factorial(n_gauss) ** 4 / ((2 * n_gauss + 1) * math.factorial(2 * n_gauss) ** 2)
    assert err == pytest.approx(ref, rel=1e-3)


def test_quadrature_grid_extra_stations():
    xs0, ws0 = quadrature_grid(5)
    extra = (0.25, 0.5, 0.75, 1.0, 0.9)              # 0.5 is a Gauss node and 1.0 an end point
    xs, ws = quadrature_grid(5, extra)
    assert len(xs) == 7 + 3
    assert np.all(np.diff(xs) > 0)
    for x in (0.25, 0.75, 0.9):
        i = int(np.argmin(abs(xs - x)))
        assert abs(xs[i] - x) < 1e-15 and ws[i] == 0.0                         # stored as given: exact
    # the nonzero-weight stations are exactly the Gauss rule
    np.testing.assert_array_equal(xs[ws > 0], xs0[ws0 > 0])
    np.testing.assert_array_equal(ws[ws > 0], ws0[ws0 > 0])
    assert abs(ws.sum() - 1.0) < 8 * EPS
    with pytest.raises(ValueError):
        quadrature_grid(5, (1.2,))
    with pytest.raises(ValueError):
        quadrature_grid(0)


def test_strain_basis_columns_and_scaling():
    """Columns by component (torsion, bend-y, bend-z, elongation, shear-y, shear-z), then order;
    rows hold P_j(2 X / L - 1), the angular rows scaled by 1 / L (SoRoSim's convention, see ccrlib.model.bases)."""
    L = 0.37
    orders = (1, None, 2, 0, None, 1)
    B = StrainBasis(orders, L)
    expected = [("torsion", 0), ("torsion", 1), ("bend_z", 0), ("bend_z", 1), ("bend_z", 2),
                ("elongation", 0), ("shear_z", 0), ("shear_z", 1)]
    assert B.columns == expected
    assert B.n == 8
    for c, (name, j) in enumerate(expected):
        assert B.column(name, j) == c
    xbar = np.array([0.0, 0.13, 0.5, 0.8, 1.0])
    M = B(t64(xbar)).numpy()
    assert M.shape == (5, 6, 8)
    ref = np.zeros((5, 6, 8))
    for c, (name, j) in enumerate(expected):
        i = STRAIN_COMPONENTS.index(name)
        ref[:, i, c] = legval(2 * xbar - 1, j) * (1.0 / L if i < 3 else 1.0)
    np.testing.assert_allclose(M, ref, rtol=0, atol=1e-14)


def test_bending_basis_layout():
    """The arm basis (SoRoSim's column order): q = (ky P0, ky P1, kz P0, kz P1); torsion first when asked."""
    B = bending_basis(ARM_L, 1)
    assert B.columns == [("bend_y", 0), ("bend_y", 1), ("bend_z", 0), ("bend_z", 1)]
    Bt = bending_basis(ARM_L, 2, torsion=True)
    assert Bt.columns == [(c, j) for c in ("torsion", "bend_y", "bend_z") for j in range(3)]
    # q = (0, 0, q0, q1) is the curvature kz(X) = (q0 + q1 (2X/L - 1)) / L
    X = np.array([0.0, 0.1, 0.4])
    xi = (B(t64(X / ARM_L)) @ t64([0, 0, 0.7, -0.3])).numpy()
    np.testing.assert_allclose(xi[:, 2], (0.7 - 0.3 * (2 * X / ARM_L - 1)) / ARM_L, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.delete(xi, 2, axis=1), 0.0, rtol=0, atol=0)


@pytest.mark.parametrize("orders,length", [((1, 1, 1), 0.4), ((1, 1, 1, 1, 1, -1), 0.4),
                                           ((1, 1, 1.5, 1, 1, 1), 0.4), ((1,) * 6, 0.0), ((1,) * 6, -0.4)])
def test_strain_basis_validation(orders, length):
    with pytest.raises(ValueError):
        StrainBasis(orders, length)


# =============================================================================================
# Sections, stiffness, energy
# =============================================================================================

def test_section_properties():
    s = arm()
    A, I = math.pi * ARM_D ** 2 / 4, math.pi * ARM_D ** 4 / 64
    G = ARM_E / (2 * (1 + ARM_NU))
    assert s.area == pytest.approx(A, rel=1e-15)
    assert s.second_moment == pytest.approx(I, rel=1e-15)
    assert s.shear_modulus == pytest.approx(G, rel=1e-15)
    assert s.bending_stiffness == pytest.approx(0.1066670, abs=1e-7)            # E pi d^4 / 64, by hand
    assert ARM_RHO * s.area == pytest.approx(0.10005, abs=1e-5)                  # rho A of the arm
    np.testing.assert_allclose(s.stiffness_density, (2 * G * I, ARM_E * I, ARM_E * I, ARM_E * A, G * A, G * A),
                               rtol=1e-15)
    np.testing.assert_allclose(s.inertia_density, ARM_RHO * np.array([2 * I, I, I, A, A, A]), rtol=1e-15)


@pytest.mark.parametrize("kw", [dict(length=-0.4), dict(length=0.0), dict(diameter=-1e-3),
                                dict(youngs_modulus=0.0), dict(poisson_ratio=0.6), dict(poisson_ratio=-1.0),
                                dict(density=float("nan")), dict(length=float("inf"))])
def test_section_validation(kw):
    args = dict(length=ARM_L, diameter=ARM_D, youngs_modulus=ARM_E, poisson_ratio=ARM_NU, density=ARM_RHO)
    args.update(kw)
    with pytest.raises(ValueError):
        RodSection(**args)


def test_stack_validation():
    with pytest.raises(ValueError):
        RodStack([arm()], [bending_basis(ARM_L, 1)], [quadrature_grid(5)], zanna_order=3)
    with pytest.raises(ValueError):
        RodStack([arm()], [bending_basis(0.3, 1)], [quadrature_grid(5)])      # basis of another length
    with pytest.raises(ValueError):
        RodStack([arm(), arm()], [bending_basis(ARM_L, 1)], [quadrature_grid(5)])


def test_arm_stiffness_matches_the_closed_form():
    """K = (EI / L) diag(1, 1/3, 1, 1/3) = diag(0.266668, 0.088889, 0.266668, 0.088889): EI / L times
    the mean of P_j(2 X / L - 1)^2 over the arm (1 and 1/3), values by hand."""
    K = stack(bending_basis(ARM_L, 1)).stiffness()[0].numpy()
    EI_L = ARM_EI / ARM_L
    np.testing.assert_allclose(K, np.diag([EI_L, EI_L / 3, EI_L, EI_L / 3]), rtol=1e-14, atol=1e-15 * EI_L)
    np.testing.assert_allclose(np.diag(K), [0.266668, 0.088889, 0.266668, 0.088889], rtol=0, atol=2e-6)


def test_stiffness_closed_form_all_strains():
    """K_cc = Sigma_i s_i^2 L / (2 j + 1) (Legendre orthogonality), s_i = 1/L on angular rows."""
    L = ARM_L
    B = StrainBasis((2, 1, 3, 1, 0, 2), L)
    K = stack(B, n_gauss=5).stiffness()[0].numpy()
    sigma = arm().stiffness_density
    ref = np.zeros(B.n)
    for c, (name, j) in enumerate(B.columns):
        i = STRAIN_COMPONENTS.index(name)
        s = 1.0 / L if i < 3 else 1.0
        ref[c] = sigma[i] * s * s * L / (2 * j + 1)
    np.testing.assert_allclose(K, np.diag(ref), rtol=1e-13, atol=1e-13 * ref.max())


def test_elastic_energy_is_the_quadratic_form_of_K():
    B = StrainBasis((1, 2, 2, 1, 1, 1), ARM_L)
    st = stack(B, n_gauss=5)
    q = t64(np.random.default_rng(2).normal(size=(3, B.n)))
    K = st.stiffness()[0]
    U = st.elastic_energy(q[:, None, :])[:, 0]
    torch.testing.assert_close(U, 0.5 * torch.einsum("bi,ij,bj->b", q, K, q), rtol=1e-13, atol=0)
    H = torch.autograd.functional.hessian(lambda x: st.elastic_energy(x[None, :])[0], q[0])
    torch.testing.assert_close(H, K, rtol=1e-13, atol=1e-13 * float(K.abs().max()))


def test_strains_are_basis_times_q_plus_reference():
    B = StrainBasis((1, 2, 2, 1, 1, 1), ARM_L)
    st = stack(B, n_gauss=4, extra=(0.3,))
    xs, _ = quadrature_grid(4, (0.3,))
    q = t64(np.random.default_rng(3).normal(size=B.n))
    xi = st.strains(q[None, None, :])[0, 0]
    ref = B(t64(xs)) @ q + t64([0, 0, 0, 1, 0, 0])
    torch.testing.assert_close(xi, ref, rtol=0, atol=path_tol(ref))             # two products of |ref| ~ 10


# =============================================================================================
# T1: tendon-bent arc (item 3)
# =============================================================================================

@pytest.mark.parametrize("phi_deg", [0, 90, 180, 270])
def test_tendon_bent_arc(phi_deg):
    """A pulled tendon bends the free arm (no gravity) into a circle of curvature T r_t / EI, towards
    the tendon: q_kz0 = L kappa for 0 deg (towards +y), q_ky0 = -L kappa for 90 deg (towards +z)."""
    T = 5.0
    phi = math.radians(phi_deg)
    d = np.array([0.0, math.cos(phi), math.sin(phi)])
    rod = OpenRod(arm(), bending_basis(ARM_L, 1), gravity=(0.0, 0.0, 0.0), tendon_offsets=[list(R_T * d)])
    q = newton_solve(lambda q: rod.residual(q, tensions=t64([T])), torch.zeros(4, dtype=F64))
    kappa = T * R_T / ARM_EI
    assert kappa == pytest.approx(0.0843747, abs=1e-7)                              # T1: r_t T / EI
    # bending vector: curvature about z moves the tangent towards +y, about -y towards +z
    q_ref = np.array([-ARM_L * kappa * d[2], 0.0, ARM_L * kappa * d[1], 0.0])
    np.testing.assert_allclose(q.numpy(), q_ref, rtol=0, atol=1e-13)           # Newton to 1e-14 over EI/L ~ 0.3
    # exact circular arc in the plane spanned by x and d
    tip = rod.poses(q)[-1].numpy()
    x_ref = math.sin(kappa * ARM_L) / kappa
    lateral = (1 - math.cos(kappa * ARM_L)) / kappa
    np.testing.assert_allclose(tip[:3, 3], [x_ref, lateral * d[1], lateral * d[2]], rtol=0, atol=1e-9)
    if phi_deg == 0:
        np.testing.assert_allclose(tip[:2, 3], [0.399924067, 0.006749335], rtol=0, atol=2e-9)
    # tip tangent turned by kappa L towards the tendon
    t = tip[:3, 0]
    np.testing.assert_allclose(t, [math.cos(kappa * ARM_L), math.sin(kappa * ARM_L) * d[1],
                                   math.sin(kappa * ARM_L) * d[2]], rtol=0, atol=1e-12)


def test_tendon_bent_arc_with_a_base_pose():
    """The base pose places the same arc in the world (CR1's clamp: local x = W+z, y = W+x, z = W+y)."""
    base = t64([[0, 1, 0, 0.1], [0, 0, 1, -0.2], [1, 0, 0, 0.3], [0, 0, 0, 1]])
    T = 4.0
    rod = OpenRod(arm(), bending_basis(ARM_L, 1), base=base, gravity=(0.0, 0.0, 0.0),
                  tendon_offsets=[[0.0, R_T, 0.0]])
    q = newton_solve(lambda q: rod.residual(q, tensions=t64([T])), torch.zeros(4, dtype=F64))
    k = T * R_T / ARM_EI
    tip = rod.poses(q)[-1, :3, 3].numpy()
    # local (x, y) = (sin kL / k, (1 - cos kL) / k): world = (0.1 + y, -0.2, 0.3 + x)
    np.testing.assert_allclose(tip, [0.1 + (1 - math.cos(k * ARM_L)) / k, -0.2, 0.3 + math.sin(k * ARM_L) / k],
                               rtol=0, atol=1e-9)


def test_tendon_lengths_and_forces_on_an_arc():
    """On a constant-curvature arc, a tendon at offset r has length L |e_x + kappa x r|, and its force
    per unit tension is -(dl/dq) (checked against autograd of the lengths)."""
    B = bending_basis(ARM_L, 2, torsion=True)
    st = stack(B, n_gauss=6)
    offsets = t64([[[0, R_T, 0], [0, 0, R_T], [0, -R_T * 0.6, R_T * 0.8]]])
    kappa = np.array([0.0, -0.7, 1.3])                                          # 1/m, constant
    q = torch.zeros(B.n, dtype=F64)
    q[B.column("bend_y", 0)] = ARM_L * kappa[1]
    q[B.column("bend_z", 0)] = ARM_L * kappa[2]
    lengths, forces = st.tendon_geometry(q[None, None, :], offsets)
    for i, r in enumerate(offsets[0].numpy()):
        ref = ARM_L * np.linalg.norm(np.array([1.0, 0, 0]) + np.cross(kappa, r))
        assert float(lengths[0, 0, i]) == pytest.approx(ref, rel=1e-14)
    # at a general (twisted, varying) state, forces = -d lengths / dq
    qg = t64(np.random.default_rng(4).normal(scale=0.5, size=B.n))
    J = torch.autograd.functional.jacobian(lambda x: st.tendon_geometry(x[None, None, :], offsets)[0][0, 0], qg)
    _, f = st.tendon_geometry(qg[None, None, :], offsets)
    torch.testing.assert_close(f[0, 0], -J, rtol=0, atol=path_tol(J))           # analytic vs autograd
    torch.testing.assert_close(f[0, 0], -central_difference(
        lambda x: st.tendon_geometry(x[None, None, :], offsets)[0][0, 0], qg), rtol=0, atol=1e-9)


def test_tendon_forces_with_extension_and_shear():
    """With linear strains active the tendon tangent is no longer e_x; forces still equal -dl/dq."""
    B = StrainBasis((1, 1, 1, 1, 1, 1), ARM_L)
    st = stack(B, n_gauss=5)
    offsets = t64([[[0, R_T, 0], [0, 0, -R_T]]])
    q = t64(np.random.default_rng(5).normal(scale=0.1, size=B.n))
    fun = lambda x: st.tendon_geometry(x[None, None, :], offsets)[0][0, 0]
    _, f = st.tendon_geometry(q[None, None, :], offsets)
    torch.testing.assert_close(f[0, 0], -central_difference(fun, q), rtol=0, atol=1e-10)


# =============================================================================================
# T2: horizontal cantilever under self-weight (item 4)
# =============================================================================================

def cantilever(density, order=1, n_gauss=5):
    """Clamp with local x = world +x, so gravity (world -z) is transverse; bends about local y."""
    rod = OpenRod(arm(density), bending_basis(ARM_L, order), n_gauss=n_gauss, gravity=(0.0, 0.0, -9.81))
    q = newton_solve(lambda q: rod.residual(q), torch.zeros(rod.n, dtype=F64))
    tip = rod.poses(q)[-1].numpy()
    deflection = -tip[2, 3]
    slope = math.atan2(-tip[2, 0], tip[0, 0])
    return q, tip, deflection, slope


def test_small_load_cantilever_is_linear_theory():
    """rho = 1: w = rho A g, tip deflection w L^4 / 8 EI and slope w L^3 / 6 EI. The order-1 basis is
    exact here: tip slope and deflection are integrals of kappa against 1 and (L - X), both in the
    span, so the Ritz projection keeps them."""
    rho = 1.0
    w = rho * math.pi * ARM_D ** 2 / 4 * 9.81
    q, tip, deflection, slope = cantilever(rho)
    d_ref, s_ref = w * ARM_L ** 4 / (8 * ARM_EI), w * ARM_L ** 3 / (6 * ARM_EI)
    assert d_ref == pytest.approx(7.48900e-7, rel=1e-5)                              # T2 at rho = 1
    assert deflection == pytest.approx(d_ref, rel=1e-6)
    assert slope == pytest.approx(s_ref, rel=1e-6)
    assert abs(tip[1, 3]) < 1e-15 and np.all(q.numpy()[2:] == 0.0)            # stays in the x-z plane
    # the Ritz curvature is the L2 projection of w (L - X)^2 / (2 EI) onto P0, P1
    k0 = w * ARM_L ** 2 / (6 * ARM_EI)                                          # mean curvature
    k1 = -w * ARM_L ** 2 / (4 * ARM_EI)                                         # P1 coefficient
    np.testing.assert_allclose(q.numpy()[:2], [ARM_L * k0, ARM_L * k1], rtol=1e-6)


def test_self_weight_cantilever_nonlinear():
    """Full arm density (w = 0.981486 N/m): the order-1 GVS numbers of an independent numpy
    implementation (29.315 mm; q_ky = (0.097821, -0.146834)), and convergence to the elastica (scipy
    shooting here; 29.318 mm, 0.097827 rad, as an independent elastica solution gave) as the order rises."""
    w = ARM_RHO * math.pi * ARM_D ** 2 / 4 * 9.81
    assert w == pytest.approx(0.981486, abs=1e-6)
    d_el, _, th_el = elastica(alpha_weight=w * ARM_L ** 3 / ARM_EI)
    assert d_el * ARM_L == pytest.approx(29.318e-3, abs=1e-6)
    assert th_el == pytest.approx(0.097827, abs=1e-6)
    q, _, deflection, _ = cantilever(ARM_RHO, order=1)
    np.testing.assert_allclose(q.numpy()[:2], [0.097821, -0.146834], rtol=0, atol=2e-6)
    assert deflection == pytest.approx(29.315e-3, abs=1e-6)
    _, _, d1, s1 = cantilever(ARM_RHO, order=1, n_gauss=12)
    _, _, d3, s3 = cantilever(ARM_RHO, order=3, n_gauss=12)
    assert abs(d1 - d_el * ARM_L) > 100 * abs(d3 - d_el * ARM_L)
    assert abs(d3 - d_el * ARM_L) < 1e-8                         # 29.3178 mm: 3e-7 relative
    assert abs(s3 - th_el) < 1e-8


def test_axial_tip_load_stretches_by_PL_over_EA():
    """Elongation only: a dead axial tip force P gives the uniform strain P / EA, exactly."""
    B = StrainBasis((None, None, None, 1, None, None), ARM_L)
    rod = OpenRod(arm(), B, gravity=(0.0, 0.0, 0.0))
    A = math.pi * ARM_D ** 2 / 4
    P = 150.0
    q = newton_solve(lambda q: rod.residual(q, tip_force=t64([P, 0.0, 0.0])), torch.zeros(2, dtype=F64))
    # atol for the zero: Newton's 1e-14 residual over the axial stiffness E A / L ~ 1e6 N is 1e-20
    np.testing.assert_allclose(q.numpy(), [P / (ARM_E * A), 0.0], rtol=1e-13, atol=1e-17)
    tip = rod.poses(q)[-1, :3, 3].numpy()
    np.testing.assert_allclose(tip, [ARM_L * (1 + P / (ARM_E * A)), 0, 0], rtol=0, atol=1e-15)


def test_small_tip_load_with_shear_is_timoshenko():
    """Bending (order 1) and shear (order 0) under a small transverse tip force: the linear
    Timoshenko tip deflection P L^3 / 3 EI + P L / G A (no shear factor in Sigma), exact in the span.
    The force acts along world +y on a clamp turned by pi/2 about x (so along local -z)."""
    base = lie.exp_se3(t64([math.pi / 2, 0, 0, 0, 0, 0]))                   # local z = world -y
    B = StrainBasis((None, 1, 1, None, 0, 0), ARM_L)
    rod = OpenRod(arm(), B, base=base, gravity=(0.0, 0.0, 0.0))
    P = 1e-6
    q = newton_solve(lambda q: rod.residual(q, tip_force=t64([0.0, P, 0.0])), torch.zeros(B.n, dtype=F64),
                     tol=1e-22)
    s = arm()
    ref = P * ARM_L ** 3 / (3 * ARM_EI) + P * ARM_L / (s.shear_modulus * s.area)
    tip = rod.poses(q)[-1, :3, 3].numpy()
    assert tip[1] == pytest.approx(ref, rel=1e-8)
    # out of plane only through Newton's 1e-22 residual and cos(pi / 2) = 6e-17 times the 2e-7 m deflection
    assert abs(tip[2]) < 1e-20 and tip[0] == pytest.approx(ARM_L, abs=1e-12)
    # the shear strain is the shear force over G A: local -z, i.e. q_shear_z = -P / G A
    assert float(q[B.column("shear_z", 0)]) == pytest.approx(-P / (s.shear_modulus * s.area), rel=1e-8)


# =============================================================================================
# Large-deflection elastica with a dead tip load (item 5)
# =============================================================================================

def test_elastica_tip_load_converges_with_order():
    """P L^2 / EI = 1, no gravity: tip deflection -> 0.30172 L (Bisshopp & Drucker) as the order rises."""
    d_ref, x_ref, _ = elastica(alpha_tip=1.0)
    assert d_ref == pytest.approx(0.30172, abs=5e-6)                                 # literature value
    P = ARM_EI / ARM_L ** 2
    errors, deflections = {}, {}
    for order in range(1, 6):
        rod = OpenRod(arm(), bending_basis(ARM_L, order), n_gauss=20, gravity=(0.0, 0.0, 0.0))
        q = newton_solve(lambda q: rod.residual(q, tip_force=t64([0.0, 0.0, -P])), torch.zeros(rod.n, dtype=F64))
        tip = rod.poses(q)[-1, :3, 3].numpy()
        deflections[order] = -tip[2] / ARM_L
        errors[order] = abs(deflections[order] - d_ref)
        assert abs(tip[0] / ARM_L - x_ref) < max(2 * errors[order], 1e-6)
        assert abs(tip[1]) < 1e-15
    print("elastica tip-deflection errors / L by order:", {k: f"{v:.2e}" for k, v in errors.items()})
    assert abs(deflections[5] - 0.30172) < 2e-4                   # against the printed literature value
    assert errors[5] < 1e-6                                       # against the precise shooting solution
    # monotone-ish: each order no worse than the previous one (up to the Zanna floor of N = 20)
    for k in range(2, 6):
        assert errors[k] <= 1.2 * errors[k - 1] + 1e-7, errors
    assert max(errors[k] for k in (3, 4, 5)) < errors[1] / 100


# =============================================================================================
# T3: Zanna order of convergence (item 6)
# =============================================================================================

Q_T3 = (0.0, 0.0, 0.958761, -0.604222)


def exact_tip_linear_curvature(q0, q1, L=ARM_L):
    theta = lambda X: (q0 * X + q1 * (X * X / L - X)) / L
    x = quad(lambda X: math.cos(theta(X)), 0, L, epsabs=1e-14, epsrel=1e-14, limit=200)[0]
    y = quad(lambda X: math.sin(theta(X)), 0, L, epsabs=1e-14, epsrel=1e-14, limit=200)[0]
    return np.array([x, y])


def zanna_errors(zanna_order, grids=(5, 10, 20)):
    exact = exact_tip_linear_curvature(Q_T3[2], Q_T3[3])
    errs, hs = [], []
    for n in grids:
        st = stack(bending_basis(ARM_L, 1), n_gauss=n, zanna_order=zanna_order)
        g, _ = st.kinematics(t64([Q_T3]), jacobian=False)
        tip = g[0, -1].numpy()
        assert abs(tip[2, 3]) < 1e-15
        # planar: the rotation is exact (2-point Gauss integrates the linear curvature exactly)
        assert math.atan2(tip[1, 0], tip[0, 0]) == pytest.approx(Q_T3[2], abs=1e-13)
        errs.append(np.linalg.norm(tip[:2, 3] - exact))
        hs.append(np.diff(quadrature_grid(n)[0]).max())
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    return exact, errs, slope


def test_zanna4_converges_like_h4():
    exact, errs, slope = zanna_errors(4)
    np.testing.assert_allclose(exact, [0.3212452, 0.2112381], rtol=0, atol=1e-7)        # T3: independent exact tip
    print(f"Zanna-4 tip errors at N = 5/10/20: {errs}, slope {slope:.2f}")
    assert 3.5 <= slope <= 4.6
    assert errs[0] < 2e-5 and errs[2] < 1e-7


def test_zanna2_converges_like_h2():
    _, errs, slope = zanna_errors(2)
    print(f"Zanna-2 tip errors at N = 5/10/20: {errs}, slope {slope:.2f}")
    assert 1.6 <= slope <= 2.4


# =============================================================================================
# T4: kinematics and body Jacobians (item 7, rod part)
# =============================================================================================

def fd_body_jacobian(st, q, eps=1e-6):
    """vee(log(g(q - eps e_j)^-1 g(q + eps e_j))) / (2 eps) at every station: (S, 6, m)."""
    cols = []
    for j in range(q.shape[-1]):
        d = torch.zeros_like(q)
        d[j] = eps
        gp, _ = st.kinematics((q + d)[None, :], jacobian=False)
        gm, _ = st.kinematics((q - d)[None, :], jacobian=False)
        cols.append(lie.log_se3(lie.inv_se3(gm[0]) @ gp[0]) / (2 * eps))
    return torch.stack(cols, dim=-1)


@pytest.mark.parametrize("case", ["bending", "torsion", "all-strains", "zanna2"])
def test_body_jacobian_against_finite_differences(case):
    rng = np.random.default_rng(6)
    if case == "bending":
        B, q = bending_basis(ARM_L, 1), t64([0.3, -0.2, 0.9, -0.5])              # the T4 state
    elif case == "torsion":
        B = bending_basis(ARM_L, 1, torsion=True)
        q = t64([0.4, -0.3, 0.3, -0.2, 0.9, -0.5])
    else:
        B = StrainBasis((1, 2, 1, 1, 0, 1), ARM_L)
        q = t64(rng.normal(scale=0.3, size=B.n))
    st = stack(B, n_gauss=5, zanna_order=2 if case == "zanna2" else 4, extra=(0.25, 0.75))
    g, J = st.kinematics(q[None, :])
    assert J.shape == (1, st.S, 6, B.n)
    torch.testing.assert_close(J[0], fd_body_jacobian(st, q), rtol=0, atol=1e-9)
    torch.testing.assert_close(J[0, 0], torch.zeros(6, B.n, dtype=F64), rtol=0, atol=0)   # clamped base
    torch.testing.assert_close(g[0, 0], torch.eye(4, dtype=F64), rtol=0, atol=0)


def test_kinematics_converge_to_the_exact_3d_tip():
    """T4 state: the Zanna-4 tip converges (like h^4) to the tip of the ODE R' = R kappa^, p' = R e_x."""
    q = np.array([0.3, -0.2, 0.9, -0.5])
    kappa = lambda X: np.array([0.0, q[0] + q[1] * (2 * X / ARM_L - 1), q[2] + q[3] * (2 * X / ARM_L - 1)]) / ARM_L
    exact = rod_tip_ode(kappa, ARM_L)
    errs, hs = [], []
    for n in (5, 10, 20):
        g, _ = stack(bending_basis(ARM_L, 1), n_gauss=n).kinematics(t64(q)[None, :], jacobian=False)
        errs.append(np.abs(g[0, -1].numpy() - exact).max())
        hs.append(np.diff(quadrature_grid(n)[0]).max())
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    print(f"T4 tip pose errors at N = 5/10/20: {errs}, slope {slope:.2f}")
    assert errs[2] < 1e-7
    assert 3.5 <= slope <= 4.6


def test_stack_of_rods_equals_separate_rods():
    """Rods of different bases and grids integrated together (padded) give each rod's own result."""
    s1, s2 = arm(), RodSection(0.22, 1.6e-3, 50e9, 0.3, 6450.0)
    b1, b2 = bending_basis(ARM_L, 2, torsion=True), bending_basis(0.22, 0)
    g1, g2 = quadrature_grid(5, (0.25, 0.5, 0.75)), quadrature_grid(3)
    both = RodStack([s1, s2], [b1, b2], [g1, g2])
    rng = np.random.default_rng(7)
    q1, q2 = t64(rng.normal(scale=0.4, size=b1.n)), t64(rng.normal(scale=0.4, size=b2.n))
    q = torch.zeros(2, both.m, dtype=F64)
    q[0, :b1.n], q[1, :b2.n] = q1, q2
    g, J = both.kinematics(q)
    for r, (s, b, gr, qr) in enumerate([(s1, b1, g1, q1), (s2, b2, g2, q2)]):
        one = RodStack([s], [b], [gr])
        go, Jo = one.kinematics(qr[None, :])
        S = len(gr[0])
        torch.testing.assert_close(g[r, :S], go[0], rtol=0, atol=path_tol(go, 1.0))
        torch.testing.assert_close(J[r, :S, :, :b.n], Jo[0], rtol=0, atol=path_tol(Jo, 1.0))
        torch.testing.assert_close(J[r, :, :, b.n:], torch.zeros_like(J[r, :, :, b.n:]), rtol=0, atol=0)  # padding
        # padding steps change nothing: the remaining stations repeat the tip
        torch.testing.assert_close(g[r, S:], go[0, -1].expand_as(g[r, S:]), rtol=0, atol=path_tol(go, 1.0))
        assert both.tip(r) == S - 1
    K2 = RodStack([s2], [b2], [g2]).stiffness()[0]
    torch.testing.assert_close(both.stiffness()[1, :b2.n, :b2.n], K2, rtol=1e-13, atol=path_tol(K2))


def test_kinematics_batched():
    st = stack(bending_basis(ARM_L, 1, torsion=True), n_gauss=5)
    q = t64(np.random.default_rng(8).normal(scale=0.5, size=(2, 3, 1, 6)))
    g, J = st.kinematics(q)
    assert g.shape == (2, 3, 1, st.S, 4, 4) and J.shape == (2, 3, 1, st.S, 6, 6)
    for i in range(2):
        for j in range(3):
            gi, Ji = st.kinematics(q[i, j])
            torch.testing.assert_close(g[i, j], gi, rtol=0, atol=path_tol(gi, 1.0))
            torch.testing.assert_close(J[i, j], Ji, rtol=0, atol=path_tol(Ji, 1.0))


# =============================================================================================
# OpenRod generalised forces: gravity, tip force, tendons (consistency with potentials)
# =============================================================================================

def open_rod_3d():
    base = lie.exp_se3(t64([0.3, -1.1, 0.4, 0.05, -0.02, 0.1]))                # a tilted clamp
    B = bending_basis(ARM_L, 2, torsion=True)
    return OpenRod(arm(), B, n_gauss=6, base=base, gravity=(0.0, 0.0, -9.81),
                   tendon_offsets=[[0, R_T, 0], [0, 0, R_T]], extra=(0.5,))


def test_open_rod_gravity_is_minus_gradient_of_potential():
    rod = open_rod_3d()
    st = rod.stack
    q = t64(np.random.default_rng(9).normal(scale=0.6, size=rod.n))
    w = st.weights[0] * st.rho_area[0]

    def V(x):
        p = rod.poses(x)[..., :3, 3]
        return -(w * (p @ rod.gravity)).sum()

    F_g = rod.residual(q) + q @ rod.K                                             # residual = F_g - K q
    ref = -torch.func.grad(V)(q)                  # autograd of V against the closed form: two formulas
    torch.testing.assert_close(F_g, ref, rtol=1e-12, atol=path_tol(ref, q @ rod.K))


def test_open_rod_tip_force_is_gradient_of_its_work():
    rod = open_rod_3d()
    q = t64(np.random.default_rng(10).normal(scale=0.6, size=rod.n))
    f = t64([0.3, -0.7, 0.2])
    dF = rod.residual(q, tip_force=f) - rod.residual(q)
    work = lambda x: rod.poses(x)[-1, :3, 3] @ f
    ref = torch.func.grad(work)(q)                # a difference of two residuals: its terms' size rounds
    torch.testing.assert_close(dF, ref, rtol=1e-12, atol=path_tol(ref, rod.residual(q)))


def test_open_rod_tendon_force_is_minus_tension_times_dl_dq():
    rod = open_rod_3d()
    q = t64(np.random.default_rng(11).normal(scale=0.6, size=rod.n))
    T = t64([2.0, 3.5])
    dF = rod.residual(q, tensions=T) - rod.residual(q)
    length = lambda x: rod.stack.tendon_geometry(x[None, None, :], rod.offsets)[0][0, 0]
    ref = -(T @ torch.autograd.functional.jacobian(length, q))
    torch.testing.assert_close(dF, ref, rtol=1e-12, atol=path_tol(ref, rod.residual(q)))
