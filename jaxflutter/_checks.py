"""Input validation shared by the library: one clear `ValueError` naming the field.

Checks run on concrete values only; under `jit`/`grad` the values are tracers and the checks were
already made when the inputs were built.
"""

from __future__ import annotations

import math

import jax
import numpy as np


def _concrete(value):
    if isinstance(value, jax.core.Tracer):
        return None
    arr = np.asarray(value, dtype=float)
    return arr


def check_finite(name: str, value) -> None:
    arr = _concrete(value)
    if arr is not None and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")


def check_positive(name: str, value) -> None:
    arr = _concrete(value)
    if arr is None:
        return
    if not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")


def check_nonnegative(name: str, value) -> None:
    arr = _concrete(value)
    if arr is None:
        return
    if not np.all(np.isfinite(arr)) or not np.all(arr >= 0):
        raise ValueError(f"{name} must be non-negative and finite, got {value!r}")


def check_positive_integer(name: str, value) -> None:
    """`value` is an integer ≥ 1 (a count: steps, phases)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")


def check_range(name: str, value, low: float, high: float) -> None:
    """`low < value < high` (open interval)."""
    arr = _concrete(value)
    if arr is None:
        return
    if not np.all(np.isfinite(arr)) or not np.all((arr > low) & (arr < high)):
        raise ValueError(
            f"{name} must lie in ({low:g}, {high:g}), got {value!r}"
            if math.isfinite(high) else f"{name} must exceed {low:g}, got {value!r}"
        )
