"""Figures shared by the notebooks: the chain in 3-D and in side view, and saving as PNG + PDF."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from .. import paths

__all__ = ["chain_curves", "plot_chain_side", "plot_chain_3d", "save_figure"]

ROD_STYLE = {"CR1": ("CR1", "tab:blue"), "CR2": ("CR2", "tab:orange"), "obj": ("object", "tab:green")}
_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


_DRAWING_MODELS: dict = {}


def _style(model, r: int) -> tuple[str, str]:
    name = model.rod_names[r]
    return ROD_STYLE.get(name, (name, _COLORS[r % len(_COLORS)]))


def chain_curves(model, q, n_gauss: int = 24) -> list[np.ndarray]:
    """Backbone curves of every rod of the model [m], each (P, 3), for drawing.

    q means the same for any number of quadrature points (only the integration grid changes), so
    the curves are drawn from a copy of the model with ``n_gauss`` stations per rod.
    """
    from ..model.chain import ChainModel

    rods = tuple(dataclasses.replace(r, n_gauss=None) for r in model.description.rods)
    key = dataclasses.replace(model.description, rods=rods, n_gauss=n_gauss)
    if key not in _DRAWING_MODELS:
        _DRAWING_MODELS[key] = ChainModel(key)
    fine = _DRAWING_MODELS[key]
    g = fine.poses(torch.as_tensor(q, dtype=torch.float64)).detach().numpy()
    return [g[r, : fine.tips[r] + 1, :3, 3] for r in range(len(fine.rod_names))]


def plot_chain_side(ax, model, q, label_markers: bool = True, alpha: float = 1.0, style: str = "-"):
    """Side view (x-z plane) of the chain with its markers."""
    for r, curve in enumerate(chain_curves(model, q)):
        name, color = _style(model, r)
        ax.plot(curve[:, 0], curve[:, 2], style, color=color, alpha=alpha, label=name, lw=2)
    m = model.markers(torch.as_tensor(q, dtype=torch.float64)).detach().numpy()
    ax.plot(m[:, 0], m[:, 2], "ko", ms=4, alpha=alpha, label="markers" if label_markers else None)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal")
    return ax


def plot_chain_3d(ax, model, q):
    """3-D view of the chain with markers and the rods' fixed bases."""
    curves = chain_curves(model, q)
    for r, curve in enumerate(curves):
        name, color = _style(model, r)
        ax.plot(curve[:, 0], curve[:, 1], curve[:, 2], color=color, lw=2, label=name)
    m = model.markers(torch.as_tensor(q, dtype=torch.float64)).detach().numpy()
    ax.scatter(m[:, 0], m[:, 1], m[:, 2], color="k", s=12, label="markers")
    fixed = np.array([r.base_position for r in model.description.rods if r.base == "world"])
    ax.scatter(fixed[:, 0], fixed[:, 1], fixed[:, 2], marker="s", color="gray", s=30, label="bases")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    pts = np.concatenate(curves + [fixed])
    lo, hi = pts.min(0), pts.max(0)
    span = max(float((hi - lo).max()), 1e-3)
    mid = 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - span / 2 - 0.05, mid[0] + span / 2 + 0.05)
    ax.set_ylim(mid[1] - span / 2 - 0.05, mid[1] + span / 2 + 0.05)
    ax.set_zlim(min(0.0, lo[2]), min(0.0, lo[2]) + span)
    return ax


def save_figure(fig, name: str) -> list[Path]:
    """Write ``fig`` as PNG (150 dpi) and PDF under the results' figures folder; returns the paths."""
    out = []
    for ext in ("png", "pdf"):
        path = paths.figures_dir() / f"{name}.{ext}"
        fig.savefig(path, dpi=150, bbox_inches="tight")
        out.append(path)
    return out
