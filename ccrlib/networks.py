"""The networks of the study (paper, Sec. III and V-C): normalisation, the MLP, saving and loading.

A :class:`ShapeNetwork` maps physical tendon inputs u (..., 4) [N] to physical GVS coordinates
q (..., 16): inputs are scaled to [-1, 1] by the training minimum and maximum (eq. 20), the MLP
(four 128-unit tanh layers, linear output) predicts standardised coordinates, and those are
de-standardised with the training mean and standard deviation (eq. 21). The normalisation is
part of the saved model, so ``load_model(path).predict(u)`` needs nothing else.
"""

from __future__ import annotations

import copy
import os
import tempfile
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import nn

__all__ = ["NetworkConfig", "ShapeNetwork", "mlp", "save_model", "load_model", "ModelFileError",
           "n_parameters", "folded_network"]

_F64 = torch.float64


class ModelFileError(RuntimeError):
    """A saved model that is unreadable or does not match what the caller asks for."""


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture of the network: widths and activation (the paper's: 4 -> 4 x 128 tanh -> 16)."""

    n_inputs: int = 4
    n_outputs: int = 16
    hidden: tuple[int, ...] = (128, 128, 128, 128)
    activation: str = "tanh"


_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "gelu": nn.GELU, "silu": nn.SiLU}


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str = "tanh") -> nn.Sequential:
    """Fully connected network, float64: Linear-activation pairs, then a linear output layer."""
    if activation not in _ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
    layers, width = [], n_in
    for h in hidden:
        layers += [nn.Linear(width, h, dtype=_F64), _ACTIVATIONS[activation]()]
        width = h
    layers.append(nn.Linear(width, n_out, dtype=_F64))
    return nn.Sequential(*layers)


def n_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


class ShapeNetwork(nn.Module):
    """u [N] -> q, with the training normalisation built in (eqs. 20-22).

    Args:
        config: the architecture.
        u_min, u_max: (n_inputs,) training range of the inputs [N] (eq. 20).
        q_mean, q_std: (n_outputs,) training mean and standard deviation of the labels (eq. 21).
        meta: free-form description saved with the model (platform parameters, training setup).
    """

    def __init__(self, config: NetworkConfig, u_min, u_max, q_mean, q_std, meta: dict | None = None):
        super().__init__()
        self.config = config
        self.net = mlp(config.n_inputs, config.hidden, config.n_outputs, config.activation)
        for name, value, size in (("u_min", u_min, config.n_inputs), ("u_max", u_max, config.n_inputs),
                                  ("q_mean", q_mean, config.n_outputs), ("q_std", q_std, config.n_outputs)):
            t = torch.as_tensor(value, dtype=_F64).reshape(-1)
            if t.shape != (size,) or not torch.isfinite(t).all():
                raise ValueError(f"{name} must be {size} finite numbers, got shape {tuple(t.shape)}")
            self.register_buffer(name, t.clone())
        if not bool((self.u_max > self.u_min).all()):
            raise ValueError("u_max must exceed u_min for every input (eq. 20 divides by the range)")
        if not bool((self.q_std > 0).all()):
            raise ValueError("q_std must be positive for every coordinate (eq. 21 divides by it)")
        self.meta = dict(meta or {})

    # eq. (20)
    def scale_inputs(self, u: torch.Tensor) -> torch.Tensor:
        """u~ = 2 (u - u_min) / (u_max - u_min) - 1."""
        return 2 * (u - self.u_min) / (self.u_max - self.u_min) - 1

    # eq. (21)
    def standardize(self, q: torch.Tensor) -> torch.Tensor:
        """q~ = (q - mu_q) / sigma_q."""
        return (q - self.q_mean) / self.q_std

    def destandardize(self, q_std: torch.Tensor) -> torch.Tensor:
        """q = mu_q + sigma_q q~."""
        return self.q_mean + self.q_std * q_std

    def forward(self, u_scaled: torch.Tensor) -> torch.Tensor:
        """The network proper, N_theta(u~) = q~ (eq. 22): scaled inputs -> standardised coordinates."""
        return self.net(u_scaled)

    def physical(self, u: torch.Tensor) -> torch.Tensor:
        """Differentiable physical map u -> q (for training with physics losses). (..., 4) -> (..., 16)."""
        return self.destandardize(self.net(self.scale_inputs(u)))

    def predict(self, u, warn: bool = True) -> torch.Tensor:
        """Physical u (..., n_inputs) [N] -> physical q (..., n_outputs), without autograd.

        Inputs outside the training range are predicted too, with a warning naming how many.
        """
        u = torch.as_tensor(u, dtype=_F64)
        if u.ndim == 0 or u.shape[-1] != self.config.n_inputs:
            raise ValueError(f"u must have shape (..., {self.config.n_inputs}), got {tuple(u.shape)}")
        if not torch.isfinite(u).all():
            raise ValueError("u contains NaN or infinite values")
        if warn:
            outside = ((u < self.u_min - 1e-9) | (u > self.u_max + 1e-9)).any(-1)
            if bool(outside.any()):
                warnings.warn(f"{int(outside.sum())} input(s) outside the training range "
                              f"[{self.u_min.tolist()}, {self.u_max.tolist()}]: the network extrapolates",
                              RuntimeWarning, stacklevel=2)
        with torch.inference_mode():
            out = self.physical(u)
        return out.clone()          # out of inference mode: an ordinary tensor


def folded_network(model: ShapeNetwork) -> nn.Sequential:
    """The same map u -> q as ``model.physical`` with the normalisation folded into the first and
    last layers (an exact affine composition): fewer operations for timing single predictions."""
    layers = [m for m in model.net]
    first, last = layers[0], layers[-1]
    scale = 2 / (model.u_max - model.u_min)                       # u~ = scale * u + shift
    shift = -scale * model.u_min - 1
    f = nn.Linear(first.in_features, first.out_features, dtype=_F64)
    l = nn.Linear(last.in_features, last.out_features, dtype=_F64)
    with torch.no_grad():
        f.weight.copy_(first.weight * scale)
        f.bias.copy_(first.bias + first.weight @ shift)
        l.weight.copy_(model.q_std[:, None] * last.weight)
        l.bias.copy_(model.q_mean + model.q_std * last.bias)
    # The hidden layers are copied, so that changing the folded network never changes ``model``.
    out = nn.Sequential(f, *copy.deepcopy(layers[1:-1]), l) if len(layers) > 2 else nn.Sequential(f)
    return out.eval().requires_grad_(False)


def save_model(model: ShapeNetwork, path) -> Path:
    """Save weights, normalisation, architecture and meta data atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {"format": "ccrlib.ShapeNetwork/1", "config": asdict(model.config), "meta": model.meta,
            "state_dict": model.state_dict()}
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".partial", dir=path.parent)
    os.close(fd)
    try:
        torch.save(blob, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_model(path, expect: dict | None = None) -> ShapeNetwork:
    """Load a :class:`ShapeNetwork` saved by :func:`save_model`.

    ``expect`` (optional) maps meta keys to required values, e.g. ``{"platform": digest}``; a
    mismatch, or a file that is not such a model, raises :class:`ModelFileError`.
    """
    path = Path(path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise ModelFileError(f"{path}: not a readable model file ({exc})") from exc
    if not isinstance(blob, dict) or blob.get("format") != "ccrlib.ShapeNetwork/1":
        raise ModelFileError(f"{path}: not a ccrlib ShapeNetwork file")
    try:
        cfg = blob["config"]
        config = NetworkConfig(cfg["n_inputs"], cfg["n_outputs"], tuple(cfg["hidden"]), cfg["activation"])
        sd = blob["state_dict"]
        model = ShapeNetwork(config, sd["u_min"], sd["u_max"], sd["q_mean"], sd["q_std"], blob.get("meta"))
        model.load_state_dict(sd)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ModelFileError(f"{path}: incomplete or inconsistent model file ({type(exc).__name__}: {exc})") from exc
    for key, value in (expect or {}).items():
        if model.meta.get(key) != value:
            raise ModelFileError(f"{path}: meta {key!r} is {model.meta.get(key)!r}, expected {value!r}")
    model.eval()
    return model
