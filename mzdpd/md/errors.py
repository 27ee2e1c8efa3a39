"""Errors of the MD stage (importable without OpenMM); defined in :mod:`mzdpd.errors`."""

from mzdpd.errors import MDError

__all__ = ["MDError"]
