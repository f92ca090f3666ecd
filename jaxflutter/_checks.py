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


def check_finite_arrays(name: str, tree) -> None:
    """Every concrete floating-point array in `tree` (a model) finite: a model whose tensors
    hold NaN or inf (a failed projection, a damaged file, an edit) is refused before a solve,
    which would only end in `max_steps_reached` with NaN measures. Tracers are skipped, and a
    basis's `yaw`, where NaN marks modes of no single flight state (`span_basis`)."""
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        if jax.tree_util.keystr(path).endswith("basis.yaw"):
            continue
        if (isinstance(leaf, jax.Array | np.ndarray) and not isinstance(leaf, jax.core.Tracer)
                and np.issubdtype(leaf.dtype, np.inexact)
                and not np.all(np.isfinite(np.asarray(leaf)))):
            raise ValueError(f"{name}{jax.tree_util.keystr(path)} holds NaN or inf")


def file_number(where: str, value) -> float:
    """A number read from a file (TOML): a finite int or float, never a bool or a string."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{where} must be finite, got {value!r}")
    return float(value)


def file_integer(where: str, value) -> int:
    """An integer read from a file (TOML), never a bool, a float or a string."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{where} must be an integer, got {value!r}")
    return value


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
