"""Validation of a CG model against its MD reference (docs/design.md §7).

* :mod:`mzdpd.validation.metrics` — metrics with errors: :func:`rdf_error`,
  :func:`relative_error`, :func:`pressure_error`, :func:`vacf_error`, :func:`speedup` (the
  quantities compared are computed by :mod:`mzdpd.analysis`);
* :mod:`mzdpd.validation.sweep` — error against run time of the engine over integrators and
  time steps (:func:`engine_sweep`);
* :mod:`mzdpd.validation.figures` — PNG figures (matplotlib imported on first use);
* :mod:`mzdpd.validation.report` — ``report.html``, ``report.md`` and ``metrics.json``
  (:func:`write_report`).

Arrays in, files out: no configuration objects; the pipeline stages call these functions.
"""

from mzdpd.validation.metrics import (
    DiffusionMetric,
    Metric,
    RDFErrorMetric,
    VACFErrorMetric,
    pressure_error,
    rdf_error,
    relative_error,
    speedup,
    vacf_error,
)
from mzdpd.validation.report import (
    REQUIRED_METRICS,
    ReportFigure,
    ReportFiles,
    ReportTable,
    write_report,
)
from mzdpd.validation.sweep import SWEEP_COLUMNS, SweepResult, SweepRun, engine_sweep

__all__ = [
    "REQUIRED_METRICS",
    "SWEEP_COLUMNS",
    "DiffusionMetric",
    "Metric",
    "RDFErrorMetric",
    "ReportFigure",
    "ReportFiles",
    "ReportTable",
    "SweepResult",
    "SweepRun",
    "VACFErrorMetric",
    "engine_sweep",
    "pressure_error",
    "rdf_error",
    "relative_error",
    "speedup",
    "vacf_error",
    "write_report",
]
