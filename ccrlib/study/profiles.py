"""Run profiles: the ONE place that says what ``"full"`` and ``"smoke"`` mean.

A notebook receives only a profile *name* (its ``parameters`` cell has
``profile = None``, papermill or ``$CCR_PROFILE`` fills it) and asks this module for
the sizes that go with it::

    from ccrlib.study.profiles import get_profile, resolve_profile
    P = get_profile(resolve_profile(profile))
    for order in P.discretization_orders: ...

- ``full``: the paper's scale; what ``results/`` holds.
- ``smoke``: seconds-to-minutes scale, same code paths; used by the tests (nbmake) and CI.

To add a setting: add a field to :class:`Profile` and give it a value in both entries
of ``_PROFILES``. There is deliberately no default value on the fields, so a profile
cannot silently miss one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

DEFAULT_PROFILE = "full"


@dataclass(frozen=True)
class Profile:
    """Sizes and switches of one study profile.

    :ivar name: profile name, ``"full"`` or ``"smoke"``.
    :ivar discretization_orders: arm strain-basis orders swept in the convergence study
        (notebook 01); the object's order is one less.
    :ivar benchmark_repeats: repeats of the single-input timings (notebook 01).
    :ivar benchmark_batch: grid points per input of the batched timing (``n**4`` inputs).
    :ivar dataset_levels: input values of the simulated grids [N] (notebook 02); the full
        profile uses the paper's {-5, ..., 5}.
    :ivar solver_benchmark_inputs: how many of the 30 benchmark configurations notebook 02 times.
    :ivar solver_benchmark_repeats: repeats of each single-solve timing (notebook 02).
    :ivar sweep_sizes, sweep_noise, sweep_seeds: the ANN-vs-PINN grid (notebook 03).
    :ivar sweep_epochs: Adam epochs of every run (the paper's 500).
    :ivar sweep_collocation: unlabelled collocation inputs of the "pinn+colloc" runs.
    :ivar sweep_collocation_batch: of those, how many a training step evaluates the physics at
        (a fresh random subset each step, weighted to an unbiased estimate of the loss over all;
        ``TrainingConfig.collocation_batch``); ``None`` = all of them every step.
    :ivar sweep_jobs: local joblib workers (one torch thread each).
    :ivar full_epochs, full_batch, full_physics_batch: the full-data PINN of notebook 04.
    :ivar paper_recipe_epochs: Adam epochs of notebook 04's second full-data PINN, trained with the
        paper's recipe as far as it is stated (the paper's 500 at a constant 1e-3).
    :ivar offgrid_inputs: random inputs between the grid points on which notebook 04 checks it.
    :ivar pinn_timing: (warm-up runs, timed runs) per input of the PINN timing (the paper's 100, 500).
    :ivar transfer_split: (train, validation, test) of the simulated pretraining set (notebook 05;
        the paper's 931 / 199 / 201 of the 1331 configurations).
    :ivar transfer_epochs: (supervised, physics-informed) pretraining epochs (the paper gives none).
    :ivar proxy_protocol: (measurements, zero-input measurements, inputs measured twice) of the
        hardware proxy's recording (the paper's 817 valid configurations).
    :ivar experiment_split: (train, validation, test) of the recording (the paper's 571 / 122 / 124).
    :ivar finetune_stages: (epochs, learning rate) of each fine-tuning stage (the paper's 100 at 5e-5,
        then 50 at 1e-5).
    :ivar finetune_alpha: alpha_phys of the fine-tuning (the paper's 0.05).
    :ivar finetune_seeds: fine-tuning repeats (mini-batch order and physics samples) per variant.
    :ivar amplitude_factors: factors k of the tendon offset (k x 1.8 mm) of notebook 06's sensitivity
        study; they must bracket the paper-implied marker spread.
    :ivar compliance_factors: factors k of the arms' compliance (E / k) of its second knob.
    :ivar peer_orders: strain orders of notebook 08's discretization study (against the shooting
        solution), at ``max(peer_gauss)`` Gauss points per piece.
    :ivar peer_gauss: Gauss points per piece of its second sweep, at strain order 4.
    :ivar peer_cases: further random cases (tensions and tip wrenches) of notebook 08's tip table.
    :ivar peer_batch: inputs of notebook 08's batched solve.
    :ivar peer_pinn_samples: (train, validation, test) random tension inputs of notebook 08's PINN.
    :ivar peer_pinn_epochs: its Adam epochs.
    :ivar inverse_targets: targets of each kind in notebook 07's inverse statics.
    :ivar control_targets, control_steps: targets and control steps of notebook 07's closed loop.
    :ivar mocap_rows: (train, validation, test) rows kept of the real recording's block split
        (notebook 09; None: all of them).
    :ivar mocap_fractions: fractions of the training rows each method is trained on.
    :ivar mocap_cal_rows, mocap_cal_iter: rows (at most) and Levenberg-Marquardt iterations of each
        calibration; mocap_grid_rows: rows of its starting grid.
    :ivar mocap_sim_samples: simulated strokes the networks are pretrained on.
    :ivar mocap_pretrain_epochs: Adam epochs of that pretraining.
    :ivar mocap_finetune_stages, mocap_data_stages: (epochs, learning rate) stages of the fine-tuning
        and of the data-only network's training.
    :ivar mocap_hidden: hidden widths of the strokes -> tip networks.
    :ivar mocap_seeds: training seeds per method and fraction.
    :ivar mocap_coarse_grid: the calibration's starting grid with two values per parameter.
    :ivar mocap_analysis_rows: rows of the recording (from its start) the path-dependence analysis
        uses (None: all).
    """

    name: str
    discretization_orders: tuple[int, ...]
    benchmark_repeats: int
    benchmark_batch: int
    dataset_levels: tuple[float, ...]
    solver_benchmark_inputs: int
    solver_benchmark_repeats: int
    sweep_sizes: tuple[int, ...]
    sweep_noise: tuple[float, ...]
    sweep_seeds: int
    sweep_epochs: int
    sweep_collocation: int
    sweep_collocation_batch: int | None
    sweep_jobs: int
    full_epochs: int
    full_batch: int
    full_physics_batch: int
    paper_recipe_epochs: int
    offgrid_inputs: int
    pinn_timing: tuple[int, int]
    transfer_split: tuple[int, int, int]
    transfer_epochs: tuple[int, int]
    proxy_protocol: tuple[int, int, int]
    experiment_split: tuple[int, int, int]
    finetune_stages: tuple[tuple[int, float], ...]
    finetune_alpha: float
    finetune_seeds: int
    amplitude_factors: tuple[float, ...]
    compliance_factors: tuple[float, ...]
    peer_orders: tuple[int, ...]
    peer_gauss: tuple[int, ...]
    peer_cases: int
    peer_batch: int
    peer_pinn_samples: tuple[int, int, int]
    peer_pinn_epochs: int
    inverse_targets: int
    control_targets: int
    control_steps: int
    mocap_rows: tuple[int, int, int] | None
    mocap_fractions: tuple[float, ...]
    mocap_cal_rows: int
    mocap_cal_iter: int
    mocap_grid_rows: int
    mocap_sim_samples: int
    mocap_pretrain_epochs: int
    mocap_finetune_stages: tuple[tuple[int, float], ...]
    mocap_data_stages: tuple[tuple[int, float], ...]
    mocap_hidden: tuple[int, ...]
    mocap_seeds: int
    mocap_coarse_grid: bool
    mocap_analysis_rows: int | None


_PROFILES: dict[str, Profile] = {
    "full": Profile(
        name="full",
        discretization_orders=(1, 2, 3, 4, 5),
        benchmark_repeats=200,
        benchmark_batch=11,
        dataset_levels=tuple(float(v) for v in range(-5, 6)),
        solver_benchmark_inputs=30,
        solver_benchmark_repeats=5,
        sweep_sizes=(28, 70, 140),
        sweep_noise=(0.0, 0.25, 0.5),
        sweep_seeds=5,
        sweep_epochs=500,
        sweep_collocation=128,
        sweep_collocation_batch=32,
        sweep_jobs=2,
        full_epochs=300,
        full_batch=256,
        full_physics_batch=32,
        paper_recipe_epochs=500,
        offgrid_inputs=500,
        pinn_timing=(100, 500),
        transfer_split=(931, 199, 201),
        transfer_epochs=(300, 200),
        proxy_protocol=(817, 5, 110),
        experiment_split=(571, 122, 124),
        finetune_stages=((100, 5e-5), (50, 1e-5)),
        finetune_alpha=0.05,
        finetune_seeds=5,
        amplitude_factors=(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0),
        compliance_factors=(1.0, 2.0, 3.0, 4.0, 5.0),
        peer_orders=(0, 1, 2, 3, 4, 5, 6),
        peer_gauss=(6, 8, 12, 16, 24),
        peer_cases=24,
        peer_batch=1000,
        peer_pinn_samples=(6000, 1000, 1000),
        peer_pinn_epochs=300,
        inverse_targets=50,
        control_targets=50,
        control_steps=12,
        mocap_rows=None,
        mocap_fractions=(0.01, 0.05, 0.2, 1.0),
        mocap_cal_rows=150,
        mocap_cal_iter=12,
        mocap_grid_rows=48,
        mocap_sim_samples=4000,
        mocap_pretrain_epochs=300,
        mocap_finetune_stages=((100, 1e-3), (50, 1e-4)),
        mocap_data_stages=((300, 1e-3), (100, 1e-4)),
        mocap_hidden=(64, 64, 64),
        mocap_seeds=2,
        mocap_coarse_grid=False,
        mocap_analysis_rows=None,
    ),
    "smoke": Profile(
        name="smoke",
        discretization_orders=(1, 2, 3),
        benchmark_repeats=20,
        benchmark_batch=6,
        dataset_levels=(-5.0, -2.5, 0.0, 2.5, 5.0),
        solver_benchmark_inputs=3,
        solver_benchmark_repeats=1,
        sweep_sizes=(28, 140),
        sweep_noise=(0.0, 0.5),
        sweep_seeds=2,
        sweep_epochs=10,
        sweep_collocation=32,
        sweep_collocation_batch=8,
        sweep_jobs=2,
        full_epochs=5,
        full_batch=128,
        full_physics_batch=16,
        paper_recipe_epochs=5,
        offgrid_inputs=20,
        pinn_timing=(5, 20),
        transfer_split=(87, 19, 19),
        transfer_epochs=(10, 2),
        proxy_protocol=(40, 3, 5),
        experiment_split=(28, 6, 6),
        finetune_stages=((2, 5e-5), (1, 1e-5)),
        finetune_alpha=0.05,
        finetune_seeds=2,
        amplitude_factors=(1.0, 6.0),
        compliance_factors=(1.0, 3.0),
        peer_orders=(0, 1),
        peer_gauss=(6, 8),
        peer_cases=2,
        peer_batch=10,
        peer_pinn_samples=(150, 30, 30),
        peer_pinn_epochs=3,
        inverse_targets=3,
        control_targets=3,
        control_steps=2,
        mocap_rows=(400, 80, 80),
        mocap_fractions=(0.1, 1.0),
        mocap_cal_rows=24,
        mocap_cal_iter=1,
        mocap_grid_rows=8,
        mocap_sim_samples=120,
        mocap_pretrain_epochs=3,
        mocap_finetune_stages=((2, 1e-3), (1, 1e-4)),
        mocap_data_stages=((2, 1e-3), (1, 1e-4)),
        mocap_hidden=(16, 16),
        mocap_seeds=1,
        mocap_coarse_grid=True,
        mocap_analysis_rows=1500,
    ),
}

PROFILE_NAMES: tuple[str, ...] = tuple(_PROFILES)


def resolve_profile(profile: str | None = None) -> str:
    """Return the profile name to use.

    :param profile: an explicit name, or ``None`` to fall back on ``$CCR_PROFILE``,
        then on ``"full"``.
    :returns: a valid profile name.
    :raises ValueError: if the chosen name is not one of :data:`PROFILE_NAMES`.
    """
    name = profile if profile is not None else os.environ.get("CCR_PROFILE") or DEFAULT_PROFILE
    if name not in _PROFILES:
        raise ValueError(
            f"unknown profile {name!r}; valid profiles are {', '.join(PROFILE_NAMES)}"
            " (set by the notebook parameter `profile` or the CCR_PROFILE environment variable)"
        )
    return name


def get_profile(name: str | None = None) -> Profile:
    """Return the :class:`Profile` for ``name`` (resolved with :func:`resolve_profile`).

    :param name: profile name, or ``None`` for ``$CCR_PROFILE`` / ``"full"``.
    :returns: the frozen profile.
    :raises ValueError: for an unknown name.
    """
    return _PROFILES[resolve_profile(name)]
