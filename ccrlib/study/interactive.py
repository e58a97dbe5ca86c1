"""The book's interactive page: the assets that let a browser evaluate the full-data PINN and the
platform's GVS kinematics by itself.

The page (``book/interactive.md`` with ``book/interactive/ccr_view.js``) moves the four tendon
inputs with sliders and draws what the network predicts. Nothing is computed on a server: when the
book is built, :func:`write_assets` writes one script, ``ccr_data.js``, that defines
``window.CCR_INTERACTIVE`` with

* ``network``: the weights, biases and normalisation of ``results/models/pinn_full.pt``
  (:func:`network_asset`), which the page evaluates in float64 (JavaScript numbers are IEEE
  doubles, and JSON carries each weight's shortest round-trip decimal, so the page holds the very
  doubles torch holds);
* ``kinematics``: what the GVS forward kinematics of this platform needs
  (:meth:`ccrlib.model.chain.ChainModel.kinematic_structure`): each rod's Gauss-point strain bases,
  step lengths and reference strain, the map from q to the rods' coordinates, the bases' poses, and
  the stations of the markers and of the connections' ends; the page applies the same Zanna/Magnus
  increments and the same exponential map (with the same series switch) as :mod:`ccrlib.model.rod`
  and :mod:`ccrlib.model.lie`;
* ``exact``: exact equilibria at the nodes of an input grid (:func:`exact_asset`; the 11^4 grid of
  the datasets by default), as little-endian float64 in base64, for the comparison the page shows
  when the sliders sit on a node;
* ``motion``: how far those equilibria move the platform from its u = 0 equilibrium, in the plane
  of that shape and out of it (:func:`motion_asset`): the page sizes its default exaggeration of
  the drawn motion from it and prints it.

A script rather than a JSON file, because a page opened from disk (``file://``) may not fetch
files, but may load scripts.
"""

from __future__ import annotations

import base64
import json
import math
import numbers
import os
import tempfile
from pathlib import Path

import numpy as np
import torch

__all__ = ["network_asset", "exact_asset", "motion_asset", "write_assets", "ASSET_NAME", "PAGE_SCRIPT",
           "MAX_EXACT_NODES"]

_F64 = torch.float64

#: File name of the generated data script (in the book's ``_static/interactive/``).
ASSET_NAME = "ccr_data.js"
#: The committed page script, copied next to it.
PAGE_SCRIPT = Path(__file__).resolve().parents[2] / "book" / "interactive" / "ccr_view.js"
#: The most grid nodes :func:`exact_asset` solves and ships (11^4 = 14 641 for the paper's
#: platform): each is one equilibrium solved at build time and n doubles in the page.
MAX_EXACT_NODES = 100_000


def _floats(x) -> list:
    """Nested lists of Python floats (json writes each as its shortest round-trip decimal)."""
    return torch.as_tensor(x, dtype=_F64).tolist()


def network_asset(net) -> dict:
    """The network as data for the page: ``{"activation", "layers": [{"weight", "bias"}], "u_min",
    "u_max", "q_mean", "q_std"}``; weight (out, in), applied as ``W x + b``, then the activation on
    every layer but the last (eqs. 20-22: inputs scaled to [-1, 1], outputs de-standardised).

    :raises ValueError: for a network the page cannot evaluate (not a ShapeNetwork MLP with tanh
        or relu hidden layers).
    """
    from ..learn.networks import ShapeNetwork

    if not isinstance(net, ShapeNetwork):
        raise ValueError(f"net must be a ShapeNetwork (load_model of a ShapeNetwork file), got {type(net).__name__}")
    act = net.config.activation
    if act not in ("tanh", "relu"):
        raise ValueError(f"the page evaluates tanh and relu networks, this one has activation {act!r}")
    layers = [m for m in net.net if isinstance(m, torch.nn.Linear)]
    return {
        "activation": act,
        "n_inputs": net.config.n_inputs,
        "n_outputs": net.config.n_outputs,
        "layers": [{"weight": _floats(m.weight.detach()), "bias": _floats(m.bias.detach())} for m in layers],
        "u_min": _floats(net.u_min), "u_max": _floats(net.u_max),
        "q_mean": _floats(net.q_mean), "q_std": _floats(net.q_std),
    }


def _grid_equilibria(model, points: int) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    """The grid of ``points`` values per input over the input ranges and its exact equilibria:
    (axes, u (points^n_u, n_u) [N], q (points^n_u, n)), the last input varying fastest.
    Raises as :func:`exact_asset` says."""
    from ..solve.equilibrium import solve_equilibrium

    if isinstance(points, bool) or not isinstance(points, numbers.Integral) or points < 2:
        raise ValueError(f"points must be an integer of at least 2, got {points!r}")
    names = list(getattr(model, "input_names", [f"#{i}" for i in range(model.n_u)]))
    for name, (lo, hi) in zip(names, model.input_ranges.tolist()):
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"input {name} has the range [{lo}, {hi}]: the page's exact table needs every input "
                             "bounded (give it a finite range in the platform description)")
    nodes = points ** model.n_u
    if nodes > MAX_EXACT_NODES:
        raise ValueError(f"the exact table would have {points}^{model.n_u} = {nodes} nodes ({model.n} doubles "
                         f"each); at most {MAX_EXACT_NODES} are solved for the page: lower points")
    axes = [torch.linspace(float(lo), float(hi), points, dtype=_F64) for lo, hi in model.input_ranges]
    u = torch.cartesian_prod(*axes).reshape(-1, model.n_u)
    sol = solve_equilibrium(model, u, warn=False)
    if not bool(sol.converged.all()):
        bad = u[~sol.converged]
        raise RuntimeError(f"{len(bad)} equilibria of the page's exact table did not converge, "
                           f"e.g. at u = {bad[0].tolist()}")
    return axes, u, sol.q.detach()


def _exact_table(axes: list[torch.Tensor], q: torch.Tensor) -> dict:
    q = np.ascontiguousarray(q.numpy(), dtype="<f8")
    return {"values": [a.tolist() for a in axes], "n": q.shape[-1], "q": base64.b64encode(q.tobytes()).decode("ascii")}


def exact_asset(model, points: int = 11) -> dict:
    """Exact equilibria on the grid of ``points`` values per input over the input ranges (the
    datasets' 11^4 grid by default): ``{"values": [per input], "q": base64 of (points^n_u, n)
    little-endian float64, row-major, the last input varying fastest}``.

    :raises ValueError: for ``points`` < 2, an input whose range is not finite (a grid over it has
        no nodes to solve), or a grid of more than :data:`MAX_EXACT_NODES` nodes.
    :raises RuntimeError: if an equilibrium of the grid does not converge (never silently wrong).
    """
    axes, _, q = _grid_equilibria(model, points)
    return _exact_table(axes, q)


def motion_asset(model, u: torch.Tensor, q: torch.Tensor) -> dict:
    """How far the equilibria q (N, n) at the inputs u (N, n_u) [N] move the platform from its
    equilibrium at u = 0, over every station of every rod up to its tip. The plane is the best-fit
    plane of the u = 0 shape's stations (for the paper's platform the arms' plane, x-z); a
    displacement d splits into its component along the plane's unit normal and the rest.

    Returns ``{"normal": (3,), "span_m": the largest extent of the u = 0 shape along x, y or z,
    "largest_m", "largest_u", "in_plane_m", "in_plane_u", "out_of_plane_m", "out_of_plane_u",
    "rods": [{"name", "largest_m", "in_plane_m", "out_of_plane_m"}]}``, lengths in metres, each
    ``*_u`` the input (n_u,) [N] where that largest displacement occurs.
    """
    from ..solve.equilibrium import solve_equilibrium

    rest = solve_equilibrium(model, torch.zeros(model.n_u, dtype=_F64), warn=False)
    if not bool(rest.converged):
        raise RuntimeError("the equilibrium at u = 0 did not converge")
    on_rod = [torch.arange(model.stack.S) <= tip for tip in model.tips]      # stations up to each tip
    p0 = model.poses(rest.q.detach())[..., :3, 3]                                # (R, S, 3)
    points = torch.cat([p0[r][on_rod[r]] for r in range(len(on_rod))])
    centred = points - points.mean(0)
    normal = torch.linalg.svd(centred, full_matrices=False).Vh[-1]             # least-variance direction
    d = model.poses(q)[..., :3, 3] - p0                                          # (N, R, S, 3)
    out = (d @ normal).abs()
    parts = {"largest": d.norm(dim=-1), "in_plane": (d - (d @ normal)[..., None] * normal).norm(dim=-1),
             "out_of_plane": out}
    result = {"normal": normal.tolist(), "span_m": float((points.max(0).values - points.min(0).values).max())}
    rods = [{"name": name} for name in model.rod_names]
    for key, size in parts.items():
        per_rod = torch.stack([size[:, r][:, on_rod[r]].amax(-1) for r in range(len(on_rod))], -1)   # (N, R)
        node = int(per_rod.amax(-1).argmax())
        result[f"{key}_m"] = float(per_rod[node].max())
        result[f"{key}_u"] = u[node].tolist()
        for r, rod in enumerate(rods):
            rod[f"{key}_m"] = float(per_rod[:, r].max())
    result["rods"] = rods
    return result


def write_assets(net, model, dest: str | os.PathLike[str], points: int = 11, source: str = "") -> list[Path]:
    """Write ``ccr_data.js`` (network, kinematics, exact table, motion) and copy the page script into
    ``dest``; atomically (a temporary file, then a rename). ``source`` says where the network came
    from (shown on the page). Returns the written paths.

    :raises ValueError: a network that does not match the model (inputs, coordinates).
    """
    if net.config.n_inputs != model.n_u or net.config.n_outputs != model.n:
        raise ValueError(f"net maps {net.config.n_inputs} inputs to {net.config.n_outputs} coordinates; the "
                         f"platform has n_u = {model.n_u}, n = {model.n}")
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    axes, u, q = _grid_equilibria(model, points)
    data = {"source": source, "network": network_asset(net), "kinematics": model.kinematic_structure(),
            "exact": _exact_table(axes, q), "motion": motion_asset(model, u, q)}
    text = "// Generated by ccrlib.study.interactive: do not edit.\nwindow.CCR_INTERACTIVE = " \
        + json.dumps(data, separators=(",", ":"), allow_nan=False) + ";\n"
    out = []
    for name, content in ((ASSET_NAME, text), (PAGE_SCRIPT.name, PAGE_SCRIPT.read_text(encoding="utf-8"))):
        fd, tmp = tempfile.mkstemp(dir=dest, prefix=f".{name}.", suffix=".partial")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(content)
        os.replace(tmp, dest / name)
        out.append(dest / name)
    return out
