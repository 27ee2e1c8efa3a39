"""mzdpd.dpd: the built-in DPD engine, its observables and its starting states."""

from mzdpd.dpd.engine import EngineError, State

__all__ = ["EngineError", "State"]
