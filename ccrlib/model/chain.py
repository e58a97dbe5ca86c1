"""The chain model: the GVS statics of any platform description (paper, Sec. II-C, II-D).

A :class:`ChainModel` is assembled from a :class:`~ccrlib.model.description.PlatformDescription`: rods
whose bases are fixed in the world, free (a six-coordinate free joint) or carried by a station of an
earlier rod; tendons along spans of the rods; external point wrenches; rigid connections that close
loops. The paper's platform (:func:`ccrlib.make_platform`) is one description of it.

Generalised coordinates, in order: every rod's strain coordinates (in the order of the rods), then the
six SE(3) exponential coordinates (rotation first) of every free joint, ``g_base = exp(hat(q_pose))``
in the world. The paper's platform gives ``q = [q_CR1, q_CR2, q_obj, q_pose]``, n = 16.

Frames: world z up, gravity along -z. Every rod's local x is its backbone tangent (reference strain
xi* = (0,0,0, 1,0,0)); twists and wrenches are (angular; linear). A connection's closure error is
``e_i = log(g_b^-1 g_a)^vee`` (eq. 13) and its reaction wrench lambda_i acts in b's frame, so the
generalised reaction is ``A^T lambda`` with ``A = Ad_{g_ba} J_a - J_b`` (eq. 14).

The public contract (what solvers, trainers and plots use) is written down once in
:class:`ccrlib.model.contract.StaticModel`; its centre is :meth:`ChainModel.evaluate`. Methods named
``*_block`` are the model's own inner kernels behind it: they take float64 tensors already checked
(``check_q``/``check_u``) with one common batch shape and do no checks of their own.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from .bases import SegmentedBasis, StrainBasis
from .contract import Evaluation
from .description import PlatformDescription
from .lie import SERIES_T, Ad, Ad_inv, Ad_inv_apply, all_branches, exp_se3, inv_se3, log_se3
from .rod import RodStack, quadrature_grid
from .shapes import broadcast_shapes

__all__ = ["ChainModel", "ChainState", "Evaluation", "BATCH_BLOCK"]

_F64 = torch.float64
BATCH_BLOCK = 4096                 # samples per block in batched residual evaluations


@dataclass
class ChainState:
    """Everything the statics needs at one q (batched): poses, Jacobian increments, closure.

    R rods, S stations per rod (padded), K = S - 1 steps, m the largest rod coordinate count, F free
    joints, n_c = 6 x connections.
    """

    @property
    def g(self) -> torch.Tensor:
        """World poses of every station, (..., R, S, 4, 4)."""
        return self.bases[..., None, :, :] @ self.g_rel

    q: torch.Tensor           # (..., n)
    q_loc: torch.Tensor       # (..., R, m) each rod's own coordinates, zero padded
    bases: torch.Tensor       # (..., R, 4, 4) world poses of the rods' bases
    g_rel: torch.Tensor       # (..., R, S, 4, 4) poses relative to each rod's base
    Y: torch.Tensor | None    # (..., R, K, 6, m) base-frame Jacobian increments of each step
    T_free: torch.Tensor | None   # (..., F, 6, 6) body Jacobians of the free joints w.r.t. their q_pose
    e: torch.Tensor           # (..., n_c) closure error (eq. 13)
    A: torch.Tensor | None    # (..., n_c, n) constraint Jacobian (eq. 14)
    base_jacobians: list | None = None   # per rod: body Jacobian (..., 6, n) of its base, None if fixed


def _pose(rotation, position, rotation_vector=None) -> torch.Tensor:
    """(4, 4) pose from rotation rows (or a rotation vector [rad]) and a position [m]."""
    if rotation_vector is not None:
        g = exp_se3(torch.tensor([*rotation_vector, 0.0, 0.0, 0.0], dtype=_F64))
    else:
        g = torch.eye(4, dtype=_F64)
        g[:3, :3] = torch.tensor(rotation, dtype=_F64)
    g[:3, 3] = torch.tensor(position, dtype=_F64)
    return g


def _all_finite(x: torch.Tensor) -> bool:
    """Whether every entry of x is finite; in NumPy for a few numbers on the CPU (a tenth of torch's
    cost, which a single solve pays several times), with torch for the rest and for the tensors
    NumPy cannot see (those of torch.func transforms)."""
    if x.numel() <= 256 and x.device.type == "cpu":
        try:
            return bool(np.isfinite(x.detach().numpy()).all())
        except RuntimeError:
            pass
    return bool(torch.isfinite(x).all())


def _is_identity(g: torch.Tensor) -> bool:
    return bool(torch.equal(g, torch.eye(4, dtype=_F64)))


class ChainModel:
    """GVS statics of a platform description. Build it with :func:`ccrlib.load_platform` or
    :func:`ccrlib.make_platform` (the paper's platform).

    Attributes: ``description``; ``params`` (the paper platform's :class:`PlatformParameters`, None for
    other descriptions); ``n`` generalised coordinates, ``n_c`` constraint equations, ``n_u`` inputs,
    ``input_names``, ``input_ranges`` (n_u, 2); ``rod_names``, ``station_names``, ``marker_names`` (the
    description's markers, in order), ``tendon_names``; ``K`` (n, n) generalised stiffness; ``slices``
    (rod name -> its strain coordinates in q; ``"<rod>.pose"`` -> a free joint's six, and ``"pose"``
    when there is exactly one free joint); ``bases_of_rods`` (rod name -> StrainBasis); ``tips`` (the
    tip station index of every rod).

    Inputs: q (..., n), u (..., n_u) and lam (..., n_c) broadcast against each other (batch shapes
    that do not are a ValueError naming them). An empty batch (a zero in the batch shape) gives
    empty results of the shapes a non-empty batch would have.
    """

    batch_block = BATCH_BLOCK
    TRACE_AFTER = 2                    # eager calls of a traced key before its trace is taken

    def __init__(self, description: PlatformDescription, params=None):
        d = self.description = description
        self.params = params
        self.name = d.name
        self.rod_names = tuple(r.name for r in d.rods)
        self.station_names = tuple(s.name for s in d.stations)
        self.input_names = d.input_names
        self.n_u = len(d.inputs)
        self.input_ranges = torch.tensor([i.range for i in d.inputs], dtype=_F64).reshape(self.n_u, 2)
        self.tendon_names = tuple(t.name for t in d.tendons)
        self.marker_names = tuple(d.markers)
        R = len(d.rods)
        rod_index = {name: i for i, name in enumerate(self.rod_names)}

        # Each rod's grid: Gauss nodes (per piece between tendon ends), its stations' X as extra stations.
        sections, bases, grids = [], [], []
        for rod in d.rods:
            L = rod.section.length
            extra = tuple(s.X / L for s in d.stations if s.rod == rod.name)
            breaks = tuple(x / L for t in d.tendons if t.rod == rod.name for x in t.span)
            if rod.segments:
                basis = SegmentedBasis(tuple(StrainBasis(o, x) for x, o in rod.segments))
                breaks += basis.ends[:-1]           # the strain may jump there: no step straddles it
            else:
                basis = StrainBasis(rod.orders, L)
            sections.append(rod.section)
            bases.append(basis)
            grids.append(quadrature_grid(rod.n_gauss or d.n_gauss, extra, breaks))
        self.stack = RodStack(sections, bases, grids, d.zanna_order)
        self.bases_of_rods = dict(zip(self.rod_names, bases))
        self.tips = tuple(self.stack.tip(r) for r in range(R))
        self._ends = {name: self._end(name) for name in self.station_names}   # (rod, station, offset)

        # Coordinates: strains rod by rod, then six per free joint.
        self.slices, start = {}, 0
        for rod, b in zip(self.rod_names, bases):
            self.slices[rod] = slice(start, start + b.n)
            start += b.n
        self.free_rods = tuple(r for r, rod in enumerate(d.rods) if rod.base == "free")
        for r in self.free_rods:
            self.slices[f"{self.rod_names[r]}.pose"] = slice(start, start + 6)
            start += 6
        if len(self.free_rods) == 1:
            self.slices["pose"] = self.slices[f"{self.rod_names[self.free_rods[0]]}.pose"]
        self.n = start
        self.n_c = 6 * len(d.connections)
        m = self.stack.m
        sel = torch.zeros(R, m, self.n, dtype=_F64)
        for r, (rod, b) in enumerate(zip(self.rod_names, bases)):
            sel[r, :b.n, self.slices[rod]] = torch.eye(b.n, dtype=_F64)
        self.selection = sel                                                     # (R, m, n)
        self._gather = sel.permute(2, 0, 1).reshape(self.n, R * m)              # q @ gather -> (R*m)
        self._scatter = sel.reshape(R * m, self.n)                               # (R*m) -> q-space
        self._pose_idx = torch.tensor([i for r in self.free_rods
                                       for i in range(*self.slices[f"{self.rod_names[r]}.pose"].indices(self.n))],
                                      dtype=torch.long)
        self._sel_free = []                                                      # per free joint (6, n)
        for r in self.free_rods:
            s = torch.zeros(6, self.n, dtype=_F64)
            s[:, self.slices[f"{self.rod_names[r]}.pose"]] = torch.eye(6, dtype=_F64)
            self._sel_free.append(s)

        # Bases: fixed world poses, free joints, or a parent station and an offset.
        self._base_kind, self._base_pose, self._base_parent = [], [], []
        for rod in d.rods:
            pose = _pose(rod.base_rotation, rod.base_position, rod.base_rotation_vector)
            if rod.base in ("world", "free"):
                self._base_kind.append(rod.base)
                self._base_parent.append(None)
            else:
                # Carried by a station: the station's own offset frame, then the rod's base offset.
                self._base_kind.append("station")
                r_p, s_p, off_p = self._ends[rod.base]
                self._base_parent.append((r_p, s_p))
                pose = pose if off_p is None else off_p @ pose
            self._base_pose.append(pose)
        self._fixed_bases = {r: self._base_pose[r] for r in range(R) if self._base_kind[r] == "world"}

        # Connections: the two ends' (rod, station, offset) each.
        self._ends_a = [self._ends[c.a] for c in d.connections]
        self._ends_b = [self._ends[c.b] for c in d.connections]

        self.gravity_vector = d.gravity * torch.tensor(d.gravity_direction, dtype=_F64)
        stiffness = self.stack.stiffness()
        for rod, basis, Kr in zip(d.rods, bases, stiffness):
            # The quadrature must resolve the basis, or K is singular and the statics ill-posed.
            ev = torch.linalg.eigvalsh(Kr[:basis.n, :basis.n])
            if not float(ev.min()) > 1e-12 * float(ev.max()):
                raise ValueError(f"rod {rod.name!r}: its stiffness matrix is singular: n_gauss = "
                                 f"{rod.n_gauss or d.n_gauss} Gauss points per piece cannot integrate its strain "
                                 f"basis (orders {tuple(o for o in basis.orders if o is not None)}); use "
                                 "n_gauss of at least the highest order + 1")
        self.K = self._scatter.T @ torch.block_diag(*stiffness) @ self._scatter

        # Tendons: rod, section offset, quadrature weights restricted to the span, driving input, sign.
        T = len(d.tendons)
        self._tendon_rod = torch.tensor([rod_index[t.rod] for t in d.tendons], dtype=torch.long)
        self._tendon_offsets = torch.tensor([t.offset for t in d.tendons], dtype=_F64).reshape(T, 3)
        w = torch.zeros(T, self.stack.S, dtype=_F64)
        for j, t in enumerate(d.tendons):
            r = rod_index[t.rod]
            xs, ws = self.stack.grids[r]
            L = d.rods[r].section.length
            inside = (xs >= t.span[0] / L - 1e-12) & (xs <= t.span[1] / L + 1e-12)
            w[j, :len(xs)] = torch.as_tensor(ws * inside * L)
        self._tendon_weights = w
        self._tendon_input = torch.tensor([self.input_names.index(t.input) for t in d.tendons], dtype=torch.long)
        self._tendon_sign = torch.tensor([t.sign for t in d.tendons], dtype=_F64)
        # Point loads: station, and which input drives each of the six wrench components (world frame).
        self._loads = []
        for p in d.point_loads:
            comps = [(k, self.input_names.index(c)) for k, c in enumerate(p.moment + p.force) if c is not None]
            self._loads.append((self._ends[p.station], comps))

        # With bending-only bases (no torsion, extension or shear) on every rod that carries a tendon,
        # the tendon tangent in the section frame is exactly the backbone tangent, so the tendon
        # forces do not depend on q (with k_x = 0, gamma = e_x and a constant offset d, k x d has only
        # an x component, so SoRoSim's cable tangent (k x d + gamma) / |k x d + gamma| is e_x);
        # otherwise they are evaluated at each q. Point loads always depend on q.
        tendon_bases = [bases[rod_index[t.rod]].orders for t in d.tendons]
        self.constant_actuation = not self._loads and all(o[0] is None and all(x is None for x in o[3:])
                                                          for o in tendon_bases)
        self._tendon_forces0 = self._tendon_forces(torch.zeros(self.n, dtype=_F64))
        self._marker_ends = [self.station_index(s) for s in self.marker_names]
        self._marker_offsets = [self._ends[s][2] for s in self.marker_names]
        self.fast_single_input = True      # traced single-input path of residual() and the solvers
        self._traces: dict = {}
        self._plans: dict = {}
        self.compiled = None               # the compiled statics of single inputs, once prepare() made them
        self._compiled_index: dict = {}
        self._no_lam = np.zeros(self.n_c)

    def __repr__(self) -> str:
        return (f"ChainModel({self.name!r}, n={self.n}, n_c={self.n_c}, n_u={self.n_u}, rods={list(self.rod_names)})")

    # -- names ----------------------------------------------------------------------------------
    def station_index(self, name: str) -> tuple[int, int]:
        """(rod index, station index in the rod's grid) of a named station."""
        if name not in self.station_names:
            raise KeyError(f"no station {name!r}; stations: {list(self.station_names)}")
        s = self.description.station(name)
        r = self.rod_names.index(s.rod)
        return r, self.stack.station(r, s.X / self.description.rods[r].section.length)

    def _named_end(self, name: str):
        """The cached (rod, station, offset pose or None) of a named station; a KeyError naming the known ones."""
        if name not in self._ends:
            raise KeyError(f"no station {name!r}; stations: {list(self.station_names)}")
        return self._ends[name]

    def _end(self, name: str):
        """(rod, station, offset pose or None) of a named station, built from the description."""
        s = self.description.station(name)
        r, i = self.station_index(name)
        off = _pose(s.rotation, s.position, s.rotation_vector)
        return r, i, None if _is_identity(off) else off

    # -- input checks ---------------------------------------------------------------------------
    @staticmethod
    def _checked(x, size: int, name: str, what: str = "") -> torch.Tensor:
        """The array x as a float64 tensor (..., size); a ValueError naming ``name`` for a wrong shape, NaN
        or inf, and for a complex or boolean array (whose imaginary part or truth value would be
        silently read as a number); a TypeError for what is not an array of numbers (None, strings)."""
        if type(x) is torch.Tensor and x.dtype == _F64 and x.ndim and x.shape[-1] == size:
            if not _all_finite(x):      # the common case, float64 tensors: only this check
                raise ValueError(f"{name} contains NaN or infinite values")
            return x
        dtype = getattr(x, "dtype", None)
        if dtype is not None and str(dtype).replace("torch.", "").startswith(("complex", "bool")):
            raise ValueError(f"{name} must be real numbers (float), got an array of dtype {dtype}")
        try:
            x = torch.as_tensor(x, dtype=_F64)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise TypeError(f"{name} must be an array of real numbers of shape (..., {size}){what}, got "
                            f"{type(x).__name__} ({exc})") from None
        if x.ndim == 0 or x.shape[-1] != size:
            raise ValueError(f"{name} must have shape (..., {size}){what}, got {tuple(x.shape)}")
        if not torch.isfinite(x).all():
            raise ValueError(f"{name} contains NaN or infinite values")
        return x

    def check_q(self, q, name: str = "q") -> torch.Tensor:
        """The coordinates q as a float64 tensor (..., n); a ValueError naming ``name`` for a wrong
        shape, NaN or inf."""
        return self._checked(q, self.n, name)

    def check_u(self, u, name: str = "u") -> torch.Tensor:
        """The inputs u as a float64 tensor (..., n_u) [inputs' units]; a ValueError for a wrong shape,
        NaN or inf."""
        return self._checked(u, self.n_u, name, f" (inputs {list(self.input_names)})")

    def check_lam(self, lam, name: str = "lam") -> torch.Tensor:
        """The reactions lambda as a float64 tensor (..., n_c); a ValueError for a wrong shape, NaN or inf."""
        return self._checked(lam, self.n_c, name)

    @staticmethod
    def batch_shape(**xs: torch.Tensor) -> tuple:
        """The common batch shape of inputs (..., k), broadcast; a ValueError naming them if there is none."""
        shapes = [tuple(x.shape[:-1]) for x in xs.values()]
        if all(s == shapes[0] for s in shapes):      # the common case (the solvers' own tensors)
            return shapes[0]
        try:
            return tuple(broadcast_shapes(*shapes))
        except RuntimeError:
            names = " and ".join(xs)
            have = ", ".join(f"{k} {s}" for k, s in zip(xs, shapes))
            raise ValueError(f"the batch shapes of {names} do not broadcast ({have}): give them the same "
                             "batch shape, or a single one (no batch dimensions) for all") from None

    # -- kinematics -----------------------------------------------------------------------------
    def local_coordinates(self, q: torch.Tensor) -> torch.Tensor:
        """Each rod's own coordinates, zero padded. (..., n) -> (..., R, m)."""
        return (q @ self._gather).reshape(*q.shape[:-1], self.stack.R, self.stack.m)

    def state(self, q, jacobian: bool = True) -> ChainState:
        """Poses, Jacobians and the closure of the chain at q (batched). See :class:`ChainState`."""
        q = self.check_q(q)
        if q.numel() == 0:
            # The shapes of one sample's state, with the (empty) batch dimensions of q.
            one = self.state_block(torch.zeros(1, self.n, dtype=_F64), jacobian)
            fields = {k: None if v is None or isinstance(v, list) else v.new_empty((*q.shape[:-1], *v.shape[1:]))
                      for k, v in vars(one).items()}
            return ChainState(**{**fields, "q": q})
        return self.state_block(q, jacobian)

    def state_block(self, q: torch.Tensor, jacobian: bool = True, closure: bool = True) -> ChainState:
        """:meth:`state` without checks (kernel). q (..., n) float64. ``closure=False`` skips
        the connections (e and A are then empty), for kinematics that do not need them."""
        q_loc = self.local_coordinates(q)
        lead = q.shape[:-1]
        if self.free_rods:
            twists = q[..., self._pose_idx].reshape(*lead, len(self.free_rods), 6)
            g_rel, Y, E_free, T_free = self.stack.poses_and_increments(q_loc, jacobian, twists)
        else:
            (g_rel, Y), E_free, T_free = self.stack.poses_and_increments(q_loc, jacobian), None, None
        bases, J_base = [], []
        for r, kind in enumerate(self._base_kind):
            if kind == "world":
                bases.append(self._fixed_bases[r].expand(*lead, 4, 4))
                J_base.append(None)
            elif kind == "free":
                f = self.free_rods.index(r)
                bases.append(E_free[..., f, :, :])
                J_base.append(None if T_free is None else T_free[..., f, :, :] @ self._sel_free[f])
            else:
                pr, ps = self._base_parent[r]
                off = self._base_pose[r]
                bases.append(bases[pr] @ g_rel[..., pr, ps, :, :] @ off)
                if jacobian:
                    J_base.append(torch.einsum("ij,...jn->...in", Ad_inv(off),
                                               self._station_jacobian(g_rel, Y, J_base, pr, ps)))
                else:
                    J_base.append(None)
        bases = torch.stack(bases, dim=-3)
        if not self.n_c or not closure:
            e = q.new_zeros((*lead, 0))
            A = q.new_zeros((*lead, 0, self.n)) if jacobian else None
            return ChainState(q, q_loc, bases, g_rel, Y, T_free, e, A, J_base if jacobian else None)
        gA = torch.stack([self._end_pose(bases, g_rel, end) for end in self._ends_a], dim=-3)
        gB = torch.stack([self._end_pose(bases, g_rel, end) for end in self._ends_b], dim=-3)
        gBA = inv_se3(gB) @ gA
        e = log_se3(gBA).reshape(*lead, self.n_c)
        if not jacobian:
            return ChainState(q, q_loc, bases, g_rel, None, None, e, None)
        J = self._end_jacobians(g_rel, Y, J_base, self._ends_a + self._ends_b)
        C = len(self._ends_a)
        JA, JB = torch.stack(J[:C], dim=-3), torch.stack(J[C:], dim=-3)
        A = (Ad(gBA) @ JA - JB).reshape(*lead, self.n_c, self.n)
        return ChainState(q, q_loc, bases, g_rel, Y, T_free, e, A, J_base)

    @staticmethod
    def _end_pose(bases, g_rel, end) -> torch.Tensor:
        r, s, off = end
        g = bases[..., r, :, :] if s == 0 else bases[..., r, :, :] @ g_rel[..., r, s, :, :]
        return g if off is None else g @ off

    def _station_jacobian(self, g_rel, Y, J_base, r: int, s: int) -> torch.Tensor:
        """Body Jacobian (..., 6, n) of station s of rod r (no offset): its own strains' part
        ``Ad_{g_s}^-1 sum_{k<s} Y_k`` in the rod's columns, plus the base's motion, moved to the station."""
        Jb = J_base[r]
        if s == 0:
            return Jb if Jb is not None else g_rel.new_zeros((*g_rel.shape[:-4], 6, self.n))
        g = g_rel[..., r, s, :, :]
        J = torch.einsum("...im,mn->...in", Ad_inv_apply(g, Y[..., r, :s, :, :].sum(-3)), self.selection[r])
        return J if Jb is None else J + Ad_inv(g) @ Jb

    def _end_jacobian(self, g_rel, Y, J_base, end) -> torch.Tensor:
        r, s, off = end
        J = self._station_jacobian(g_rel, Y, J_base, r, s)
        return J if off is None else torch.einsum("ij,...jn->...in", Ad_inv(off), J)

    def _end_jacobians(self, g_rel, Y, J_base, ends) -> list[torch.Tensor]:
        """Body Jacobians (..., 6, n) of several station frames at once (the connections' ends).

        The rods' own parts are one product over all ends (products with constant matrices are
        written so that torch folds them into one matrix product over the batch, rather than a
        batched product of many small matrices); at a rod's tip, the sum of all its steps (padded
        steps are zero)."""
        Y_tip = Y.sum(-3)                                                       # (..., R, 6, m)
        moving = [(r, s) for r, s, _ in ends if s > 0]
        own = None
        if moving:
            g = torch.stack([g_rel[..., r, s, :, :] for r, s in moving], dim=-3)
            Js = torch.stack([Y_tip[..., r, :, :] if s == self.tips[r] else Y[..., r, :s, :, :].sum(-3)
                              for r, s in moving], dim=-3)
            rods = torch.tensor([r for r, _ in moving])
            own = torch.einsum("...eim,emn->...ein", Ad_inv_apply(g, Js), self.selection[rods])
        out, k = [], 0
        for r, s, off in ends:
            Jb = J_base[r]
            if s == 0:
                J = Jb if Jb is not None else g_rel.new_zeros((*g_rel.shape[:-4], 6, self.n))
            else:
                J = own[..., k, :, :]
                k += 1
                if Jb is not None:
                    J = J + Ad_inv(g_rel[..., r, s, :, :]) @ Jb
            out.append(J if off is None else torch.einsum("ij,...jn->...in", Ad_inv(off), J))
        return out

    def jacobian_at(self, st: ChainState, rod: int, station: int) -> torch.Tensor:
        """Body Jacobian of one station of one rod w.r.t. all of q (eq. 5). Returns (..., 6, n)."""
        return self._station_jacobian(st.g_rel, st.Y, st.base_jacobians, rod, station)

    def station_jacobian(self, q, name: str) -> torch.Tensor:
        """Body Jacobian (..., 6, n) of a named station's frame (its offset included) w.r.t. q."""
        st = self.state(q)
        return self._end_jacobian(st.g_rel, st.Y, st.base_jacobians, self._named_end(name))

    def poses(self, q) -> torch.Tensor:
        """World poses of every station of every rod. (..., n) -> (..., R, S, 4, 4)."""
        return self.state(q, jacobian=False).g

    def frame(self, q, name: str) -> torch.Tensor:
        """World pose of a named station's frame (its offset included). (..., n) -> (..., 4, 4)."""
        st = self.state(q, jacobian=False)
        return self._end_pose(st.bases, st.g_rel, self._named_end(name))

    def markers(self, q) -> torch.Tensor:
        """World positions [m] of the description's marker stations, in its order (``marker_names``).
        (..., n) -> (..., M, 3); for the paper's platform CR1_M1..M4, CR2_M1..M4 (M = 8)."""
        q = self.check_q(q)
        M = len(self.marker_names)
        if q.numel() == 0:
            return q.new_empty((*q.shape[:-1], M, 3))
        if M and self._single(q) and self.compiled is not None:
            return torch.from_numpy(self.compiled.marker_kinematics(q.reshape(self.n).numpy())[0]).reshape(
                *q.shape[:-1], M, 3)
        if M and self._single(q):
            return self.traced("markers", self._marker_block, q.reshape(1, self.n)).reshape(*q.shape[:-1], M, 3)
        return self._marker_block(q)

    def _marker_block(self, q: torch.Tensor) -> torch.Tensor:
        return self.marker_positions(self.state_block(q, jacobian=False, closure=False))

    def marker_jacobian(self, q) -> torch.Tensor:
        """d(markers)/dq: the world-frame position Jacobian of every marker. (..., n) -> (..., M, 3, n).

        From the body Jacobians of the marker frames (eq. 5): dp/dq = R J_v, with R the frame's rotation
        and J_v the linear rows of its body Jacobian.
        """
        return self.marker_kinematics(q)[1]

    def marker_kinematics(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        """The markers and their Jacobian in one kinematics pass (no closure terms):
        (..., n) -> positions (..., M, 3) [m] and dp/dq (..., M, 3, n), as :meth:`markers` and
        :meth:`marker_jacobian`. One input at a time runs through the traced fast path."""
        q = self.check_q(q)
        M = len(self.marker_names)
        if q.numel() == 0 or not M:
            return q.new_empty((*q.shape[:-1], M, 3)), q.new_empty((*q.shape[:-1], M, 3, self.n))
        if self._single(q) and self.compiled is not None:
            p, J = (torch.from_numpy(x) for x in self.compiled.marker_kinematics(q.reshape(self.n).numpy()))
            return p.reshape(*q.shape[:-1], M, 3), J.reshape(*q.shape[:-1], M, 3, self.n)
        if self._single(q):
            flat = self.traced("marker-kinematics", self._marker_kinematics_flat, q.reshape(1, self.n))
            p, J = flat[0, :3 * M], flat[0, 3 * M:]
            return p.reshape(*q.shape[:-1], M, 3), J.reshape(*q.shape[:-1], M, 3, self.n)
        return self._marker_kinematics(q)

    def _marker_kinematics(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        st = self.state_block(q, jacobian=True, closure=False)
        ends = [self._ends[s] for s in self.marker_names]
        g = torch.stack([self._end_pose(st.bases, st.g_rel, end) for end in ends], dim=-3)   # (..., M, 4, 4)
        J = torch.stack(self._end_jacobians(st.g_rel, st.Y, st.base_jacobians, ends), dim=-3)
        return g[..., :3, 3], g[..., :3, :3] @ J[..., 3:, :]

    def _marker_kinematics_flat(self, q: torch.Tensor) -> torch.Tensor:
        """(B, n) -> (B, 3M + 3Mn): positions then the Jacobian, flattened (one tensor for a trace)."""
        p, J = self._marker_kinematics(q)
        return torch.cat([p.reshape(len(q), -1), J.reshape(len(q), -1)], dim=-1)

    def kinematic_structure(self) -> dict:
        """Everything the forward kinematics needs, as plain data (lists of floats), for a port of it
        to another language (the book's interactive page evaluates it in JavaScript).

        Keys: ``n``, ``R``, ``S``, ``K``, ``m``; ``gather`` (n, R m): the rods' coordinates
        q_loc = q @ gather, rod r's in columns r m .. r m + m - 1; ``h`` (R, K) step lengths [m]
        (zero past a rod's tip); ``phi`` (R, K, 2, 6, m): the strain bases at the two Gauss points of
        each step, xi = phi q_r + xi_star; ``xi_star`` (6,); ``magnus_c``: the sqrt(3)/12 of the
        Zanna increment Omega = h/2 (xi1 + xi2) + c h^2 ad_xi1 xi2; ``series_t``: the theta^2 below
        which the exponential's angle functions use their Taylor series; ``bases`` per rod:
        ``{"kind": "world", "pose": (4, 4)}`` or ``{"kind": "free", "twist": [6 indices into q]}``
        (pose exp(twist)); ``markers`` and the connections' ends ``{"a", "b"}`` as
        ``{"rod", "station", "offset": (4, 4) or None}`` (pose = base g_rel[station] offset); names,
        tips and input ranges. A station's pose relative to its rod's base is the product of
        exp(Omega_k) over the steps before it.

        :raises ValueError: for a rod mounted on another rod's station (not expressed here).
        """
        st = self.stack

        def floats(x):
            return torch.as_tensor(x, dtype=_F64).tolist()

        def end(e):
            r, s, off = e
            return {"rod": int(r), "station": int(s), "offset": None if off is None else floats(off)}

        bases = []
        for r, kind in enumerate(self._base_kind):
            if kind == "world":
                bases.append({"kind": "world", "pose": floats(self._fixed_bases[r])})
            elif kind == "free":
                f = self.free_rods.index(r)
                bases.append({"kind": "free", "twist": [int(i) for i in self._pose_idx.reshape(-1, 6)[f]]})
            else:
                raise ValueError(f"rod {self.rod_names[r]} is mounted on another rod: kinematic_structure "
                                 "expresses world-fixed and free bases only")
        return {
            "platform": self.name, "n": self.n, "n_u": self.n_u,
            "R": st.R, "S": st.S, "K": st.K, "m": st.m,
            "gather": floats(self._gather), "h": floats(st.h), "phi": floats(st.phi_z),
            "xi_star": floats(st.xi_star), "magnus_c": float(st._magnus_c), "series_t": SERIES_T,
            "bases": bases, "tips": [int(t) for t in self.tips], "rod_names": list(self.rod_names),
            "marker_names": list(self.marker_names), "markers": [end(self._ends[s]) for s in self.marker_names],
            "connections": [{"a": end(a), "b": end(b)} for a, b in zip(self._ends_a, self._ends_b)],
            "input_names": list(self.input_names), "input_ranges": floats(self.input_ranges),
        }

    def marker_positions(self, st: ChainState) -> torch.Tensor:
        """Marker positions [m] from a state (kernel). Returns (..., M, 3)."""
        if not self.marker_names:
            return st.q.new_empty((*st.q.shape[:-1], 0, 3))
        rods = [r for r, _ in self._marker_ends]
        if all(o is None for o in self._marker_offsets) and all(r in self._fixed_bases for r in rods):
            # Fixed bases (the paper's arms): one product of the constant base poses with the stations.
            idx_r = torch.tensor(rods)
            idx_s = torch.tensor([s for _, s in self._marker_ends])
            base = torch.stack([self._fixed_bases[r] for r in rods])
            return (base @ st.g_rel[..., idx_r, idx_s, :, :])[..., :3, 3]
        return torch.stack([self._end_pose(st.bases, st.g_rel, self._ends[s])[..., :3, 3]
                            for s in self.marker_names], dim=-2)

    def closure_error(self, q) -> torch.Tensor:
        """e(q) = [log(g_b1^-1 g_a1); ...] (eqs. 11-13). (..., n) -> (..., n_c)."""
        return self.state(q, jacobian=False).e

    def constraint_jacobian(self, q) -> torch.Tensor:
        """A(q) = Ad_{g_ba} J_a - J_b per connection (eq. 14). (..., n) -> (..., n_c, n)."""
        return self.state(q).A

    # -- statics --------------------------------------------------------------------------------
    def gravity_force(self, st: ChainState) -> torch.Tensor:
        """Generalised gravity F_g(q) = int J^T M Ad_g^-1 G dX (eq. 9), at a state with its Jacobians
        (``state(q)``). Returns (..., n)."""
        if st.Y is None:
            raise ValueError("gravity_force needs a state with Jacobians: state(q), not state(q, jacobian=False)")
        if st.q.numel() == 0:
            return st.q.new_empty(st.q.shape)
        return self.gravity_block(st)

    def gravity_block(self, st: ChainState) -> torch.Tensor:
        """:meth:`gravity_force` without checks (kernel)."""
        grav_base = st.bases[..., :3, :3].transpose(-1, -2) @ self.gravity_vector   # (..., R, 3)
        f_loc = self.stack.gravity_local(st.g_rel, st.Y, grav_base)
        F = f_loc.reshape(*f_loc.shape[:-2], -1) @ self._scatter
        # A rod on a moving base (a free joint, another rod's station) also loads the base with its
        # whole weight: the wrench about the base, in the base frame, mapped by the base's Jacobian.
        for r, kind in enumerate(self._base_kind):
            if kind == "world":
                continue
            w = self.stack.weights[r] * self.stack.rho_area[r]                  # (S,) [kg]
            f_base = grav_base[..., r, :]
            c = (w[:, None] * st.g_rel[..., r, :, :3, 3]).sum(-2)               # first mass moment
            wrench = torch.cat([torch.linalg.cross(c, f_base, dim=-1), w.sum() * f_base], dim=-1)
            if kind == "free":
                f = self.free_rods.index(r)
                F = F + ((st.T_free[..., f, :, :].transpose(-1, -2) @ wrench[..., None])[..., 0]) @ self._sel_free[f]
            else:
                F = F + (st.base_jacobians[r].transpose(-1, -2) @ wrench[..., None])[..., 0]
        return F

    def tendon_geometry(self, q):
        """Lengths of the tendons and their generalised forces per unit tension, in the description's
        order (``tendon_names``). Returns lengths (..., T) [m] and forces (..., T, n)."""
        q = self.check_q(q)
        T = len(self.tendon_names)
        if q.numel() == 0:
            return q.new_empty((*q.shape[:-1], T)), q.new_empty((*q.shape[:-1], T, self.n))
        return self._tendon_geometry(q)

    def tendon_lengths(self, q) -> torch.Tensor:
        """Lengths of the tendons along their routing [m]. (..., n) -> (..., T)."""
        return self.tendon_geometry(q)[0]

    def actuation_matrix(self, q, u) -> torch.Tensor:
        """B_q(q) for the inputs (eq. 8), so that tau = B_q u. Returns (..., n, n_u).

        A tendon driven by input k with sign s carries tension max(s u_k, 0): column k sums s times the
        force per unit tension of the tendons of input k that pull at this u (at u_k = 0, those with
        s = +1). Point-load inputs contribute J^T of their unit wrench component.
        """
        q, u = self.check_q(q), self.check_u(u)
        batch = self.batch_shape(q=q, u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n, self.n_u))
        _, b = self.tendon_geometry(q)                                              # (..., T, n)
        uk = u[..., self._tendon_input]                                             # (..., T)
        s = self._tendon_sign
        on = (s * uk > 0) | ((uk == 0) & (s > 0))
        coef = torch.where(on, s, torch.zeros_like(s))                              # (..., T)
        onehot = torch.nn.functional.one_hot(self._tendon_input, self.n_u).to(_F64)  # (T, n_u)
        B = torch.einsum("...tn,...t,tk->...nk", b, coef, onehot)
        if self._loads:
            st = self.state_block(q.expand(*batch, self.n))
            for end, comps in self._loads:
                JT = self._wrench_map(st, end)                                      # (..., n, 6)
                for c, k in comps:
                    B[..., k] = B[..., k] + JT[..., c]
        return B

    def actuation_force(self, q, u, check: bool = True) -> torch.Tensor:
        """tau_a = B_q(q) u [N m or N]. (..., n), (..., n_u) -> (..., n). ``check=False`` as in
        :meth:`evaluate`."""
        if check:
            q, u = self.check_q(q), self.check_u(u)
        batch = self.batch_shape(q=q, u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n))
        tau = self.actuation_block(q, u)
        # With constant tendon forces the result does not depend on q; it still has q's batch shape.
        return tau if tau.shape[:-1] == batch else tau.expand(*batch, self.n).clone()

    def _tendon_geometry(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Lengths (..., T) and generalised forces per unit tension (..., T, n) of the tendons."""
        lengths, b = self.stack.tendon_geometry_of(self.local_coordinates(q), self._tendon_rod,
                                                   self._tendon_offsets, self._tendon_weights)
        return lengths, torch.einsum("...tm,tmn->...tn", b, self.selection[self._tendon_rod])

    def _tendon_forces(self, q: torch.Tensor) -> torch.Tensor:
        """Generalised forces per unit tension of the tendons, (..., T, n)."""
        return self._tendon_geometry(q)[1]

    def _wrench_map(self, st: ChainState, end) -> torch.Tensor:
        """(..., n, 6): J^T of a station's body Jacobian times the map of a world wrench (moment about
        the station; force) to the body frame, so that tau = map @ [m; f]."""
        R = self._end_pose(st.bases, st.g_rel, end)[..., :3, :3]
        J = self._end_jacobian(st.g_rel, st.Y, st.base_jacobians, end)                  # (..., 6, n)
        Rt = R.transpose(-1, -2)
        return torch.cat([J[..., :3, :].transpose(-1, -2) @ Rt, J[..., 3:, :].transpose(-1, -2) @ Rt], dim=-1)

    def actuation_block(self, q: torch.Tensor, u: torch.Tensor, st: ChainState | None = None) -> torch.Tensor:
        """B_q(q) u without checks (kernel): the input-driven generalised force, (..., n).
        ``st``: the state at q with Jacobians, if computed (needed only for point loads)."""
        b = self._tendon_forces0 if self.constant_actuation else self._tendon_forces(q)
        t = torch.relu(u[..., self._tendon_input] * self._tendon_sign)              # tensions (..., T)
        tau = (t[..., None, :] @ b)[..., 0, :]
        if self._loads:
            st = self.state_block(q) if st is None else st
            for end, comps in self._loads:
                JT = self._wrench_map(st, end)
                w = torch.zeros(*u.shape[:-1], 6, dtype=_F64)
                for c, k in comps:
                    w[..., c] = u[..., k]
                tau = tau + (JT @ w[..., None])[..., 0]
        return tau

    def elastic_energy(self, q) -> torch.Tensor:
        """Elastic energy of the rods [J]. (..., n) -> (...)."""
        q = self.check_q(q)
        if q.numel() == 0:
            return q.new_empty(q.shape[:-1])
        return self.stack.elastic_energy(self.local_coordinates(q)).sum(-1)

    def gravitational_potential(self, q) -> torch.Tensor:
        """V_g = -int rho A g . p dX over the rods [J] (quadrature of eq. 9). (..., n) -> (...)."""
        p = self.poses(q)[..., :3, 3]
        w = self.stack.weights * self.stack.rho_area[:, None]
        return -(w * (p @ self.gravity_vector)).sum((-1, -2))

    def generalized_force(self, q, u, st: ChainState | None = None) -> torch.Tensor:
        """F = B_q u + F_g - K q, the unconstrained static imbalance (eq. 10). Returns (..., n).

        ``st``: the state at q, if already computed (``state(q)``); q is then not used."""
        u = self.check_u(u)
        if st is not None and st.Y is None:
            raise ValueError("generalized_force needs a state with Jacobians: state(q), not state(q, jacobian=False)")
        q = self.check_q(q) if st is None else st.q
        batch = self.batch_shape(q=q, u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n))
        st = self.state_block(q) if st is None else st
        return self.force_block(st, u)

    def force_block(self, st: ChainState, u: torch.Tensor) -> torch.Tensor:
        """F = B_q u + F_g - K q at a state, without checks (kernel). Returns (..., n)."""
        return self.actuation_block(st.q, u, st) + self.gravity_block(st) - st.q @ self.K

    def projector(self, q) -> torch.Tensor:
        """P(q) = I - A^T (A A^T)^-1 A, the orthogonal projector onto null(A) (eq. 16). (..., n, n)."""
        A = self.constraint_jacobian(q)
        eye = torch.eye(self.n, dtype=_F64)
        if not self.n_c:
            return eye.expand(*A.shape[:-2], self.n, self.n).clone()
        return eye - A.transpose(-1, -2) @ torch.linalg.solve(A @ A.transpose(-1, -2), A)

    def project(self, A: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """P f = f - A^T (A A^T)^-1 A f, the projection of f onto null(A) (eq. 16) (kernel).
        A (..., n_c, n), f (..., n) -> (..., n); with no constraints, f itself."""
        if not self.n_c:
            return f
        # A rank-deficient A (a degenerate connection) has no unique projection: NaN for that sample,
        # not an exception; the solvers report it as not converged, and the reference equilibrium's
        # rank check names the connection.
        y, info = torch.linalg.solve_ex(A @ A.transpose(-1, -2), (A @ f[..., None]))
        y = torch.where((info == 0)[..., None, None], y, torch.full_like(y, math.nan))
        return f - (A.transpose(-1, -2) @ y)[..., 0]

    def projected_equilibrium(self, q, u) -> torch.Tensor:
        """E_phys = P(q) [B_q u + F_g - K q] (eq. 17). (..., n), (..., n_u) -> (..., n)."""
        q, u = self.check_q(q), self.check_u(u)
        batch = self.batch_shape(q=q, u=u)
        if math.prod(batch) == 0:
            return u.new_empty((*batch, self.n))
        st = self.state_block(q)
        return self.project(st.A, self.force_block(st, u))

    def residual(self, q, u) -> torch.Tensor:
        """The complete static residual E = [E_phys; e] (eq. 18). (..., n), (..., n_u) -> (..., n + n_c)."""
        return self.evaluate(q, u).residual

    # -- single-input fast path -----------------------------------------------------------------
    def prepare(self, backend: str = "auto", max_size: int | None = None, max_jacobian_size: int | None = None) -> str:
        """Compile this model's statics (:mod:`ccrlib.model.compiled`): from then on, ``evaluate``
        without autograd (residual, reactions, constraint Jacobian, markers and KKT Jacobians, of one
        input or a batch) and the marker kinematics of one input run generated C instead of torch,
        with the same values to rounding, and solves of one input take a NumPy path around it
        (:mod:`ccrlib.solve.single_input`). The build is cached on
        disk by the description, so a second process loads it in milliseconds; the first build takes
        seconds (the paper's platform: about 50 s on 2 cores, most of it the C compiler on the Jacobian).
        Returns what was done, in one line; a description too large to pay keeps the torch path
        (the line says so). ``backend`` ("auto", "c" or "vm"), ``max_size`` and ``max_jacobian_size``
        (defaults ``compiled.MAX_SIZE`` and ``compiled.MAX_JACOBIAN_SIZE``; here None means the
        default): see :func:`~ccrlib.model.compiled.compile_model`.
        """
        from .compiled import MAX_JACOBIAN_SIZE, MAX_SIZE, compile_model, status
        self.compiled = compile_model(self, backend, MAX_SIZE if max_size is None else max_size,
                                      MAX_JACOBIAN_SIZE if max_jacobian_size is None else max_jacobian_size)
        self._compiled_index = {}
        return status(self)

    def _use_compiled(self, B: int) -> bool:
        """Whether an evaluation of B inputs runs the compiled statics: always with generated C; one
        input at a time on CasADi's VM (its batches go row by row in Python: torch's are faster)."""
        return self.compiled is not None and self.fast_single_input and (B == 1 or self.compiled.backend == "c")

    def _compiled_evaluation(self, layout, q: torch.Tensor, u: torch.Tensor, lam=None) -> torch.Tensor:
        """The flat evaluation (B, width) of ``layout`` at flat inputs, from the compiled statics."""
        c = self.compiled
        key = (tuple(layout), lam is not None)
        index = self._compiled_index.get(key)
        if index is None:
            where = c.fields(lam is not None)
            index = self._compiled_index[key] = np.concatenate([np.arange(c.size)[where[name]]
                                                                for name, _ in layout])
        if len(q) == 1:
            lam_in = lam[0].numpy() if lam is not None else self._no_lam
            return torch.from_numpy(c.evaluation(q[0].numpy(), u[0].numpy(), lam_in)[index])[None]
        lam_in = lam.numpy() if lam is not None else np.zeros((len(q), self.n_c))
        return torch.from_numpy(c.evaluation_batch(q.numpy(), u.numpy(), lam_in)[:, index])

    def _single(self, *xs) -> bool:
        """Whether the traced single-input path applies: one input, no autograd wanted."""
        return self.fast_single_input and xs[0].ndim <= 2 and xs[0].shape[0:1] in ((1,), (self.n,)) \
            and all(x.ndim == xs[0].ndim and (x.ndim == 1 or len(x) == 1) and not x.requires_grad for x in xs)

    def traced(self, key: tuple, fn, *args) -> torch.Tensor:
        """Evaluate ``fn(*args)`` through a TorchScript trace of it, taken once per key and input shape
        (kernel, for one input at a time; no autograd).

        One input pays about 2 ms of eager operator dispatch; the trace replays the same operations
        with far less overhead. The first ``TRACE_AFTER`` calls of a key run eagerly (the same
        values). The trace is taken with every branch of the angle switches evaluated
        (``lie.all_branches``), so it is valid for every input, and runs in inference mode; the
        result is cloned out of it (identical values: tests/model/test_chain.py checks).
        """
        key = (key,) + tuple(a.shape for a in args)
        tr = self._traces.get(key)
        if tr is None or isinstance(tr, int):
            # A trace costs some 50 ms, as much as 10 to 30 eager calls: a key is traced at its third
            # call, so that the one-time evaluations of a model's set-up do not pay for traces.
            uses = tr or 0
            if uses < self.TRACE_AFTER:
                self._traces[key] = uses + 1
                with torch.no_grad():
                    return fn(*args)
            with all_branches(), warnings.catch_warnings(), torch.no_grad():
                warnings.simplefilter("ignore")
                tr = torch.jit.trace(fn, args, check_trace=False)
            self._traces[key] = tr
        with torch.inference_mode():
            out = tr(*args)
        return out.clone()

    def residual_block(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """E = [E_phys; e] of one block, without checks (kernel). Returns (..., n + n_c)."""
        st = self.state_block(q)
        E_phys = self.project(st.A, self.force_block(st, u))
        return torch.cat([E_phys, st.e.expand(*E_phys.shape[:-1], self.n_c)], dim=-1)

    def kkt_residual(self, q, lam, u) -> torch.Tensor:
        """[K q - B_q u - F_g - A^T lambda; e(q)] (eq. 15 and closure). Returns (..., n + n_c)."""
        return self.evaluate(q, u, lam).kkt

    def kkt_block(self, q: torch.Tensor, lam: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The KKT residual without checks (kernel; differentiable). Returns (..., n + n_c)."""
        st = self.state_block(q)
        r = -self.force_block(st, u) - (st.A.transpose(-1, -2) @ lam[..., None])[..., 0]
        return torch.cat([r, st.e.expand(*r.shape[:-1], self.n_c)], dim=-1)

    # -- the one evaluation entry ---------------------------------------------------------------
    def evaluate(self, q, u, lam=None, *, multipliers: bool = False, constraint_jacobian: bool = False,
                 kkt_jacobian: bool = False, input_jacobian: bool = False, markers: bool = False,
                 check: bool = True) -> Evaluation:
        """The statics at (q, u) from one state: E_phys (eq. 17) and e (eq. 13) always; with ``lam``
        (or ``multipliers=True``: the least-squares reactions lam = -(A A^T)^-1 A F) the KKT residual
        [K q - B_q u - F_g - A^T lam; e] (eqs. 13, 15); optionally the constraint Jacobian A (eq. 14,
        ``constraint_jacobian``), the KKT Jacobian d/d[q; lam] (``kkt_jacobian``), its dF/du
        (``input_jacobian``) and the markers (``markers``). See :class:`~ccrlib.model.contract.Evaluation`.

        q (..., n), u (..., n_u), lam (..., n_c) broadcast; they are checked (a ValueError naming the
        argument) unless ``check=False``, which the solvers' inner iterations pass for the float64
        tensors they made themselves (a NaN of a diverged step then comes back as NaN). One input
        without autograd runs through a cached TorchScript trace (the same values as eager, a
        fraction of the dispatch cost); batches above ``batch_block`` samples are
        evaluated in blocks of that size (the same shapes give the same rounding, and memory stays
        bounded). Jacobians come from reverse-mode autograd on the eager operations, batched over
        samples. Differentiable in q, u and lam when they require grad (without the Jacobians).
        """
        if check:
            q, u = self.check_q(q), self.check_u(u)
            lam = None if lam is None else self.check_lam(lam)
        with_kkt = lam is not None or multipliers
        if (kkt_jacobian or input_jacobian) and not with_kkt:
            raise ValueError("kkt_jacobian and input_jacobian are those of the KKT residual: give lam, or "
                             "multipliers=True")
        xs = {"q": q, "u": u} if lam is None else {"q": q, "u": u, "lam": lam}
        batch = self.batch_shape(**xs)
        B = math.prod(batch)
        flat = [x if x.shape == (B, x.shape[-1]) else x.expand(*batch, x.shape[-1]).reshape(B, x.shape[-1])
                for x in xs.values()]
        layout, fn, trace_key = self._plan(lam is not None, multipliers, constraint_jacobian, markers)
        if B == 0:
            N = self.n + self.n_c
            jac = {"kkt_jacobian": q.new_empty((*batch, N, N)) if kkt_jacobian else None,
                   "input_jacobian": q.new_empty((*batch, N, self.n_u)) if input_jacobian else None}
            if kkt_jacobian or input_jacobian:      # the KKT residual of the layout is there too
                layout, _, _ = self._plan(lam is not None, multipliers, constraint_jacobian, markers)
            return self._unpack(q.new_empty((0, sum(k for _, k in layout))), layout, batch, **jac)
        elif kkt_jacobian or input_jacobian:
            return self._evaluate_with_jacobians(flat, batch, lam is not None, multipliers, constraint_jacobian,
                                                 kkt_jacobian, input_jacobian, markers)
        else:
            grad = torch.is_grad_enabled() and any(x.requires_grad for x in flat)
            if self._use_compiled(B) and not grad:
                c = self.batch_block
                out = torch.cat([self._compiled_evaluation(layout, *(x[i:i + c].contiguous() for x in flat))
                                 for i in range(0, B, c)])
            elif B == 1 and self.fast_single_input and not grad:
                out = self.traced(trace_key, fn, *flat)
            elif B > self.batch_block:
                c = self.batch_block
                out = torch.cat([fn(*(x[i:i + c] for x in flat)) for i in range(0, B, c)])
            else:
                out = fn(*flat)
        return self._unpack(out, layout, batch)

    def _plan(self, has_lam: bool, multipliers: bool, with_A: bool, markers: bool):
        """(layout, evaluation function, trace key) of a kind of evaluation, made once per kind."""
        kind = (has_lam, multipliers, with_A, markers)
        plan = self._plans.get(kind)
        if plan is None:            # (the function is made per call: a stored closure would hold self)
            layout = self._layout(*kind)
            plan = self._plans[kind] = (layout, ("evaluate",) + tuple(k for k, _ in layout))
        return plan[0], self._evaluation_fn(*kind), plan[1]

    def _layout(self, has_lam: bool, multipliers: bool, with_A: bool, markers: bool) -> list[tuple[str, int]]:
        """Fields of a flat evaluation (B, sum of widths), in order."""
        n, nc = self.n, self.n_c
        layout = [("E_phys", n), ("e", nc)]
        if has_lam or multipliers:
            layout.append(("kkt", n + nc))
        if multipliers and not has_lam:
            layout.append(("lam", nc))
        if with_A:
            layout.append(("A", nc * n))
        if markers:
            layout.append(("markers", 3 * len(self.marker_names)))
        return layout

    def _evaluation_fn(self, has_lam: bool, multipliers: bool, with_A: bool, markers: bool):
        """A function of flat (B, .) tensors q, u[, lam] -> the flat evaluation of ``_layout``."""
        def fn(q, u, lam=None):
            st = self.state_block(q)
            f = self.force_block(st, u)
            At = st.A.transpose(-1, -2)
            if has_lam or not multipliers:
                E_phys = self.project(st.A, f)
            elif self.n_c:
                # One solve gives both (as in project): E_phys = f - A^T y and the reactions lam = -y.
                y, info = torch.linalg.solve_ex(st.A @ At, (st.A @ f[..., None]))
                y = torch.where((info == 0)[..., None, None], y, torch.full_like(y, math.nan))
                E_phys, lam = f - (At @ y)[..., 0], -y[..., 0]
            else:
                E_phys, lam = f, f.new_zeros((len(f), 0))
            e = st.e.expand(*E_phys.shape[:-1], self.n_c)
            parts = [E_phys, e]
            if has_lam or multipliers:
                r = -f - (At @ lam[..., None])[..., 0]
                parts.append(torch.cat([r, e], dim=-1))
            if multipliers and not has_lam:
                parts.append(lam)
            if with_A:
                parts.append(st.A.reshape(len(q), -1))
            if markers:
                parts.append(self.marker_positions(st).reshape(len(q), -1))
            return torch.cat(parts, dim=-1)
        return fn

    def _unpack(self, out: torch.Tensor, layout, batch, **extra) -> Evaluation:
        fields, i = {}, 0
        flat = len(batch) == 1
        for name, k in layout:
            v = out[:, i:i + k]
            if name == "markers" or name == "A" or not flat:
                shape = {"markers": (len(self.marker_names), 3), "A": (self.n_c, self.n)}.get(name, (k,))
                v = v.reshape(*batch, *shape)
            fields[name] = v
            i += k
        return Evaluation(**fields, **extra)

    def _evaluate_with_jacobians(self, flat, batch, has_lam, multipliers, with_A, kkt_jacobian, input_jacobian,
                                 markers, chunk: int = 512) -> Evaluation:
        """``evaluate`` with the KKT residual's Jacobians, by reverse-mode autograd with batched cotangents."""
        n, nc, nu = self.n, self.n_c, self.n_u
        N = n + nc
        layout = self._layout(has_lam, multipliers, with_A, markers)
        q, u = flat[0].detach(), flat[1].detach()
        if self._use_compiled(len(q)) and len(q) <= self.batch_block and self.compiled.kkt_fn is not None:
            flat = [x.detach().contiguous() for x in flat]
            out = self._compiled_evaluation(layout, *flat)
            k = 2 * n + 2 * nc                  # lam: given, or the least-squares one of the layout
            lam = flat[2] if has_lam else out[:, k:k + nc].contiguous()
            if len(q) == 1:
                _, Jx, Ju = self.compiled.kkt(q[0].numpy(), lam[0].numpy(), u[0].numpy())
            else:
                _, Jx, Ju = self.compiled.kkt_batch(flat[0].numpy(), lam.numpy(), flat[1].numpy())
            extra = {"kkt_jacobian": torch.from_numpy(np.ascontiguousarray(Jx)).reshape(*batch, N, N)
                     if kkt_jacobian else None,
                     "input_jacobian": torch.from_numpy(np.ascontiguousarray(Ju)).reshape(*batch, N, nu)
                     if input_jacobian else None}
            return self._unpack(out, layout, batch, **extra)
        with torch.no_grad():
            if has_lam:
                lam = flat[2].detach()
            else:                               # the least-squares reactions: the last n_c columns
                lam = self._evaluation_fn(False, True, False, False)(q, u)[:, 2 * n + 2 * nc:]
        outs, Jx, Ju = [], [], []
        fn = self._evaluation_fn(True, False, with_A, markers)
        for i in range(0, len(q), chunk):
            qi, ui = q[i:i + chunk], u[i:i + chunk]
            li = lam[i:i + chunk]
            x = torch.cat([qi, li], dim=-1).requires_grad_(kkt_jacobian)
            ug = ui.clone().requires_grad_(input_jacobian)
            with torch.enable_grad():
                out = fn(x[:, :n], ug, x[:, n:])
                F = out[:, n + nc:n + nc + N]
                eye = torch.eye(N, dtype=_F64)[:, None, :].expand(N, len(qi), N)
                wrt = [t for t, w in ((x, kkt_jacobian), (ug, input_jacobian)) if w]
                grads = torch.autograd.grad(F, wrt, eye, is_grads_batched=True)
            grads = list(grads)
            if kkt_jacobian:
                Jx.append(grads.pop(0).permute(1, 0, 2))
            if input_jacobian:
                Ju.append(grads.pop(0).permute(1, 0, 2))
            out = out.detach()
            if multipliers and not has_lam:       # the layout's order: E_phys, e, kkt, lam[, markers]
                k = 2 * n + 2 * nc
                out = torch.cat([out[:, :k], li, out[:, k:]], dim=-1)
            outs.append(out)
        extra = {}
        if kkt_jacobian:
            extra["kkt_jacobian"] = torch.cat(Jx).reshape(*batch, N, N)
        if input_jacobian:
            extra["input_jacobian"] = torch.cat(Ju).reshape(*batch, N, nu)
        return self._unpack(torch.cat(outs), layout, batch, **extra)
