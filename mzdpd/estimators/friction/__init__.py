"""Green–Kubo pair friction of the CG model and its time-scale diagnostic (docs/design.md §5).

* :mod:`~mzdpd.estimators.friction.accumulator` — :class:`GreenKuboFriction`, the pair-force
  correlation accumulator (estimator conventions in its module doc) → :class:`FrictionResult`;
* :mod:`~mzdpd.estimators.friction.plateau` — the plateau rules of the running integral
  (:data:`PLATEAU_RULES`, :func:`plateau_lags`);
* :mod:`~mzdpd.estimators.friction.fit` — the smooth γ(r) through the points
  (:func:`fit_friction` → :class:`FrictionFit`);
* :mod:`~mzdpd.estimators.friction.from_h5md` — :func:`friction_from_h5md`, the H5MD file
  driver in bounded memory;
* :mod:`~mzdpd.estimators.friction.timescale` — :func:`timescale_separation`, τ_F against τ_v
  (→ :class:`TimescaleResult`);
* :class:`GreenKuboWarning`, issued for every unreliable estimate.
"""

from mzdpd.estimators.friction.accumulator import FrictionResult, GreenKuboFriction
from mzdpd.estimators.friction.common import GreenKuboWarning
from mzdpd.estimators.friction.fit import FIT_METHODS, FrictionFit, fit_friction
from mzdpd.estimators.friction.from_h5md import friction_from_h5md
from mzdpd.estimators.friction.plateau import PLATEAU_RULES, plateau_lags
from mzdpd.estimators.friction.timescale import (
    SEPARATION_THRESHOLD,
    TimescaleResult,
    timescale_separation,
)

__all__ = [
    "FIT_METHODS",
    "PLATEAU_RULES",
    "SEPARATION_THRESHOLD",
    "FrictionFit",
    "FrictionResult",
    "GreenKuboFriction",
    "GreenKuboWarning",
    "TimescaleResult",
    "fit_friction",
    "friction_from_h5md",
    "plateau_lags",
    "timescale_separation",
]
