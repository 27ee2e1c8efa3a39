"""Periodic minimum image (numba kernel)."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def minimum_image(d: float, edge: float, inv_edge: float) -> float:
    """Minimum-image component of a separation along one periodic edge."""
    return d - edge * np.rint(d * inv_edge)
