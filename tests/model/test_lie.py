"""SE(3) / se(3) identities of ``ccrlib.model.lie`` (issue: validation suite, item 1).

Every check compares against an independent construction: ``torch.linalg.matrix_exp`` of the
4x4 / 6x6 generator, matrix inverses, commutators of 4x4 matrices, central finite differences, and
the defining series of dexp. The rotation angles cover the small-angle series (1e-9, 1e-5, 1e-3,
0.3), both sides of the library's series / closed-form switches (|w| = 0.5 for exp and dexp,
sin|w| = 0.1 for log), and large angles (2.5, 3.1), each with a random translation part.
"""

from __future__ import annotations

import math

import pytest
import torch

from ccrlib.model import lie
from helpers import F64, central_difference, path_tol, random_twist, random_unit, t64

SMALL = [1e-9, 1e-5, 1e-3]
MEDIUM = [0.3]
LARGE = [2.5, 3.1]
# Both sides of the series/closed-form switches: |w|^2 = 0.25 (exp, dexp) and sin^2|w| = 0.01 (log),
# and the log's translation series at |w|^2 = 0.01.
SWITCHES = [0.5 - 1e-9, 0.5 + 1e-9, math.asin(0.1) - 1e-9, math.asin(0.1) + 1e-9,
            math.pi - math.asin(0.1) - 1e-9, math.pi - math.asin(0.1) + 1e-9, 0.1 - 1e-9, 0.1 + 1e-9]
ANGLES = SMALL + MEDIUM + LARGE + SWITCHES
ids = [f"{a:.10g}" for a in ANGLES]

# Against independent constructions (matrix_exp, inverses, series) of entries of O(1..10): the
# library's rounding plus the reference's, observed at most 1e-14 on every MKL / ATen kernel tried.
# The layout checks (atol=0) compare copies and negations of the same numbers, which are exact.
TOL = 1e-12


def gen(angle: float, salt: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(int(1e6 * angle) % 100003 + 7919 * salt)


def twists(angle: float, count: int = 5, salt: int = 0) -> torch.Tensor:
    """(count, 6) twists of rotation angle ``angle`` and random translations."""
    return random_twist(angle, gen(angle, salt), count)


def expm(x: torch.Tensor) -> torch.Tensor:
    """Reference exponential: matrix exponential of the 4x4 generator."""
    return torch.linalg.matrix_exp(lie.hat(x))


def commutator(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a @ b - b @ a


# -- elementary maps --------------------------------------------------------------------------

def test_skew_hat_vee_ad_layouts():
    g = torch.Generator().manual_seed(0)
    w, x = torch.randn(5, 3, generator=g, dtype=F64), torch.randn(5, 3, generator=g, dtype=F64)
    torch.testing.assert_close(lie.skew(w) @ x[..., None], torch.linalg.cross(w, x)[..., None], rtol=0, atol=TOL)
    torch.testing.assert_close(lie.unskew(lie.skew(w)), w, rtol=0, atol=0)
    xi = torch.randn(5, 6, generator=g, dtype=F64)
    H = lie.hat(xi)
    torch.testing.assert_close(H[..., :3, :3], lie.skew(xi[..., :3]), rtol=0, atol=0)   # (angular; linear)
    torch.testing.assert_close(H[..., :3, 3], xi[..., 3:], rtol=0, atol=0)
    torch.testing.assert_close(H[..., 3, :], torch.zeros(5, 4, dtype=F64), rtol=0, atol=0)
    torch.testing.assert_close(lie.vee(H), xi, rtol=0, atol=0)
    A = lie.ad(xi)
    torch.testing.assert_close(A[..., :3, :3], lie.skew(xi[..., :3]), rtol=0, atol=0)
    torch.testing.assert_close(A[..., 3:, :3], lie.skew(xi[..., 3:]), rtol=0, atol=0)
    torch.testing.assert_close(A[..., :3, 3:], torch.zeros(5, 3, 3, dtype=F64), rtol=0, atol=0)
    torch.testing.assert_close(A[..., 3:, 3:], lie.skew(xi[..., :3]), rtol=0, atol=0)


def test_ad_is_the_commutator():
    g = torch.Generator().manual_seed(1)
    x, y = torch.randn(6, 6, generator=g, dtype=F64), torch.randn(6, 6, generator=g, dtype=F64)
    lhs = (lie.ad(x) @ y[..., None])[..., 0]
    torch.testing.assert_close(lhs, lie.vee(commutator(lie.hat(x), lie.hat(y))), rtol=0, atol=TOL)


def test_coad_is_minus_ad_transpose():
    x = torch.randn(4, 6, generator=torch.Generator().manual_seed(2), dtype=F64)
    torch.testing.assert_close(lie.coad(x), -lie.ad(x).transpose(-1, -2), rtol=0, atol=0)


def test_rotation_y():
    for a in (0.3, -1.2, math.pi):
        c, s = math.cos(a), math.sin(a)
        ref = t64([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])
        torch.testing.assert_close(lie.rotation_y(a), ref, rtol=0, atol=TOL)


# -- exp / log --------------------------------------------------------------------------------

@pytest.mark.parametrize("angle", ANGLES, ids=ids)
def test_exp_matches_matrix_exponential(angle):
    x = twists(angle)
    torch.testing.assert_close(lie.exp_se3(x), expm(x), rtol=0, atol=TOL)


@pytest.mark.parametrize("angle", ANGLES, ids=ids)
def test_log_of_exp(angle):
    x = twists(angle)
    torch.testing.assert_close(lie.log_se3(lie.exp_se3(x)), x, rtol=0, atol=TOL)
    # ... and of an independently built pose
    torch.testing.assert_close(lie.log_se3(expm(x)), x, rtol=0, atol=TOL)


@pytest.mark.parametrize("angle", ANGLES, ids=ids)
def test_exp_of_log(angle):
    g = expm(twists(angle, salt=1))
    torch.testing.assert_close(lie.exp_se3(lie.log_se3(g)), g, rtol=0, atol=TOL)


def test_log_near_pi_round_trips():
    gn = torch.Generator().manual_seed(3)
    x = random_twist(math.pi - 1e-7, gn, 8)
    torch.testing.assert_close(lie.log_se3(lie.exp_se3(x)), x, rtol=0, atol=TOL)
    torch.testing.assert_close(lie.log_se3(expm(x)), x, rtol=0, atol=TOL)


def test_log_at_exactly_pi():
    """R = 2 n n^T - I (a half turn): log gives angle pi about +-n, and exp(log(g)) = g."""
    gn = torch.Generator().manual_seed(4)
    n = random_unit(gn, 6)
    g = torch.eye(4, dtype=F64).repeat(6, 1, 1)
    g[:, :3, :3] = 2 * n[:, :, None] * n[:, None, :] - torch.eye(3, dtype=F64)
    g[:, :3, 3] = torch.randn(6, 3, generator=gn, dtype=F64)
    x = lie.log_se3(g)
    w = x[:, :3]
    torch.testing.assert_close(torch.linalg.vector_norm(w, dim=-1), torch.full((6,), math.pi, dtype=F64),
                               rtol=0, atol=TOL)
    torch.testing.assert_close(torch.linalg.cross(w, n).abs().max(), t64(0.0), rtol=0, atol=TOL)
    torch.testing.assert_close(lie.exp_se3(x), g, rtol=0, atol=TOL)
    # Canonical axes too (the symmetric-part branch picks the largest diagonal entry).
    for axis in torch.eye(3, dtype=F64):
        h = torch.eye(4, dtype=F64)
        h[:3, :3] = 2 * torch.outer(axis, axis) - torch.eye(3, dtype=F64)
        h[:3, 3] = t64([0.1, -0.2, 0.3])
        torch.testing.assert_close(lie.exp_se3(lie.log_se3(h)), h, rtol=0, atol=TOL)


def test_log_returns_angles_at_most_pi():
    """exp is 2 pi periodic in the angle: log(exp(x)) has |w| <= pi for |w| in (pi, 2 pi)."""
    gn = torch.Generator().manual_seed(5)
    x = random_twist(4.0, gn, 5)
    y = lie.log_se3(lie.exp_se3(x))
    th = torch.linalg.vector_norm(y[:, :3], dim=-1)
    assert (th <= math.pi + 1e-12).all()
    torch.testing.assert_close(th, torch.full((5,), 2 * math.pi - 4.0, dtype=F64), rtol=0, atol=TOL)
    torch.testing.assert_close(lie.exp_se3(y), lie.exp_se3(x), rtol=0, atol=TOL)


def test_inverse_pose():
    g = expm(twists(2.5, 6))
    torch.testing.assert_close(lie.inv_se3(g), torch.linalg.inv(g), rtol=0, atol=TOL)
    torch.testing.assert_close(lie.exp_se3(-twists(2.5, 6)), lie.inv_se3(g), rtol=0, atol=TOL)


# -- adjoints ---------------------------------------------------------------------------------

@pytest.mark.parametrize("angle", ANGLES, ids=ids)
def test_Ad_of_exp_is_exp_of_ad(angle):
    x = twists(angle)
    torch.testing.assert_close(lie.Ad(lie.exp_se3(x)), torch.linalg.matrix_exp(lie.ad(x)), rtol=0, atol=TOL)


@pytest.mark.parametrize("angle", ANGLES, ids=ids)
def test_Ad_is_a_homomorphism(angle):
    g, h = expm(twists(angle)), expm(twists(2.5, salt=2))
    torch.testing.assert_close(lie.Ad(g @ h), lie.Ad(g) @ lie.Ad(h), rtol=0, atol=TOL)


@pytest.mark.parametrize("angle", ANGLES, ids=ids)
def test_Ad_conjugates_hat(angle):
    g = expm(twists(angle))
    y = torch.randn(5, 6, generator=gen(angle, 3), dtype=F64)
    lhs = lie.hat((lie.Ad(g) @ y[..., None])[..., 0])
    torch.testing.assert_close(lhs, g @ lie.hat(y) @ torch.linalg.inv(g), rtol=0, atol=TOL)


@pytest.mark.parametrize("angle", ANGLES, ids=ids)
def test_Ad_inv_coAd(angle):
    g = expm(twists(angle))
    torch.testing.assert_close(lie.Ad_inv(g), torch.linalg.inv(lie.Ad(g)), rtol=0, atol=TOL)
    torch.testing.assert_close(lie.Ad_inv(g), lie.Ad(torch.linalg.inv(g)), rtol=0, atol=TOL)
    torch.testing.assert_close(lie.coAd(g), lie.Ad_inv(g).transpose(-1, -2), rtol=0, atol=TOL)
    # Power pairing is invariant: <coAd_g w, Ad_g x> = <Ad_g^-T w, Ad_g x> = <w, x>.
    gw = gen(angle, 4)
    w, x = torch.randn(5, 6, generator=gw, dtype=F64), torch.randn(5, 6, generator=gw, dtype=F64)
    lhs = ((lie.coAd(g) @ w[..., None])[..., 0] * (lie.Ad(g) @ x[..., None])[..., 0]).sum(-1)
    torch.testing.assert_close(lhs, (w * x).sum(-1), rtol=0, atol=TOL)


# -- dexp -------------------------------------------------------------------------------------

def dexp_series(x: torch.Tensor, terms: int = 30) -> torch.Tensor:
    A = lie.ad(x)
    out = torch.zeros_like(A)
    P = torch.eye(6, dtype=F64).expand_as(A)
    for k in range(terms):
        out = out + P / float(math.factorial(k + 1))
        P = P @ A
    return out


@pytest.mark.parametrize("angle", ANGLES, ids=ids)
def test_dexp_matches_its_series(angle):
    x = twists(angle)
    torch.testing.assert_close(lie.dexp(x), dexp_series(x), rtol=0, atol=TOL)


@pytest.mark.parametrize("angle", ANGLES, ids=ids)
def test_dexp_spatial_and_body_forms_by_finite_differences(angle):
    """d/ds exp(x + s dx) exp(x)^-1 = hat(dexp(x) dx) and exp(x)^-1 d/ds exp(x + s dx) = hat(dexp(-x) dx)."""
    x = twists(angle, 3)
    dx = torch.randn(3, 6, generator=gen(angle, 5), dtype=F64)
    eps = 1e-6
    for xi, d in zip(x, dx):
        D = (expm(xi + eps * d) - expm(xi - eps * d)) / (2 * eps)
        Einv = torch.linalg.inv(expm(xi))
        torch.testing.assert_close(lie.vee(D @ Einv), lie.dexp(xi) @ d, rtol=0, atol=1e-8)
        torch.testing.assert_close(lie.vee(Einv @ D), lie.dexp(-xi) @ d, rtol=0, atol=1e-8)
        # the FD products really are in se(3) (no stray symmetric part)
        torch.testing.assert_close(D @ Einv, lie.hat(lie.vee(D @ Einv)), rtol=0, atol=1e-8)


def test_dexp_body_relation():
    """dexp(-x) = Ad_{exp(-x)} dexp(x) (the two forms differ by the adjoint)."""
    x = twists(2.5, 5)
    torch.testing.assert_close(lie.dexp(-x), lie.Ad(lie.exp_se3(-x)) @ lie.dexp(x), rtol=0, atol=TOL)


# -- matrix-free versions ---------------------------------------------------------------------

@pytest.mark.parametrize("angle", SMALL + MEDIUM + LARGE + SWITCHES[:2], ids=ids[:8])
def test_apply_functions_equal_matrix_versions(angle):
    x = twists(angle)                                                  # (5, 6)
    g = expm(twists(angle, salt=6))                                    # (5, 4, 4)
    Y = torch.randn(5, 6, 3, generator=gen(angle, 7), dtype=F64)
    torch.testing.assert_close(lie.ad_apply(x, Y), lie.ad(x) @ Y, rtol=0, atol=TOL)
    torch.testing.assert_close(lie.dexp_apply(x, Y), lie.dexp(x) @ Y, rtol=0, atol=TOL)
    torch.testing.assert_close(lie.Ad_apply(g, Y), lie.Ad(g) @ Y, rtol=0, atol=TOL)
    torch.testing.assert_close(lie.Ad_inv_apply(g, Y), lie.Ad_inv(g) @ Y, rtol=0, atol=TOL)


# -- batching ---------------------------------------------------------------------------------

def test_batch_equals_single_calls():
    gb = torch.Generator().manual_seed(8)
    angles = t64([0.0, 1e-9, 1e-4, 0.3, 0.5, 2.5, 3.1])
    x = torch.cat([angles[:, None] * random_unit(gb, 7), torch.randn(7, 3, generator=gb, dtype=F64)], -1)
    g = lie.exp_se3(x)
    Y = torch.randn(7, 6, 2, generator=gb, dtype=F64)
    batched = {
        "exp": g, "log": lie.log_se3(g), "dexp": lie.dexp(x), "Ad": lie.Ad(g), "Ad_inv": lie.Ad_inv(g),
        "coAd": lie.coAd(g), "ad": lie.ad(x), "inv": lie.inv_se3(g), "dexp_apply": lie.dexp_apply(x, Y),
        "Ad_apply": lie.Ad_apply(g, Y), "Ad_inv_apply": lie.Ad_inv_apply(g, Y),
    }
    for i in range(7):
        single = {
            "exp": lie.exp_se3(x[i]), "log": lie.log_se3(g[i]), "dexp": lie.dexp(x[i]), "Ad": lie.Ad(g[i]),
            "Ad_inv": lie.Ad_inv(g[i]), "coAd": lie.coAd(g[i]), "ad": lie.ad(x[i]), "inv": lie.inv_se3(g[i]),
            "dexp_apply": lie.dexp_apply(x[i], Y[i]), "Ad_apply": lie.Ad_apply(g[i], Y[i]),
            "Ad_inv_apply": lie.Ad_inv_apply(g[i], Y[i]),
        }
        for k, v in single.items():
            # batched and single calls may run other kernels (up to 4.4e-16 apart at |v| ~ 7 here)
            torch.testing.assert_close(batched[k][i], v, rtol=0, atol=path_tol(v, 1.0), msg=f"{k}[{i}]")
    # several leading dimensions
    x23 = x[:6].reshape(2, 3, 6)
    torch.testing.assert_close(lie.exp_se3(x23).reshape(6, 4, 4), g[:6], rtol=0, atol=path_tol(g[:6], 1.0))
    ref = lie.log_se3(g[:6])
    torch.testing.assert_close(lie.log_se3(lie.exp_se3(x23)).reshape(6, 6), ref, rtol=0, atol=path_tol(ref, 1.0))


def test_shape_checks():
    with pytest.raises(ValueError, match="xi"):
        lie.exp_se3(torch.zeros(5, dtype=F64))
    with pytest.raises(ValueError, match="g"):
        lie.log_se3(torch.zeros(3, 3, dtype=F64))


# -- autograd at the singular points ----------------------------------------------------------

def test_autograd_of_exp_at_zero():
    """d exp(x) / dx_i at 0 is hat(e_i); the second derivative is the symmetrised product."""
    J = torch.autograd.functional.jacobian(lie.exp_se3, torch.zeros(6, dtype=F64))     # (4, 4, 6)
    assert torch.isfinite(J).all()
    torch.testing.assert_close(J.permute(2, 0, 1), lie.hat(torch.eye(6, dtype=F64)), rtol=0, atol=TOL)
    a, b = t64([0.3, -0.1, 0.7, 0.2, 0.5, -0.4]), t64([-0.2, 0.6, 0.1, -0.3, 0.2, 0.8])
    H = torch.autograd.functional.hessian(lambda x: (lie.exp_se3(x) * torch.ones(4, 4, dtype=F64)).sum(),
                                          torch.zeros(6, dtype=F64))
    assert torch.isfinite(H).all()
    Ha, Hb = lie.hat(a), lie.hat(b)
    torch.testing.assert_close(a @ H @ b, (0.5 * (Ha @ Hb + Hb @ Ha)).sum(), rtol=0, atol=TOL)
    # exactly zero rotation with nonzero translation
    x = t64([0, 0, 0, 0.3, -0.2, 0.5])
    J = torch.autograd.functional.jacobian(lie.exp_se3, x)
    assert torch.isfinite(J).all()
    torch.testing.assert_close(J, central_difference(lie.exp_se3, x), rtol=0, atol=1e-9)


def test_autograd_of_log_at_identity():
    eye = torch.eye(4, dtype=F64).requires_grad_(True)
    y = lie.log_se3(eye)
    (grad,) = torch.autograd.grad((y * t64([1, 2, 3, 4, 5, 6])).sum(), eye)
    assert torch.isfinite(grad).all()
    for i in range(6):
        e = torch.zeros(6, dtype=F64)
        e[i] = 1
        _, jvp = torch.autograd.functional.jvp(lie.log_se3, torch.eye(4, dtype=F64), lie.hat(e))
        torch.testing.assert_close(jvp, e, rtol=0, atol=TOL)
    # log(exp(x)) = x has Jacobian I at 0 through the composition
    J = torch.autograd.functional.jacobian(lambda x: lie.log_se3(lie.exp_se3(x)), torch.zeros(6, dtype=F64))
    torch.testing.assert_close(J, torch.eye(6, dtype=F64), rtol=0, atol=TOL)


def test_autograd_of_dexp_at_zero():
    J = torch.autograd.functional.jacobian(lie.dexp, torch.zeros(6, dtype=F64))          # (6, 6, 6)
    assert torch.isfinite(J).all()
    torch.testing.assert_close(J.permute(2, 0, 1), 0.5 * lie.ad(torch.eye(6, dtype=F64)), rtol=0, atol=TOL)


@pytest.mark.parametrize("angle", [1e-9, 0.3, 0.5 + 1e-9, 2.5, 3.1], ids=lambda a: f"{a:g}")
def test_autograd_matches_finite_differences(angle):
    x = twists(angle, 1)[0]
    for f in (lie.exp_se3, lie.dexp, lambda z: lie.log_se3(expm(z))):
        J = torch.autograd.functional.jacobian(f, x)
        assert torch.isfinite(J).all()
        torch.testing.assert_close(J, central_difference(f, x), rtol=0, atol=1e-8)


@pytest.mark.parametrize("batch", [3, 700])      # 700 x 6 columns takes the batch-last row path
def test_applied_products_equal_the_matrices(batch):
    """dexp_apply, Ad_apply and Ad_dexp_apply against explicit 6x6 matrices, on both code paths."""
    gen = torch.Generator().manual_seed(batch)
    xi = torch.randn(batch, 6, dtype=F64, generator=gen)
    g = lie.exp_se3(torch.randn(batch, 6, dtype=F64, generator=gen))
    Y = torch.randn(batch, 6, 6, dtype=F64, generator=gen)
    D, A = lie.dexp(xi), lie.Ad(g)
    scale = float(Y.abs().max())
    torch.testing.assert_close(lie.dexp_apply(xi, Y), D @ Y, rtol=0, atol=1e-13 * scale)
    torch.testing.assert_close(lie.Ad_apply(g, Y), A @ Y, rtol=0, atol=1e-13 * scale)
    torch.testing.assert_close(lie.Ad_dexp_apply(g, xi, Y), A @ D @ Y, rtol=0, atol=1e-13 * scale)
    torch.testing.assert_close(lie.Ad_dexp_apply(g, xi, Y, lie.se3_coefficients(xi)), A @ D @ Y, rtol=0,
                               atol=1e-13 * scale)
