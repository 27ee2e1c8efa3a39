"""mzdpd.dpd: the built-in DPD engine (docs/design.md §6).

:class:`State` (state.py), :class:`DPDEngine` (engine.py), the thermo series (thermo.py) and
the blow-up diagnosis (blowup.py).
"""

from .blowup import SimulationBlowUp
from .engine import INTEGRATORS, DPDEngine, RunResult, Sampler
from .state import EngineError, State
from .thermo import ThermoRecord, ThermoSeries

__all__ = [
    "INTEGRATORS",
    "DPDEngine",
    "EngineError",
    "RunResult",
    "Sampler",
    "SimulationBlowUp",
    "State",
    "ThermoRecord",
    "ThermoSeries",
]
