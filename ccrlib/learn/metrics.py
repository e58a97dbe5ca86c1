"""Accuracy and physical-consistency metrics of predicted configurations (paper, Sec. IV-B, IV-C).

Definitions (the paper does not spell out its relative error; these are ours, stated once here):

- relative l2 error of q [%]: ``100 ||Q_hat - Q||_F / ||Q||_F`` over the evaluation set, Q stacking
  the configurations (N, 16) row by row;
- response-relative error [%]: the same with the zero-input arch removed,
  ``100 ||Q_hat - Q||_F / ||Q - q(u=0)||_F``. The arch dominates q, so the first metric can be small
  while the tendons' effect is predicted badly; this one measures the part the inputs control;
- mean ||E_phys||_2 and mean ||e||_2 over the evaluation set (eq. 18 at the prediction);
- marker error [mm]: Euclidean distance of each predicted marker to the true one; RMSE and max.
"""

from __future__ import annotations

import torch

__all__ = ["relative_l2", "response_relative_error", "residual_norms", "marker_errors", "evaluate_predictions"]


def relative_l2(q_pred: torch.Tensor, q_true: torch.Tensor) -> float:
    """100 ||Q_hat - Q||_F / ||Q||_F [%]."""
    return float(100 * torch.linalg.norm(q_pred - q_true) / torch.linalg.norm(q_true))


def response_relative_error(q_pred: torch.Tensor, q_true: torch.Tensor, q_zero: torch.Tensor) -> float:
    """100 ||Q_hat - Q||_F / ||Q - q(u=0)||_F [%]."""
    return float(100 * torch.linalg.norm(q_pred - q_true) / torch.linalg.norm(q_true - q_zero))


def residual_norms(model, q: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """||E_phys||_2 and ||e||_2 per sample at configurations q for inputs u. Returns two (N,)."""
    with torch.no_grad():
        E = model.residual(q, u)
    return torch.linalg.vector_norm(E[..., :model.n], dim=-1), torch.linalg.vector_norm(E[..., model.n:], dim=-1)


def marker_errors(model, q_pred: torch.Tensor, q_true: torch.Tensor) -> torch.Tensor:
    """Distance of each predicted marker to the true one [mm]. (N, 16) -> (N, 8)."""
    with torch.no_grad():
        return 1e3 * torch.linalg.vector_norm(model.markers(q_pred) - model.markers(q_true), dim=-1)


def evaluate_predictions(model, q_pred: torch.Tensor, q_true: torch.Tensor, u: torch.Tensor,
                         q_zero: torch.Tensor) -> dict[str, float]:
    """All the metrics above as one dict (the columns of Table II / III)."""
    Ep, en = residual_norms(model, q_pred, u)
    mk = marker_errors(model, q_pred, q_true)
    return {"rel_l2_pct": relative_l2(q_pred, q_true),
            "response_rel_pct": response_relative_error(q_pred, q_true, q_zero),
            "mean_E_phys": float(Ep.mean()), "mean_e": float(en.mean()),
            "marker_rmse_mm": float(torch.sqrt((mk ** 2).mean())), "marker_max_mm": float(mk.max())}
