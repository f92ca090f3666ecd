"""Small pieces the study results share."""

from __future__ import annotations

import math


def finite_or_none(value) -> float | None:
    """`value` as a float, or None where it is not finite (JSON has no NaN)."""
    value = float(value)
    return value if math.isfinite(value) else None
