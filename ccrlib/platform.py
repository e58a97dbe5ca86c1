"""The canonical co-manipulative platform of ``shared/design/platform.md`` and its discretization.

``make_platform(**overrides)`` builds the closed-chain model; every physical parameter and every
discretization choice is a keyword. SI units throughout.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

__all__ = ["PlatformParameters", "make_platform"]


@dataclass(frozen=True)
class PlatformParameters:
    """Every number of the platform (platform.md) and of its GVS discretization (paper, Sec. IV-A)."""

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
    marker_stations: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4)   # X of the 4 markers on each arm [m]
    # Discretization (paper, Sec. IV-A; SoRoSim conventions)
    arm_order: int = 1                   # Legendre order of each arm's bending strains
    object_order: int = 0                # Legendre order of the object's bending strains
    torsion: bool = False                # add torsion (same order) to every rod's basis
    n_gauss: int = 5                     # Gauss-Legendre points per rod
    zanna_order: int = 4                 # 4: two-point Zanna collocation; 2: midpoint

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "marker_stations":
                if not all(0 < x <= self.arm_length for x in v):
                    raise ValueError(f"marker_stations must lie in (0, arm_length], got {v}")
            elif f.name == "torsion":
                if not isinstance(v, bool):
                    raise ValueError(f"torsion must be True or False, got {v!r}")
            elif f.name in ("arm_order", "object_order", "n_gauss", "zanna_order"):
                if not isinstance(v, int) or v < 0 or (f.name == "n_gauss" and v < 1):
                    raise ValueError(f"{f.name} must be a non-negative integer (n_gauss >= 1), got {v!r}")
            elif f.name.endswith("poisson_ratio"):
                if not -1 < v < 0.5:
                    raise ValueError(f"{f.name} must lie in (-1, 0.5), got {v!r}")
            elif not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{f.name} must be a finite non-negative number, got {v!r}")
        if self.zanna_order not in (2, 4):
            raise ValueError(f"zanna_order must be 2 or 4, got {self.zanna_order}")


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
    if "marker_stations" in overrides:
        overrides["marker_stations"] = tuple(float(x) for x in overrides["marker_stations"])
    return ClosedChainModel(PlatformParameters(**overrides))
