"""The canonical co-manipulative platform (the paper's Sec. V-A) and its GVS discretization (Sec. IV-A).

``make_platform(**overrides)`` builds the closed-chain model; every physical parameter and every
discretization choice is a keyword. SI units throughout.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

from .chain import ChainModel
from .description import (
    ConnectionSpec,
    InputSpec,
    PlatformDescription,
    RodSpec,
    StationSpec,
    TendonSpec,
    read_description,
)
from .rod import RodSection

__all__ = ["PlatformParameters", "make_platform", "load_platform", "build_model", "paper_description"]


@dataclass(frozen=True)
class PlatformParameters:
    """Every number of the platform (paper, Sec. V-A) and of its GVS discretization (paper, Sec. IV-A).

    The marker stations are this study's choice (the paper gives none); frames and tendon layout are
    stated in :func:`paper_description`, the strain basis convention in :mod:`ccrlib.model.bases`.

    Checked at construction, each error naming its field: lengths, diameters, Young's moduli, the
    base separation and the tendon offset must be positive, densities and gravity non-negative,
    Poisson ratios in (-1, 0.5), all finite; the orders non-negative integers, ``n_gauss`` positive,
    ``zanna_order`` 2 or 4. ``marker_stations``: one or more stations X in (0, arm_length], the same
    on both arms, in the order of the markers (stored as a tuple of floats); the model then has
    ``2 * len(marker_stations)`` markers. ``arm_order=0`` with ``object_order=0`` and no torsion is
    refused: those 12 coordinates make a mechanism whose closure equations are dependent.
    """

    # Continuum arms CR1, CR2 (paper, Sec. V-A)
    arm_length: float = 0.400            # L [m]
    arm_diameter: float = 1.8e-3         # [m], spring steel backbone
    arm_youngs_modulus: float = 207e9    # [Pa]
    arm_poisson_ratio: float = 0.3
    arm_density: float = 39317.0         # effective [kg/m^3]: markers, glue and spacer disks included
    base_separation: float = 0.629       # CR1 base to CR2 base along world x [m]
    tendon_offset: float = 1.8e-3        # radial tendon offset r_t [m]
    # Manipulated object (Nitinol rod)
    object_length: float = 0.220         # L_o [m]
    object_diameter: float = 1.6e-3      # [m]
    object_youngs_modulus: float = 50e9  # [Pa]
    object_poisson_ratio: float = 0.3
    object_density: float = 6450.0       # [kg/m^3]
    gravity: float = 9.81                # [m/s^2], along world -z
    marker_stations: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4)   # X of the markers on each arm [m]
    # Discretization (paper, Sec. IV-A; SoRoSim conventions)
    arm_order: int = 1                   # Legendre order of each arm's bending strains
    object_order: int = 0                # Legendre order of the object's bending strains
    torsion: bool = False                # add torsion (same order) to every rod's basis
    n_gauss: int = 5                     # Gauss-Legendre points per rod
    zanna_order: int = 4                 # 4: two-point Zanna collocation; 2: midpoint

    def __post_init__(self):
        """Check every field at construction; an error names the field and says what it must be."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "marker_stations":
                continue                                   # after arm_length (below)
            if f.name == "torsion":
                if not isinstance(v, bool):
                    raise ValueError(f"torsion must be True or False, got {v!r}")
            elif f.name in _INTEGER_FIELDS:
                least = 1 if f.name == "n_gauss" else 0
                if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < least:
                    kind = "a positive" if least else "a non-negative"
                    raise ValueError(f"{f.name} must be {kind} integer, got {v!r}")
            elif isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise ValueError(f"{f.name} must be a finite number, got {v!r}")
            elif f.name.endswith("poisson_ratio"):
                if not -1 < v < 0.5:
                    raise ValueError(f"{f.name} must lie in (-1, 0.5), got {v!r}")
            elif f.name in _POSITIVE_FIELDS:
                if not v > 0:
                    raise ValueError(f"{f.name} must be positive, got {v!r}{_POSITIVE_FIELDS[f.name]}")
            elif not v >= 0:
                raise ValueError(f"{f.name} must be non-negative, got {v!r}")
            # Plain int / float, whatever numeric type was given (numpy's included): the parameters
            # key dataset caches through their JSON form, where np.int64(1) would be "1", not 1.
            if f.name != "torsion":
                object.__setattr__(self, f.name, int(v) if f.name in _INTEGER_FIELDS else float(v))
        if self.zanna_order not in (2, 4):
            raise ValueError(f"zanna_order must be 2 or 4, got {self.zanna_order}")
        self._check_marker_stations()
        if self.arm_order == 0 and self.object_order == 0 and not self.torsion:
            raise ValueError(
                "arm_order=0 with object_order=0 and torsion=False is not supported: the chain then has "
                "12 coordinates for its 12 closure equations, and the closure equations are dependent "
                "(three constant-curvature, bending-only rods make a one-degree-of-freedom mechanism: "
                "the constraint Jacobian has rank 11 at every closed configuration), so the reaction "
                "wrenches are not unique and the KKT and projection systems are singular. "
                "Use arm_order >= 1, object_order >= 1 or torsion=True")

    def _check_marker_stations(self):
        v = self.marker_stations
        try:
            stations = tuple(v)
        except TypeError:
            raise ValueError(f"marker_stations must be a sequence of stations X [m], got {v!r}") from None
        if not stations:
            raise ValueError("marker_stations must hold at least one station X [m] per arm, got none")
        for x in stations:
            if isinstance(x, bool) or not isinstance(x, numbers.Real) or not math.isfinite(x):
                raise ValueError(f"marker_stations must hold finite numbers X [m], got {v!r}")
        if not all(0 < x <= self.arm_length for x in stations):
            raise ValueError(f"marker_stations must lie in (0, arm_length] = (0, {self.arm_length}] m, got {v!r}")
        # A tuple of floats, whatever sequence was given: the parameters are hashable (cache keys).
        object.__setattr__(self, "marker_stations", tuple(float(x) for x in stations))


_INTEGER_FIELDS = ("arm_order", "object_order", "n_gauss", "zanna_order")
# Fields that must be strictly positive, with the reason where it is not obvious.
_POSITIVE_FIELDS = {
    "arm_length": "", "arm_diameter": "", "arm_youngs_modulus": "",
    "object_length": "", "object_diameter": "", "object_youngs_modulus": "",
    "base_separation": " (the arms' bases must be apart)",
    "tendon_offset": " (with no offset the tendons have no moment arm: the inputs would do nothing)",
}


def paper_description(params: PlatformParameters | None = None) -> PlatformDescription:
    """The paper's platform (Sec. V-A) with the discretization of Sec. IV-A, as a description.

    Frames: CR1's base at (0, 0, 0) with local (x, y, z) = (W+z, W+x, W+y); CR2's base at
    (base_separation, 0, 0) with (W+z, W-x, W-y), so each arm's local y points at the other arm and
    bending about local z bows the arms towards each other. Tendon k of an arm sits at the section
    offset r_t (0, cos phi_k, sin phi_k), phi_k = 0, 90, 180, 270 deg, runs the whole arm and ends at
    its tip; input u1 pulls CR1's 0 deg tendon when positive and its 180 deg one when negative, u2
    CR1's 90/270 deg pair, u3 and u4 CR2's. The object (Nitinol) sits on a free joint at its base.
    Connections (both rigid): 1. CR1 tip = object base; 2. CR2 tip turned by R_y(pi) = object tip.
    Markers CR1_M1..M4, CR2_M1..M4 at ``marker_stations`` on each arm.
    """
    p = PlatformParameters() if params is None else params
    arm = RodSection(p.arm_length, p.arm_diameter, p.arm_youngs_modulus, p.arm_poisson_ratio, p.arm_density)
    obj = RodSection(p.object_length, p.object_diameter, p.object_youngs_modulus, p.object_poisson_ratio,
                     p.object_density)
    tors = p.arm_order if p.torsion else None
    arm_orders = (tors, p.arm_order, p.arm_order, None, None, None)
    obj_orders = (p.object_order if p.torsion else None, p.object_order, p.object_order, None, None, None)
    r1 = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0))
    r2 = ((0.0, -1.0, 0.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0))
    rods = (RodSpec("CR1", arm, arm_orders, "world", r1, (0.0, 0.0, 0.0)),
            RodSpec("CR2", arm, arm_orders, "world", r2, (p.base_separation, 0.0, 0.0)),
            RodSpec("obj", obj, obj_orders, "free"))
    stations, markers = [], []
    for a in (1, 2):
        for i, x in enumerate(p.marker_stations, start=1):
            stations.append(StationSpec(f"CR{a}_M{i}", f"CR{a}", x))
            markers.append(f"CR{a}_M{i}")
    stations += [StationSpec("CR1_tip", "CR1", p.arm_length),
                 StationSpec("CR2_tip", "CR2", p.arm_length, rotation_vector=(0.0, math.pi, 0.0)),
                 StationSpec("obj_base", "obj", 0.0), StationSpec("obj_tip", "obj", p.object_length)]
    angles = [k * (math.pi / 2) for k in range(4)]
    tendons = []
    for a, (u_a, u_b) in ((1, ("u1", "u2")), (2, ("u3", "u4"))):
        for k, (inp, sign) in enumerate(((u_a, 1.0), (u_b, 1.0), (u_a, -1.0), (u_b, -1.0))):
            off = (0.0, p.tendon_offset * math.cos(angles[k]), p.tendon_offset * math.sin(angles[k]))
            tendons.append(TendonSpec(f"CR{a}_T{90 * k}", f"CR{a}", off, (0.0, p.arm_length), inp, sign))
    inputs = tuple(InputSpec(f"u{k}", "N", (-5.0, 5.0)) for k in range(1, 5))
    connections = (ConnectionSpec("C1", "CR1_tip", "obj_base"), ConnectionSpec("C2", "CR2_tip", "obj_tip"))
    return PlatformDescription("paper_ccr", rods, tuple(stations), tuple(tendons), connections, (), inputs,
                               tuple(markers), p.gravity, p.n_gauss, p.zanna_order, "arch",
                               tuple(sorted(dataclasses.asdict(p).items())))


def make_platform(**overrides):
    """The closed-chain model of the paper's platform, with keyword overrides of :class:`PlatformParameters`.

    Example: ``make_platform()`` is the paper's 16-coordinate model; ``make_platform(arm_order=3,
    object_order=2)`` a finer one; ``make_platform(arm_density=0.0, object_density=0.0)`` removes
    gravity's load. An unknown keyword raises ``TypeError`` naming it. The same platform is shipped as
    the description ``ccrlib/platforms/paper_ccr.toml`` (``load_platform("paper_ccr")``).
    """
    known = {f.name for f in dataclasses.fields(PlatformParameters)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"make_platform() got unknown parameter(s) {unknown}; known: {sorted(known)}")
    params = PlatformParameters(**overrides)
    return ChainModel(paper_description(params), params)


def load_platform(name_or_path, **overrides):
    """The model of a platform description: a shipped one by name (``"paper_ccr"``, the files of
    ``ccrlib/platforms/``) or a path to a TOML file. ``overrides`` replace entries of the file's
    ``[parameters]`` table (an unknown one is a TypeError naming it). An invalid description raises
    :class:`~ccrlib.model.description.DescriptionError` naming the entry.

    The shipped ``paper_ccr`` gives the same model as :func:`make_platform` (its parameters are
    PlatformParameters' names), and its ``params`` is then set too. A description with
    displacement-driven tendons gives a :class:`~ccrlib.model.displacement.DisplacementDrivenModel`
    (:func:`build_model`).
    """
    desc = read_description(name_or_path, **overrides)
    params = None
    if desc.name == "paper_ccr":
        fields = {f.name for f in dataclasses.fields(PlatformParameters)}
        params = PlatformParameters(**{k: v for k, v in desc.parameters if k in fields})
        if paper_description(params) != desc:
            params = None            # an edited copy: not the paper's platform any more
    return build_model(desc, params)


def build_model(description, params=None):
    """The model of a checked description: a :class:`ChainModel`, or for a platform with
    displacement-driven tendons a :class:`~ccrlib.model.displacement.DisplacementDrivenModel`
    (strokes in; its ``tension_model`` is the ChainModel of its tension twin)."""
    if description.displacement_tendons:
        from .displacement import DisplacementDrivenModel
        return DisplacementDrivenModel(description, params)
    return ChainModel(description, params)
