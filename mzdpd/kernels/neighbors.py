"""Periodic minimum image and the pair separation under it (numba kernels, inlined)."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def minimum_image(d: float, edge: float, inv_edge: float) -> float:
    """Minimum-image component of a separation along one periodic edge."""
    return d - edge * np.rint(d * inv_edge)


@nb.njit(cache=True, inline="always")
def separation(
    xi: float,
    yi: float,
    zi: float,
    positions: np.ndarray,
    j: int,
    edges: tuple[float, float, float, float, float, float],
) -> tuple[float, float, float, float]:
    """``(dx, dy, dz, r²)`` of r_i − r_j (nm, nm²) under the minimum image, with r_i =
    ``(xi, yi, zi)``, r_j = ``positions[j]`` and ``edges`` = (L_x, L_y, L_z, 1/L_x, 1/L_y,
    1/L_z) of an orthorhombic box: the pair geometry of the RDF and FM pair loops."""
    bx, by, bz, ibx, iby, ibz = edges
    dx = minimum_image(xi - positions[j, 0], bx, ibx)
    dy = minimum_image(yi - positions[j, 1], by, iby)
    dz = minimum_image(zi - positions[j, 2], bz, ibz)
    return dx, dy, dz, dx * dx + dy * dy + dz * dz
