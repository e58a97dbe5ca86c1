"""How many torch threads a solve uses: one for a single input, torch's own setting for a batch.

The matrices of one solve are small (tens of rows): torch's intra-op threads gain nothing on them
and lose a great deal to synchronisation, worst when another process keeps the other cores busy
(a notebook, a test run, a second solve). So a solve of one input runs on one thread and gives the
previous setting back afterwards; a batch keeps whatever torch is set to, because there the work
per operation is large enough to share.

Override with :func:`set_single_input_threads` or the environment variable
``CCR_SINGLE_INPUT_THREADS`` (an integer; ``0`` leaves torch's setting alone for single inputs too).
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import torch

__all__ = ["single_input_threads", "set_single_input_threads", "threads_for"]

_OVERRIDE: list[int | None] = [None]


def _from_environment() -> int:
    raw = os.environ.get("CCR_SINGLE_INPUT_THREADS", "").strip()
    if not raw:
        return 1
    try:
        n = int(raw)
    except ValueError:
        raise ValueError(f"CCR_SINGLE_INPUT_THREADS must be a whole number of threads (0: torch's setting), "
                         f"not {raw!r}") from None
    if n < 0:
        raise ValueError(f"CCR_SINGLE_INPUT_THREADS must be >= 0, not {n}")
    return n


def single_input_threads() -> int:
    """The number of torch threads a solve of one input uses (0: torch's setting, untouched)."""
    return _OVERRIDE[0] if _OVERRIDE[0] is not None else _from_environment()


def set_single_input_threads(n: int | None) -> None:
    """Set the threads of single-input solves: ``n`` >= 1, 0 for torch's own setting, ``None`` to go
    back to the default (``CCR_SINGLE_INPUT_THREADS``, else 1)."""
    if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 0):
        raise ValueError(f"threads must be a whole number >= 0 or None, not {n!r}")
    _OVERRIDE[0] = n


@contextmanager
def threads_for(samples: int):
    """Run the block with the threads a solve of ``samples`` inputs should use (see the module)."""
    n = single_input_threads() if samples == 1 else 0
    before = torch.get_num_threads()
    if n == 0 or n == before:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
