"""The canonical co-manipulative platform (the paper's Sec. V-A) and its GVS discretization (Sec. IV-A).

``make_platform(**overrides)`` builds the closed-chain model; every physical parameter and every
discretization choice is a keyword. SI units throughout.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

__all__ = ["PlatformParameters", "make_platform"]


@dataclass(frozen=True)
class PlatformParameters:
    """Every number of the platform (paper, Sec. V-A) and of its GVS discretization (paper, Sec. IV-A).

    The marker stations are this study's choice (the paper gives none); frames and tendon layout are
    stated in :mod:`ccrlib.model.chain`'s module docstring, the strain basis convention in :mod:`ccrlib.model.bases`.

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


def make_platform(**overrides):
    """The closed-chain model of the platform, with keyword overrides of :class:`PlatformParameters`.

    Example: ``make_platform()`` is the paper's 16-coordinate model; ``make_platform(arm_order=3,
    object_order=2)`` a finer one; ``make_platform(arm_density=0.0, object_density=0.0)`` removes
    gravity's load. An unknown keyword raises ``TypeError`` naming it.
    """
    from .chain import ClosedChainModel

    known = {f.name for f in dataclasses.fields(PlatformParameters)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"make_platform() got unknown parameter(s) {unknown}; known: {sorted(known)}")
    return ClosedChainModel(PlatformParameters(**overrides))
