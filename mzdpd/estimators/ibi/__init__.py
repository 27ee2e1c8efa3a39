"""Iterative Boltzmann inversion (IBI) with the built-in DPD engine (docs/design.md §5).

* :mod:`~mzdpd.estimators.ibi.driver` — :class:`IterativeBoltzmannInversion`: the iterations,
  their errors and the stop rules (module doc);
* :mod:`~mzdpd.estimators.ibi.update` — the update rule U_{k+1} = U_k + α k_BT ln(g_k/g_target)
  (+ smoothing, pressure ramp);
* :mod:`~mzdpd.estimators.ibi.checkpoint` — one ``.npz`` per finished iteration, to resume;
* :mod:`~mzdpd.estimators.ibi.records` — :class:`IBIPairRecord`, :class:`IBIIteration`,
  :class:`IBIResult`.
"""

from mzdpd.estimators.ibi.driver import IterativeBoltzmannInversion
from mzdpd.estimators.ibi.records import IBIIteration, IBIPairRecord, IBIResult

__all__ = ["IBIIteration", "IBIPairRecord", "IBIResult", "IterativeBoltzmannInversion"]
