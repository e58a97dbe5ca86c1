"""ccrlib: GVS statics of continuum robots described as data (the paper's two-arm co-manipulative
platform first), their equilibrium solvers and their physics-informed networks.

The public face::

    from ccrlib import make_platform, load_platform, solve_equilibrium
    model = make_platform()            # the paper's 16-coordinate model of the platform
    model = load_platform("paper_ccr") # the same, from its description (ccrlib/platforms/*.toml)
    model.residual(q, u)               # [E_phys; e], eq. (18)
    model.markers(q)                   # (..., 8, 3) marker positions [m]
    model.frame(q, "CR1_tip")          # (..., 4, 4) world pose of a named station
    sol = solve_equilibrium(model, u)  # batched equilibrium solve
    base = solve_lm_baseline(model, u) # the paper's LM solver
    res = solve_inputs(model, {"markers": target})   # inverse statics: u for a marker target
    net = load_model("results/models/pinn_full.pt"); net.predict(u)

Layers (each imports only those before it): ``model`` (Lie groups, bases, rods, descriptions, the
chain model and its contract), ``solve``, ``data``, ``learn``, ``study``.
"""

from .learn.networks import load_model
from .model.contract import StaticModel
from .model.description import DescriptionError, PlatformDescription
from .model.displacement import DisplacementDrivenModel
from .model.platform import PlatformParameters, build_model, load_platform, make_platform
from .solve.baseline import BaselineResult, solve_lm_baseline
from .solve.equilibrium import EquilibriumSolution, solve_equilibrium
from .solve.guesses import arch_guess
from .solve.inverse import InverseResult, solve_inputs
from .solve.sensitivity import equilibrium_sensitivity

__all__ = ["PlatformParameters", "make_platform", "load_platform", "PlatformDescription", "DescriptionError",
           "StaticModel", "solve_equilibrium", "EquilibriumSolution", "arch_guess", "solve_lm_baseline",
           "BaselineResult", "load_model", "solve_inputs", "InverseResult", "equilibrium_sensitivity", "build_model",
           "DisplacementDrivenModel"]
