"""The exporters' error: a model or state that cannot be exported, the message naming what."""

from __future__ import annotations

import mzdpd.errors
from mzdpd.errors import ExportError  # one class, one name: the exporters raise the base's


class OpenMMExportError(ExportError):
    """The model (or state) cannot be exported to OpenMM; the message names what and why."""


class OpenMMExportWarning(mzdpd.errors.MzdpdWarning):
    """Part of the model is not exported to OpenMM (e.g. the transverse friction γ⊥)."""
