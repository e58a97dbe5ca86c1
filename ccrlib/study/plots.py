"""Figures shared by the notebooks: the chain in 3-D and in side view, and saving as PNG + PDF."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from .. import paths

__all__ = ["chain_curves", "plot_chain_side", "plot_chain_3d", "save_figure"]

ROD_STYLE = {0: ("CR1", "tab:blue"), 1: ("CR2", "tab:orange"), 2: ("object", "tab:green")}


_DRAWING_MODELS: dict = {}


def chain_curves(model, q, n_gauss: int = 24) -> list[np.ndarray]:
    """Backbone curves of CR1, CR2 and the object [m], each (P, 3), for drawing.

    q means the same for any number of quadrature points (only the integration grid changes), so
    the curves are drawn from a copy of the model with ``n_gauss`` stations per rod.
    """
    from ..model.platform import make_platform

    key = dataclasses.replace(model.params, n_gauss=n_gauss)
    if key not in _DRAWING_MODELS:
        _DRAWING_MODELS[key] = make_platform(**dataclasses.asdict(key))
    fine = _DRAWING_MODELS[key]
    g = fine.poses(torch.as_tensor(q, dtype=torch.float64)).detach().numpy()
    return [g[r, : fine._tip[r] + 1, :3, 3] for r in range(3)]


def plot_chain_side(ax, model, q, label_markers: bool = True, alpha: float = 1.0, style: str = "-"):
    """Side view (x-z plane) of the chain with its markers."""
    for r, curve in enumerate(chain_curves(model, q)):
        name, color = ROD_STYLE[r]
        ax.plot(curve[:, 0], curve[:, 2], style, color=color, alpha=alpha, label=name, lw=2)
    m = model.markers(torch.as_tensor(q, dtype=torch.float64)).detach().numpy()
    ax.plot(m[:, 0], m[:, 2], "ko", ms=4, alpha=alpha, label="markers" if label_markers else None)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal")
    return ax


def plot_chain_3d(ax, model, q):
    """3-D view of the chain with markers and bases."""
    for r, curve in enumerate(chain_curves(model, q)):
        name, color = ROD_STYLE[r]
        ax.plot(curve[:, 0], curve[:, 1], curve[:, 2], color=color, lw=2, label=name)
    m = model.markers(torch.as_tensor(q, dtype=torch.float64)).detach().numpy()
    ax.scatter(m[:, 0], m[:, 1], m[:, 2], color="k", s=12, label="markers")
    ax.scatter([0, model.params.base_separation], [0, 0], [0, 0], marker="s", color="gray", s=30, label="bases")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    span = model.params.base_separation
    ax.set_xlim(-0.05, span + 0.05)
    ax.set_ylim(-span / 2 - 0.05, span / 2 + 0.05)
    ax.set_zlim(0, span)
    return ax


def save_figure(fig, name: str) -> list[Path]:
    """Write ``fig`` as PNG (150 dpi) and PDF under the results' figures folder; returns the paths."""
    out = []
    for ext in ("png", "pdf"):
        path = paths.figures_dir() / f"{name}.{ext}"
        fig.savefig(path, dpi=150, bbox_inches="tight")
        out.append(path)
    return out
