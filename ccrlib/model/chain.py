"""The closed chain: two arms, the object on a free joint, two rigid connections (paper, Sec. II-C, II-D).

Generalised coordinates, in order: ``q = [q_CR1, q_CR2, q_obj, q_pose]`` (n = 4 + 4 + 2 + 6 = 16 with
the paper's discretization, Sec. IV-A): each arm's strain coordinates, the object's strain coordinates,
and the six SE(3) exponential coordinates of the object's free joint (rotation first),
``g_obj(0) = exp(hat(q_pose))`` in the world.

Frames: world z up, gravity along -z, x from CR1's base to CR2's base. Every rod's local x is its
backbone tangent (reference strain xi* = (0,0,0, 1,0,0)); twists and wrenches are (angular; linear).
CR1's base is at (0, 0, 0) with local (x, y, z) = (W+z, W+x, W+y); CR2's base at (0.629, 0, 0) with
(W+z, W-x, W-y), so each arm's local y points at the other arm and bending about local z bows the arms
towards each other. Tendon k of an arm sits at the section offset r_t (0, cos phi_k, sin phi_k),
phi_k = 0, 90, 180, 270 deg, and ends at the tip.

Connections (both rigid, ``B_p = I_6``): 1. A = CR1 tip, B = object at X = 0; 2. A = CR2 tip with
offset ``R_y(pi)``, B = object at X = L_o. The closure error is ``e_i = log(g_B^-1 g_A)^vee`` and the
reaction wrench lambda_i acts in B's connection frame, so the generalised reaction is ``A^T lambda``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch

from .bases import bending_basis
from .lie import Ad, Ad_inv, Ad_inv_apply, all_branches, inv_se3, log_se3, rotation_y
from .platform import PlatformParameters
from .rod import RodSection, RodStack, quadrature_grid

__all__ = ["ClosedChainModel", "ChainState"]

_F64 = torch.float64
ARM1, ARM2, OBJ = 0, 1, 2
_CHUNK = 4096                      # samples per block in batched residual evaluations
MARKER_NAMES = tuple(f"CR{a}_M{i}" for a in (1, 2) for i in range(1, 5))   # of the default four stations


def marker_names(n_stations: int) -> tuple[str, ...]:
    """Names of the markers of a model with ``n_stations`` marker stations per arm: CR1_M1.., CR2_M1.."""
    return tuple(f"CR{a}_M{i}" for a in (1, 2) for i in range(1, n_stations + 1))


@dataclass
class ChainState:
    """Everything the statics needs at one q (batched): poses, Jacobian increments, closure."""

    @property
    def g(self) -> torch.Tensor:
        """World poses of every station, (..., 3, S, 4, 4)."""
        return self.bases[..., None, :, :] @ self.g_rel

    q: torch.Tensor           # (..., n)
    q_loc: torch.Tensor       # (..., 3, m) each rod's own coordinates, zero padded
    bases: torch.Tensor       # (..., 3, 4, 4) world poses of the rods' bases (the object's: free joint)
    g_rel: torch.Tensor       # (..., 3, S, 4, 4) poses relative to each rod's base
    Y: torch.Tensor | None    # (..., 3, K, 6, m) base-frame Jacobian increments of each step
    T_pose: torch.Tensor | None  # (..., 6, 6) body Jacobian of the object's base w.r.t. q_pose
    e: torch.Tensor           # (..., n_c) closure error (eq. 13)
    A: torch.Tensor | None    # (..., n_c, n) constraint Jacobian (eq. 14)


class ClosedChainModel:
    """GVS statics of the two-arm co-manipulative platform. Build it with :func:`ccrlib.make_platform`.

    Attributes: ``params`` (:class:`PlatformParameters`), ``n`` generalised coordinates, ``n_c``
    constraint equations, ``n_u = 4`` inputs [N], ``K`` (n, n) generalised stiffness, ``slices``
    (name -> slice of q), ``marker_names`` (one per marker: ``2 * len(params.marker_stations)``,
    CR1's in the order of the stations, then CR2's).

    Inputs: q (..., n), u (..., 4) and lam (..., n_c) broadcast against each other (batch shapes
    that do not are a ValueError naming them). An empty batch (a zero in the batch shape) gives
    empty results of the shapes a non-empty batch would have.
    """

    n_u = 4

    def __init__(self, params: PlatformParameters):
        p = self.params = params
        arm = RodSection(p.arm_length, p.arm_diameter, p.arm_youngs_modulus, p.arm_poisson_ratio, p.arm_density)
        obj = RodSection(p.object_length, p.object_diameter, p.object_youngs_modulus,
                         p.object_poisson_ratio, p.object_density)
        self.arm_basis = bending_basis(p.arm_length, p.arm_order, p.torsion)
        self.object_basis = bending_basis(p.object_length, p.object_order, p.torsion)
        marker_xbar = tuple(x / p.arm_length for x in p.marker_stations)
        arm_grid = quadrature_grid(p.n_gauss, marker_xbar)
        self.stack = RodStack([arm, arm, obj], [self.arm_basis, self.arm_basis, self.object_basis],
                              [arm_grid, arm_grid, quadrature_grid(p.n_gauss)], p.zanna_order)
        na, no = self.arm_basis.n, self.object_basis.n
        self.n = 2 * na + no + 6
        self.n_c = 12
        self.slices = {"CR1": slice(0, na), "CR2": slice(na, 2 * na), "obj": slice(2 * na, 2 * na + no),
                       "pose": slice(2 * na + no, self.n)}
        m = self.stack.m
        # Selection matrices: q_loc[r] = q @ sel[r].T ; a rod's own column block into the global q.
        sel = torch.zeros(3, m, self.n, dtype=_F64)
        for r, (key, nr) in enumerate((("CR1", na), ("CR2", na), ("obj", no))):
            sel[r, :nr, self.slices[key]] = torch.eye(nr, dtype=_F64)
        self._sel = sel
        self._gather = sel.permute(2, 0, 1).reshape(self.n, 3 * m)      # q @ gather -> (3*m)
        self._scatter = sel.reshape(3 * m, self.n)                         # (3*m) -> q-space
        pose = torch.zeros(6, self.n, dtype=_F64)
        pose[:, self.slices["pose"]] = torch.eye(6, dtype=_F64)
        self._sel_pose = pose
        # Bases: local x = world +z for both; each arm's local y points at the other arm.
        b1 = torch.tensor([[0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=_F64)
        b2 = torch.tensor([[0, -1, 0, p.base_separation], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]],
                          dtype=_F64)
        self.arm_bases = torch.stack([b1, b2])                                # (2, 4, 4)
        self.connection_offset = rotation_y(math.pi)                          # CR2 tip -> object tip
        self._ad_inv_offset = Ad_inv(self.connection_offset)
        self.gravity_vector = torch.tensor([0.0, 0.0, -p.gravity], dtype=_F64)
        phi = torch.arange(4, dtype=_F64) * (math.pi / 2)
        offsets = p.tendon_offset * torch.stack([torch.zeros(4, dtype=_F64), torch.cos(phi), torch.sin(phi)], -1)
        self.tendon_offsets = offsets.expand(2, 4, 3).clone()                 # (arm, tendon 0/90/180/270, 3)
        self.K = self._scatter.T @ torch.block_diag(*self.stack.stiffness()) @ self._scatter
        # With bending-only arm bases (no torsion, extension or shear) the tendon tangent in the
        # section frame is exactly the backbone tangent, so the tendon forces do not depend on q
        # (with k_x = 0, gamma = e_x and a constant offset d, k x d has only an x component, so
        # SoRoSim's cable tangent (k x d + gamma) / |k x d + gamma| is e_x); otherwise they are
        # evaluated at each q.
        o = self.arm_basis.orders
        self.constant_actuation = o[0] is None and all(x is None for x in o[3:])
        self._tendon_forces0 = self._tendon_forces(torch.zeros(self.n, dtype=_F64))
        self.marker_names = marker_names(len(p.marker_stations))
        self.fast_single_input = True      # traced single-input path of residual() and the solvers
        self._traces: dict = {}
        self._marker_idx = [self.stack.station(ARM1, x) for x in marker_xbar]
        self._tip = [self.stack.tip(r) for r in range(3)]
        self._rods = [ARM1, ARM2, OBJ]

    def __repr__(self) -> str:
        p = self.params
        return (f"ClosedChainModel(n={self.n}, n_c={self.n_c}, arm_order={p.arm_order}, "
                f"object_order={p.object_order}, torsion={p.torsion}, n_gauss={p.n_gauss})")

    # -- input checks ---------------------------------------------------------------------------
    def _as_q(self, q, name: str = "q") -> torch.Tensor:
        q = torch.as_tensor(q, dtype=_F64)
        if q.ndim == 0 or q.shape[-1] != self.n:
            raise ValueError(f"{name} must have shape (..., {self.n}), got {tuple(q.shape)}")
        if not torch.isfinite(q).all():
            raise ValueError(f"{name} contains NaN or infinite values")
        return q

    def _as_u(self, u) -> torch.Tensor:
        u = torch.as_tensor(u, dtype=_F64)
        if u.ndim == 0 or u.shape[-1] != self.n_u:
            raise ValueError(f"u must have shape (..., {self.n_u}), got {tuple(u.shape)}")
        if not torch.isfinite(u).all():
            raise ValueError("u contains NaN or infinite values")
        return u

    @staticmethod
    def _batch(**xs: torch.Tensor) -> tuple:
        """The common batch shape of inputs (..., k), broadcast; a ValueError naming them if there is none."""
        shapes = [tuple(x.shape[:-1]) for x in xs.values()]
        try:
            return tuple(torch.broadcast_shapes(*shapes))
        except RuntimeError:
            names = " and ".join(xs)
            have = ", ".join(f"{k} {s}" for k, s in zip(xs, shapes))
            raise ValueError(f"the batch shapes of {names} do not broadcast ({have}): give them the same "
                             "batch shape, or a single one (no batch dimensions) for all") from None

    # -- kinematics -----------------------------------------------------------------------------
    def local_coordinates(self, q: torch.Tensor) -> torch.Tensor:
        """Each rod's own coordinates, zero padded. (..., n) -> (..., 3, m)."""
        return (q @ self._gather).reshape(*q.shape[:-1], 3, self.stack.m)

    def state(self, q, jacobian: bool = True) -> ChainState:
        """Poses, Jacobians and the closure of the chain at q (batched). See :class:`ChainState`."""
        q = self._as_q(q)
        if q.numel() == 0:
            # The shapes of one sample's state, with the (empty) batch dimensions of q.
            one = self._state(torch.zeros(1, self.n, dtype=_F64), jacobian)
            fields = {k: None if v is None else v.new_empty((*q.shape[:-1], *v.shape[1:]))
                      for k, v in vars(one).items()}
            return ChainState(**{**fields, "q": q})
        return self._state(q, jacobian)

    def _state(self, q: torch.Tensor, jacobian: bool = True) -> ChainState:
        q_loc = self.local_coordinates(q)
        g_rel, Y, g_obj0, T_pose = self.stack.poses_and_increments(q_loc, jacobian, q[..., self.slices["pose"]])
        lead = q.shape[:-1]
        bases = torch.cat([self.arm_bases.expand(*lead, 2, 4, 4), g_obj0[..., None, :, :]], dim=-3)
        tips_rel = g_rel[..., self._rods, self._tip, :, :]                     # (..., 3, 4, 4)
        tips = bases @ tips_rel
        # Connection 1: A = CR1 tip, B = object base. Connection 2: A = CR2 tip R_y(pi), B = object tip.
        gA = torch.stack([tips[..., ARM1, :, :], tips[..., ARM2, :, :] @ self.connection_offset], dim=-3)
        gB = torch.stack([g_obj0, tips[..., OBJ, :, :]], dim=-3)
        gBA = inv_se3(gB) @ gA
        e = log_se3(gBA).reshape(*lead, 12)
        if not jacobian:
            return ChainState(q, q_loc, bases, g_rel, None, None, e, None)
        # Body Jacobians of the rod tips w.r.t. their own coordinates, Ad_{g_tip}^-1 sum_k Y_k,
        # placed in the columns of q; the object's also moves with its free joint.
        # (Products with constant matrices are written so that torch folds them into one matrix
        # product over the batch, rather than a batched product of many small matrices.)
        J_tip = torch.einsum("...rim,rmn->...rin", Ad_inv_apply(tips_rel, Y.sum(-3)), self._sel)  # (..., 3, 6, n)
        JB1 = T_pose @ self._sel_pose
        JA = torch.stack([J_tip[..., ARM1, :, :], torch.einsum("ij,...jn->...in", self._ad_inv_offset,
                                                               J_tip[..., ARM2, :, :])], dim=-3)
        JB = torch.stack([JB1, J_tip[..., OBJ, :, :] + (Ad_inv(tips_rel[..., OBJ, :, :]) @ T_pose) @ self._sel_pose],
                         dim=-3)
        A = (Ad(gBA) @ JA - JB).reshape(*lead, 12, self.n)
        return ChainState(q, q_loc, bases, g_rel, Y, T_pose, e, A)

    def jacobian_at(self, st: ChainState, rod: int, station: int) -> torch.Tensor:
        """Body Jacobian of one station of one rod w.r.t. all of q (eq. 5). Returns (..., 6, n)."""
        Js = st.Y[..., rod, :station, :, :].sum(-3)
        J = Ad_inv_apply(st.g_rel[..., rod, station, :, :], Js) @ self._sel[rod]
        if rod == OBJ:
            J = J + Ad_inv(st.g_rel[..., OBJ, station, :, :]) @ st.T_pose @ self._sel_pose
        return J

    def poses(self, q) -> torch.Tensor:
        """World poses of every station of every rod. (..., n) -> (..., 3, S, 4, 4)."""
        return self.state(q, jacobian=False).g

    def markers(self, q) -> torch.Tensor:
        """World positions of the markers [m], named by ``marker_names``: CR1's at the marker stations
        (``params.marker_stations``, in their order), then CR2's. (..., n) -> (..., M, 3), M =
        ``2 * len(marker_stations)`` (8 for the platform's four stations)."""
        q = self._as_q(q)
        M = len(self.marker_names)
        if q.numel() == 0:
            return q.new_empty((*q.shape[:-1], M, 3))
        g_rel, _ = self.stack.poses_and_increments(self.local_coordinates(q), jacobian=False)
        p = (self.arm_bases[:, None] @ g_rel[..., :2, self._marker_idx, :, :])[..., :3, 3]
        return p.reshape(*q.shape[:-1], M, 3)

    def closure_error(self, q) -> torch.Tensor:
        """e(q) = [log(g_B1^-1 g_A1); log(g_B2^-1 g_A2)] (eqs. 11-13). (..., n) -> (..., 12)."""
        return self.state(q, jacobian=False).e

    def constraint_jacobian(self, q) -> torch.Tensor:
        """A(q) = Ad_{g_BA} J_A - J_B per connection (eq. 14). (..., n) -> (..., 12, n)."""
        return self.state(q).A

    # -- statics --------------------------------------------------------------------------------
    def gravity_force(self, st: ChainState) -> torch.Tensor:
        """Generalised gravity F_g(q) = int J^T M Ad_g^-1 G dX (eq. 9), at a state with its Jacobians
        (``state(q)``). Returns (..., n)."""
        if st.Y is None:
            raise ValueError("gravity_force needs a state with Jacobians: state(q), not state(q, jacobian=False)")
        if st.q.numel() == 0:
            return st.q.new_empty(st.q.shape)
        return self._gravity_force(st)

    def _gravity_force(self, st: ChainState) -> torch.Tensor:
        grav_base = st.bases[..., :3, :3].transpose(-1, -2) @ self.gravity_vector   # (..., 3, 3)
        f_loc = self.stack.gravity_local(st.g_rel, st.Y, grav_base)
        F = f_loc.reshape(*f_loc.shape[:-2], -1) @ self._scatter
        # The free joint carries the object's whole weight: the wrench about the object's base,
        # in its base frame, mapped by the free joint's Jacobian T(-q_pose).
        w = self.stack.weights[OBJ] * self.stack.rho_area[OBJ]               # (S,) [kg]
        f_base = grav_base[..., OBJ, :]
        c = (w[:, None] * st.g_rel[..., OBJ, :, :3, 3]).sum(-2)               # first mass moment
        wrench = torch.cat([torch.linalg.cross(c, f_base, dim=-1), w.sum() * f_base], dim=-1)
        return F + ((st.T_pose.transpose(-1, -2) @ wrench[..., None])[..., 0]) @ self._sel_pose

    def tendon_geometry(self, q):
        """Lengths of the eight tendons and their generalised forces per unit tension.

        Returns lengths (..., 2, 4) [m] and forces (..., 2, 4, n), tendons ordered per arm at
        0, 90, 180, 270 deg (section offsets r_t (0, cos phi, sin phi); see the module docstring).
        """
        q = self._as_q(q)
        if q.numel() == 0:
            return q.new_empty((*q.shape[:-1], 2, 4)), q.new_empty((*q.shape[:-1], 2, 4, self.n))
        lengths, _ = self.stack.tendon_geometry(self.local_coordinates(q), self.tendon_offsets, slice(0, 2))
        return lengths, self._tendon_forces(q).reshape(*q.shape[:-1], 2, 4, self.n)

    def tendon_lengths(self, q) -> torch.Tensor:
        """Lengths of the eight tendons along their routing [m]. (..., n) -> (..., 2, 4)."""
        return self.tendon_geometry(q)[0]

    def actuation_matrix(self, q, u) -> torch.Tensor:
        """B_q(q) for the antagonistic-pair inputs (eq. 8), so that tau = B_q u. Returns (..., n, 4).

        Input k pulls tendon 0 (or 90) deg with tension u_k when u_k >= 0 and the opposite tendon with
        |u_k| when u_k < 0; column k is that tendon's force per unit tension, times the sign of u_k.
        """
        u = self._as_u(u)
        _, b = self.tendon_geometry(q)
        batch = self._batch(q=b[..., 0, 0, :], u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n, self.n_u))
        pos = b[..., :, :2, :].reshape(*b.shape[:-3], 4, self.n)          # u1: CR1 0deg, u2: CR1 90deg, ...
        neg = -b[..., :, 2:, :].reshape(*b.shape[:-3], 4, self.n)
        return torch.where((u >= 0)[..., None], pos, neg).transpose(-1, -2)

    def actuation_force(self, q, u) -> torch.Tensor:
        """tau_a = B_q(q) u [N m or N]. (..., n), (..., 4) -> (..., n)."""
        q, u = self._as_q(q), self._as_u(u)
        batch = self._batch(q=q, u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n))
        tau = self._actuation_force(q, u)
        # With constant tendon forces the result does not depend on q; it still has q's batch shape.
        return tau if tau.shape[:-1] == batch else tau.expand(*batch, self.n).clone()

    def _tendon_forces(self, q: torch.Tensor) -> torch.Tensor:
        """Generalised forces per unit tension of the eight tendons, (..., 8, n): CR1 0, 90, 180,
        270 deg, then CR2."""
        _, b = self.stack.tendon_geometry(self.local_coordinates(q), self.tendon_offsets, slice(0, 2))
        return torch.cat([b[..., 0, :, :] @ self._sel[ARM1], b[..., 1, :, :] @ self._sel[ARM2]], dim=-2)

    def _actuation_force(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        b = self._tendon_forces0 if self.constant_actuation else self._tendon_forces(q)
        # Tension on the 0/90 deg tendon of each pair is relu(u), on the 180/270 deg one relu(-u);
        # reorder (u1..u4 -> CR1 0/90, CR2 0/90) to the tendon order of _tendon_forces.
        pos, neg = torch.relu(u), torch.relu(-u)
        t = torch.cat([pos[..., :2], neg[..., :2], pos[..., 2:], neg[..., 2:]], dim=-1)   # (..., 8)
        return (t[..., None, :] @ b)[..., 0, :]

    def elastic_energy(self, q) -> torch.Tensor:
        """Elastic energy of the three rods [J]. (..., n) -> (...)."""
        q = self._as_q(q)
        if q.numel() == 0:
            return q.new_empty(q.shape[:-1])
        return self.stack.elastic_energy(self.local_coordinates(q)).sum(-1)

    def gravitational_potential(self, q) -> torch.Tensor:
        """V_g = -int rho A g . p dX over the three rods [J] (quadrature of eq. 9). (..., n) -> (...)."""
        p = self.poses(q)[..., :3, 3]
        w = self.stack.weights * self.stack.rho_area[:, None]
        return -(w * (p @ self.gravity_vector)).sum((-1, -2))

    def generalized_force(self, q, u, st: ChainState | None = None) -> torch.Tensor:
        """f = B_q u + F_g - K q, the unconstrained static imbalance (eq. 10). Returns (..., n).

        ``st``: the state at q, if already computed (``state(q)``); q is then not used."""
        u = self._as_u(u)
        if st is not None and st.Y is None:
            raise ValueError("generalized_force needs a state with Jacobians: state(q), not state(q, jacobian=False)")
        q = self._as_q(q) if st is None else st.q
        batch = self._batch(q=q, u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n))
        st = self._state(q) if st is None else st
        return self._generalized_force(st, u)

    def _generalized_force(self, st: ChainState, u: torch.Tensor) -> torch.Tensor:
        return self._actuation_force(st.q, u) + self._gravity_force(st) - st.q @ self.K

    def projector(self, q) -> torch.Tensor:
        """P(q) = I - A^T (A A^T)^-1 A, the orthogonal projector onto null(A) (eq. 16). (..., n, n)."""
        A = self.constraint_jacobian(q)
        eye = torch.eye(self.n, dtype=_F64)
        return eye - A.transpose(-1, -2) @ torch.linalg.solve(A @ A.transpose(-1, -2), A)

    def _project(self, A: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        y = torch.linalg.solve(A @ A.transpose(-1, -2), (A @ f[..., None]))
        return f - (A.transpose(-1, -2) @ y)[..., 0]

    def projected_equilibrium(self, q, u) -> torch.Tensor:
        """E_phys = P(q) [B_q u + F_g - K q] (eq. 17). (..., n), (..., 4) -> (..., n)."""
        q, u = self._as_q(q), self._as_u(u)
        batch = self._batch(q=q, u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n))
        st = self._state(q)
        return self._project(st.A, self._generalized_force(st, u))

    def residual(self, q, u) -> torch.Tensor:
        """The complete static residual E = [E_phys; e] (eq. 18). (..., n), (..., 4) -> (..., n + n_c)."""
        q, u = self._as_q(q), self._as_u(u)
        if self._single(q, u):
            return self._traced("residual", self._residual_block, q, u)
        batch = self._batch(q=q, u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n + self.n_c))
        return self._residual(q, u)

    # -- single-input fast path -----------------------------------------------------------------
    def _single(self, *xs) -> bool:
        """Whether the traced single-input path applies: one input, no autograd wanted."""
        return self.fast_single_input and xs[0].ndim <= 2 and xs[0].shape[0:1] in ((1,), (self.n,)) \
            and all(x.ndim == xs[0].ndim and (x.ndim == 1 or len(x) == 1) and not x.requires_grad for x in xs)

    def _traced(self, key: str, fn, *args) -> torch.Tensor:
        """Evaluate ``fn(*args)`` through a TorchScript trace of it, taken once per input shape.

        One input pays about 2 ms of eager operator dispatch; the trace replays the same operations
        with far less overhead. It is taken with every branch of the angle switches evaluated
        (``lie.all_branches``), so it is valid for every input, and runs in inference mode; the
        result is cloned out of it (identical values: tests/test_chain.py checks).
        """
        key = (key,) + tuple(a.shape for a in args)
        tr = self._traces.get(key)
        if tr is None:
            with all_branches(), warnings.catch_warnings(), torch.no_grad():
                warnings.simplefilter("ignore")
                tr = torch.jit.trace(fn, args, check_trace=False)
            self._traces[key] = tr
        with torch.inference_mode():
            out = tr(*args)
        return out.clone()

    def _residual(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        batch = torch.broadcast_shapes(q.shape[:-1], u.shape[:-1])
        if math.prod(batch) > _CHUNK:
            # Large batches in blocks: the intermediate tensors then stay cache-sized (about 20 %
            # faster on 2 cores for the 11^4 grid), and memory stays bounded.
            qf, uf = q.expand(*batch, self.n).reshape(-1, self.n), u.expand(*batch, self.n_u).reshape(-1, self.n_u)
            out = torch.cat([self._residual_block(qf[i:i + _CHUNK], uf[i:i + _CHUNK])
                             for i in range(0, len(qf), _CHUNK)])
            return out.reshape(*batch, -1)
        return self._residual_block(q, u)

    def _residual_block(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        st = self._state(q)
        E_phys = self._project(st.A, self._generalized_force(st, u))
        return torch.cat([E_phys, st.e.expand(*E_phys.shape[:-1], self.n_c)], dim=-1)

    def kkt_residual(self, q, lam, u) -> torch.Tensor:
        """[K q - B_q u - F_g - A^T lambda; e(q)] (eq. 15 and closure). Returns (..., n + n_c)."""
        lam = torch.as_tensor(lam, dtype=_F64)
        if lam.ndim == 0 or lam.shape[-1] != self.n_c:
            raise ValueError(f"lam must have shape (..., {self.n_c}), got {tuple(lam.shape)}")
        if not torch.isfinite(lam).all():
            raise ValueError("lam contains NaN or infinite values")
        q, u = self._as_q(q), self._as_u(u)
        batch = self._batch(q=q, lam=lam, u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n + self.n_c))
        return self._kkt_residual(q, lam, u)

    def _kkt_residual(self, q: torch.Tensor, lam: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() or not self._single(q, lam, u):
            return self._kkt_block(q, lam, u)
        return self._traced("kkt", self._kkt_block, q, lam, u)

    def _kkt_block(self, q: torch.Tensor, lam: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        st = self._state(q)
        r = -self._generalized_force(st, u) - (st.A.transpose(-1, -2) @ lam[..., None])[..., 0]
        return torch.cat([r, st.e.expand(*r.shape[:-1], self.n_c)], dim=-1)
