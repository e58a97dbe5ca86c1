"""Training the ANN and the PINN of the simulation study (paper, Sec. III and IV-A).

Losses in the paper's spaces: L_data on standardised coordinates (eq. 24), L_phys on the projected
equilibrium residual of the de-standardised prediction (eq. 25) and L_con on the closure error
(eq. 26), the last two differentiated through the GVS model by autograd. Loss weights by gradient-
norm balancing at initialisation (eqs. 29-30). ANN and PINN share architecture, initialisation
(the same seed) and optimiser (Adam, learning rate 1e-3, 500 epochs); the ANN uses L_data only.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import torch

from .networks import NetworkConfig, ShapeNetwork

__all__ = ["TrainingConfig", "data_loss", "physics_losses", "gradient_norms", "balanced_weights",
           "add_label_noise", "train_network", "TrainingResult"]

_F64 = torch.float64


@dataclass(frozen=True)
class TrainingConfig:
    """One training run.

    Attributes:
        kind: "ann" (L_data only), "pinn" (plus L_phys and L_con on the labelled inputs) or
            "pinn+colloc" (physics terms also at unlabelled collocation inputs).
        epochs, lr: Adam's budget and learning rate (the paper's 500 and 1e-3).
        batch_size: samples per step; None = the whole labelled set (one step per epoch).
        weights: (lambda_phys, lambda_con); None = gradient-norm balancing at initialisation (eq. 30).
        n_collocation: unlabelled inputs drawn once, uniformly from the input box, for
            "pinn+colloc"; the physics terms of every step are evaluated on the labelled inputs
            of the step and on all of them.
        seed: seeds the initialisation, the mini-batch order and the collocation draw.
        physics_batch: evaluate the physics terms on this many samples of each mini-batch (its
            first ones, in random order); None = all of them.
        lr_final: if set, the learning rate decays exponentially from lr to lr_final over the epochs.
    """

    kind: str = "pinn"
    epochs: int = 500
    lr: float = 1e-3
    batch_size: int | None = None
    weights: tuple[float, float] | None = None
    n_collocation: int = 0
    seed: int = 0
    physics_batch: int | None = None
    lr_final: float | None = None
    network: NetworkConfig = NetworkConfig()

    def __post_init__(self):
        if self.kind not in ("ann", "pinn", "pinn+colloc"):
            raise ValueError(f"kind must be 'ann', 'pinn' or 'pinn+colloc', got {self.kind!r}")
        if self.kind == "pinn+colloc" and self.n_collocation <= 0:
            raise ValueError("kind 'pinn+colloc' needs n_collocation > 0")


# eq. (24)
def data_loss(net: ShapeNetwork, u: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """L_data = 1/(N_d n) sum_j ||q~_hat_j - q~_j||^2, in standardised coordinates."""
    return ((net(net.scale_inputs(u)) - net.standardize(q)) ** 2).mean()


# eqs. (25), (26)
def physics_losses(model, net: ShapeNetwork, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """L_phys = 1/(N n) sum ||E_phys(q_hat, u)||^2 and L_con = 1/(N n_c) sum ||e(q_hat)||^2."""
    E = model._residual(net.physical(u), u)
    return (E[:, :model.n] ** 2).mean(), (E[:, model.n:] ** 2).mean()


def gradient_norms(model, net: ShapeNetwork, u: torch.Tensor, q: torch.Tensor) -> dict[str, float]:
    """g_i = ||grad_theta L_i||_2 over all trainable parameters, each term on its own (eq. 29)."""
    params = [p for p in net.parameters() if p.requires_grad]
    l_data = data_loss(net, u, q)
    l_phys, l_con = physics_losses(model, net, u)
    out = {}
    for name, loss in (("data", l_data), ("phys", l_phys), ("con", l_con)):
        grads = torch.autograd.grad(loss, params, retain_graph=True)
        out[name] = float(torch.sqrt(sum((g ** 2).sum() for g in grads)))
    return out


def balanced_weights(g: dict[str, float]) -> tuple[float, float]:
    """lambda_phys = g_data / g_phys and lambda_con = g_data / g_con, with lambda_data = 1 (eq. 30)."""
    return g["data"] / g["phys"], g["data"] / g["con"]


# eq. (28)
def add_label_noise(q: torch.Tensor, eta: float, generator: torch.Generator) -> torch.Tensor:
    """q + eps, eps_k ~ N(0, eta^2 sigma_k^2) with sigma_k the std of the clean labels q (N, n)."""
    if eta < 0:
        raise ValueError(f"eta must be >= 0, got {eta}")
    sigma = q.std(dim=0)
    return q + eta * sigma * torch.randn(q.shape, dtype=_F64, generator=generator)


@dataclass
class TrainingResult:
    """A trained network with its history: loss terms per epoch, weights used, gradient norms, time."""

    net: ShapeNetwork
    config: TrainingConfig
    weights: tuple[float, float] | None
    grad_norms: dict | None
    history: dict
    seconds: float


def train_network(model, u: torch.Tensor, q: torch.Tensor, config: TrainingConfig,
                  u_box: tuple[torch.Tensor, torch.Tensor] | None = None, validation=None,
                  select_every: int = 10, progress: bool = False) -> TrainingResult:
    """Train a :class:`ShapeNetwork` on labelled (u, q) [N, physical q] with ``config``.

    The normalisation comes from the (possibly noisy) training labels, as in eqs. (20)-(21).
    ``u_box`` (u_min, u_max) bounds the collocation draw (default: the training range).
    ``validation`` (u_val, q_val): every ``select_every`` epochs the relative l2 error on it is
    recorded, and the network returned is the one with the lowest (model selection).
    """
    u = torch.as_tensor(u, dtype=_F64)
    q = torch.as_tensor(q, dtype=_F64)
    gen = torch.Generator().manual_seed(config.seed)
    torch.manual_seed(config.seed)                    # the initialisation: same seed, same weights
    net = ShapeNetwork(config.network, u.min(0).values, u.max(0).values, q.mean(0), q.std(0),
                       meta={"training": asdict(config)})
    weights = grad_norms = None
    physics = config.kind != "ann"
    if physics:
        grad_norms = gradient_norms(model, net, u, q)
        weights = config.weights if config.weights is not None else balanced_weights(grad_norms)
    u_col = None
    if config.kind == "pinn+colloc":
        lo, hi = u_box if u_box is not None else (net.u_min, net.u_max)
        u_col = lo + (hi - lo) * torch.rand(config.n_collocation, u.shape[1], dtype=_F64, generator=gen)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    sched = None
    if config.lr_final is not None:
        gamma = (config.lr_final / config.lr) ** (1 / max(1, config.epochs))
        sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
    history = {"data": [], "phys": [], "con": [], "validation": []}
    best = (math.inf, None, -1)
    bs = config.batch_size or len(u)
    t0 = time.perf_counter()
    from tqdm.auto import tqdm

    for epoch in tqdm(range(config.epochs), desc=f"training {config.kind}", disable=not progress, leave=False):
        order = torch.randperm(len(u), generator=gen) if bs < len(u) else torch.arange(len(u))
        sums = {"data": 0.0, "phys": 0.0, "con": 0.0}
        for i in range(0, len(u), bs):
            idx = order[i:i + bs]
            opt.zero_grad(set_to_none=True)
            loss = l_data = data_loss(net, u[idx], q[idx])
            if physics:
                sub = idx if config.physics_batch is None or bs < len(u) else \
                    idx[torch.randperm(len(idx), generator=gen)]
                u_phys = u[sub][:config.physics_batch]
                u_phys = u_phys if u_col is None else torch.cat([u_phys, u_col])
                l_phys, l_con = physics_losses(model, net, u_phys)
                loss = l_data + weights[0] * l_phys + weights[1] * l_con
                sums["phys"] += l_phys.item() * len(idx)
                sums["con"] += l_con.item() * len(idx)
            sums["data"] += l_data.item() * len(idx)
            loss.backward()
            opt.step()
        if sched is not None:
            sched.step()
        for k in ("data", "phys", "con"):
            history[k].append(sums[k] / len(u) if (physics or k == "data") else math.nan)
        if validation is not None and ((epoch + 1) % select_every == 0 or epoch + 1 == config.epochs):
            with torch.no_grad():
                q_hat = net.physical(validation[0])
            err = float(100 * torch.linalg.norm(q_hat - validation[1]) / torch.linalg.norm(validation[1]))
            history["validation"].append((epoch + 1, err))
            if err < best[0]:
                best = (err, {k: v.clone() for k, v in net.state_dict().items()}, epoch + 1)
    if best[1] is not None:
        net.load_state_dict(best[1])
        net.meta["selected_epoch"] = best[2]
    net.eval()
    net.meta.update({"weights": weights, "grad_norms": grad_norms})
    return TrainingResult(net, config, weights, grad_norms, history, time.perf_counter() - t0)
