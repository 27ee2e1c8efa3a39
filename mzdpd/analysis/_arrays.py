"""Small array helpers shared by the analysis modules (private to mzdpd.analysis)."""

from __future__ import annotations

import numpy as np


def read_only(a: np.ndarray) -> np.ndarray:
    """A private, read-only copy of ``a``."""
    a = np.array(a)
    a.flags.writeable = False
    return a


def divide_or_zero(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """``num / den`` where ``den > 0``, else 0 (broadcasting)."""
    num, den = np.broadcast_arrays(np.asarray(num, dtype=np.float64), den)
    out = np.zeros(num.shape)
    np.divide(num, den, out=out, where=den > 0)
    return out
