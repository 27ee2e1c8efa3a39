"""The validation report (docs/design.md §7): ``report.html``, ``report.md`` and ``metrics.json``.

:func:`write_report` takes the metrics, tables, figures (PNG bytes, e.g. from
:mod:`mzdpd.validation.figures`), notes and run information and writes, into one folder:

* ``report.html`` — self-contained: inline CSS, figures embedded as base64 ``data:`` URIs, no
  scripts and no external resources, so it opens from disk without a server;
* ``report.md`` — the same content in Markdown, tables as Markdown tables, each figure written
  as ``<name>.png`` next to it and linked;
* ``metrics.json`` — the metrics, units, tables, notes and run info, NaN and infinities as
  ``null`` (:func:`~mzdpd.io.atomic.finite_or_none`), written last.

Every file is written under a temporary name and renamed when complete
(:mod:`mzdpd.io.atomic`), so a failed report never leaves a half-written file.

The metrics must hold the keys of :data:`REQUIRED_METRICS`; a metric is a
:class:`~mzdpd.validation.metrics.Metric` (or any object with ``as_dict()``), a mapping with
``value`` and ``error``, a number, a string, or a mapping of such; ``error_vs_runtime`` maps
each table name (e.g. ``"engine_sweep"``, ``"md_length"``) to its rows.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd import __version__
from mzdpd.io.atomic import atomic_output, atomic_write_json, atomic_write_text, finite_or_none

__all__ = [
    "METRIC_DESCRIPTIONS",
    "METRIC_UNITS",
    "REQUIRED_METRICS",
    "ReportFigure",
    "ReportFiles",
    "ReportTable",
    "write_report",
]

#: Metric keys every report must have (docs/design.md §7).
REQUIRED_METRICS = (
    "rdf_error",
    "pressure_md",
    "pressure_cg",
    "diffusion_md",
    "diffusion_cg",
    "diffusion_rel_error",
    "vacf_error",
    "speedup",
    "timescale_separation",
    "error_vs_runtime",
)

#: Units of the required metrics ("" dimensionless).
METRIC_UNITS = {
    "rdf_error": "",
    "pressure_md": "kJ mol-1 nm-3",
    "pressure_cg": "kJ mol-1 nm-3",
    "diffusion_md": "nm2 ps-1",
    "diffusion_cg": "nm2 ps-1",
    "diffusion_rel_error": "",
    "vacf_error": "",
    "speedup": "",
    "timescale_separation": "",
}

#: One-line definitions shown next to the metrics.
METRIC_DESCRIPTIONS = {
    "rdf_error": "∫|g_CG − g_MD| dr / ∫ g_MD dr over [0, r_c]",
    "pressure_md": "virial pressure of the MD reference",
    "pressure_cg": "virial pressure of the CG model",
    "diffusion_md": "self-diffusion coefficient, MD (mapped beads)",
    "diffusion_cg": "self-diffusion coefficient, CG model",
    "diffusion_rel_error": "|D_CG / D_MD − 1|",
    "vacf_error": "∫|Ĉ_CG − Ĉ_MD| dt / ∫|Ĉ_MD| dt over the first correlation times",
    "speedup": "(MD CPU s per ps) / (CG CPU s per ps)",
    "timescale_separation": "force correlation time / momentum relaxation time",
}

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True, eq=False)
class ReportTable:
    """A table: ``columns`` are the keys of the dict ``rows`` (or the positions of sequence
    rows), ``headers`` optional column titles (with units) shown instead of the keys, ``caption``
    a sentence under it."""

    name: str
    columns: Sequence[str]
    rows: Sequence[Mapping[str, Any] | Sequence[Any]]
    caption: str = ""
    headers: Sequence[str] | None = None


@dataclass(frozen=True, eq=False)
class ReportFigure:
    """A figure: ``name`` (also its file name, ``<name>.png``, after replacing characters other
    than letters, digits, ``_`` and ``-`` by ``_``), the PNG bytes and a caption."""

    name: str
    png_bytes: bytes
    caption: str = ""


@dataclass(frozen=True)
class ReportFiles:
    """The paths :func:`write_report` wrote."""

    html: Path
    markdown: Path
    metrics: Path
    figures: tuple[Path, ...]


# ---------------------------------------------------------------------------------------------
# plain values


def _plain(obj: Any, where: str = "") -> Any:
    """``obj`` as JSON-ready Python (dicts, lists, str, int, float, bool, None)."""
    if hasattr(obj, "as_dict") and callable(obj.as_dict):
        return _plain(obj.as_dict(), where)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {
            f.name: _plain(getattr(obj, f.name), _at(where, f.name))
            for f in dataclasses.fields(obj)
        }
    if isinstance(obj, Mapping):
        return {str(k): _plain(v, _at(where, k)) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist(), where)
    if isinstance(obj, np.generic):
        return _plain(obj.item(), where)
    if isinstance(obj, list | tuple):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if obj is None or isinstance(obj, str | bool | int | float):
        return obj
    raise TypeError(
        f"{where or 'value'}: a {type(obj).__name__} cannot go into metrics.json; give numbers, "
        "strings, lists, mappings or Metric objects"
    )


def _at(where: str, key: Any) -> str:
    return f"{where}.{key}" if where else str(key)


# ---------------------------------------------------------------------------------------------
# formatting


def _number(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "–"
    if isinstance(v, list):
        return "[" + ", ".join(_number(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return ", ".join(f"{k} = {_number(x)}" for k, x in v.items())
    return str(v)


def _metric_cells(value: Any) -> tuple[str, str, str]:
    """(value, error, details) strings of a plain metric value."""
    if isinstance(value, Mapping) and "value" in value:
        details = {k: v for k, v in value.items() if k not in ("value", "error")}
        error = value.get("error")
        return _number(value["value"]), _number(error), _number(details) if details else ""
    return _number(value), "", ""


def _table_cells(table: ReportTable) -> tuple[list[str], list[list[str]]]:
    columns = [str(c) for c in table.columns]
    headers = [str(h) for h in (table.headers if table.headers is not None else columns)]
    if len(headers) != len(columns):
        raise ValueError(f"table {table.name!r}: {len(headers)} headers for {len(columns)} columns")
    rows = []
    for k, row in enumerate(table.rows):
        if isinstance(row, Mapping):
            cells = [_number(_plain(row.get(c))) for c in columns]
        else:
            values = list(row)
            if len(values) != len(columns):
                raise ValueError(
                    f"table {table.name!r}, row {k}: {len(values)} values for "
                    f"{len(columns)} columns"
                )
            cells = [_number(_plain(v)) for v in values]
        rows.append(cells)
    return headers, rows


def _slug(name: str) -> str:
    slug = re.sub(r"[^A-Za-z0-9_-]", "_", str(name)).strip("_")
    if not slug:
        raise ValueError(f"figure name {name!r} has no letters or digits: give it a name")
    return slug


def _md_cell(text: str) -> str:
    return str(text).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def _md_table(headers: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(_md_cell(h) for h in headers) + " |"]
    lines.append("|" + "|".join("---" for _ in headers) + "|")
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
    return lines


def _esc(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _html_table(headers: list[str], rows: list[list[str]], css: str = "") -> str:
    cls = f' class="{css}"' if css else ""
    head = "".join(f"<th>{_esc(h)}</th>" for h in headers)
    body = "\n".join("<tr>" + "".join(f"<td>{_esc(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table{cls}>\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody>\n</table>"


_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1100px; padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; border-bottom: 2px solid #ccc; padding-bottom: .2em; }
h2 { font-size: 1.25em; margin-top: 1.8em; }
table { border-collapse: collapse; margin: .6em 0; font-size: .9em; }
th, td { border: 1px solid #ccc; padding: .25em .6em; text-align: right; }
th { background: #f0f0f0; }
td:first-child, th:first-child { text-align: left; }
table.info td { text-align: left; font-family: monospace; }
.notes { background: #fff6d5; border: 1px solid #e0c060; padding: .5em 1em; }
.caption, figcaption { color: #555; font-size: .9em; }
figure { margin: 1.2em 0; }
img { max-width: 100%; height: auto; border: 1px solid #eee; }
footer { margin-top: 3em; color: #888; font-size: .8em; }
"""


# ---------------------------------------------------------------------------------------------


def _check_metrics(metrics: Mapping[str, Any]) -> None:
    if not isinstance(metrics, Mapping):
        raise ValueError(f"metrics must be a mapping of metric names, got {type(metrics).__name__}")
    missing = [key for key in REQUIRED_METRICS if key not in metrics]
    if missing:
        raise ValueError(
            f"the report metrics lack the required key(s) {', '.join(missing)}; every report "
            f"needs {', '.join(REQUIRED_METRICS)}: give each (a Metric, a {{'value', 'error'}} "
            "mapping, a number, or None for one that was not measured), with error_vs_runtime "
            "a mapping of table names to lists of rows"
        )
    evr = metrics["error_vs_runtime"]
    if not isinstance(evr, Mapping) or not evr:
        raise ValueError(
            "metrics['error_vs_runtime'] must map each table name (e.g. 'engine_sweep', "
            "'md_length') to its rows"
        )
    for name, rows in evr.items():
        if isinstance(rows, str | bytes | Mapping) or not isinstance(rows, Sequence):
            raise ValueError(
                f"metrics['error_vs_runtime'][{name!r}] must be a list of rows, got "
                f"{type(rows).__name__}"
            )


def write_report(
    folder: str | os.PathLike[str],
    title: str,
    metrics: Mapping[str, Any],
    tables: Sequence[ReportTable] = (),
    figures: Sequence[ReportFigure] = (),
    notes: Sequence[str] = (),
    run_info: Mapping[str, Any] | None = None,
) -> ReportFiles:
    """Write ``report.html``, ``report.md``, the figure PNGs and ``metrics.json`` into
    ``folder`` (created if missing); return their paths.

    Parameters
    ----------
    folder : output folder.
    title : report title.
    metrics : metric name → value; must contain :data:`REQUIRED_METRICS` (units
        :data:`METRIC_UNITS`), ``error_vs_runtime`` mapping table names to their rows.
    tables : :class:`ReportTable`, shown in order (e.g. the engine sweep and the MD-length
        tables behind ``error_vs_runtime``).
    figures : :class:`ReportFigure` with PNG bytes, shown in order.
    notes : warnings and remarks (e.g. poor time-scale separation), shown at the top.
    run_info : provenance and settings (version, seeds, inputs, timings), shown at the end.

    Raises
    ------
    ValueError
        If a required metric is missing (the message names every missing key), if
        ``error_vs_runtime`` is not a mapping of row lists, if two figures or tables share a
        name, or if a figure is not PNG data. Nothing is written then.
    """
    _check_metrics(metrics)
    folder = Path(folder)
    plain_metrics = finite_or_none(_plain(metrics, "metrics"))
    info = finite_or_none(_plain(dict(run_info or {}), "run_info"))
    notes = [str(n) for n in notes]
    tables = list(tables)
    figures = list(figures)

    table_names = [t.name for t in tables]
    if len(set(table_names)) != len(table_names):
        raise ValueError(f"table names repeat: {table_names}")
    rendered_tables = [(t, *_table_cells(t)) for t in tables]
    plain_tables = {
        t.name: {
            "columns": [str(c) for c in t.columns],
            "rows": finite_or_none(_plain(list(t.rows), f"tables.{t.name}")),
            "caption": t.caption,
        }
        for t in tables
    }
    slugs = [_slug(f.name) for f in figures]
    if len(set(slugs)) != len(slugs):
        raise ValueError(f"figure names repeat (as file names): {slugs}")
    for f in figures:
        if not isinstance(f.png_bytes, bytes | bytearray) or not bytes(f.png_bytes).startswith(
            _PNG_SIGNATURE
        ):
            raise ValueError(f"figure {f.name!r}: png_bytes is not PNG data")
    if any(s in ("report", "metrics") for s in slugs):
        raise ValueError("figure names 'report' and 'metrics' are reserved")

    metric_rows = []
    for key, value in plain_metrics.items():
        if key == "error_vs_runtime":
            continue
        shown, error, details = _metric_cells(value)
        unit = METRIC_UNITS.get(key, "")
        description = METRIC_DESCRIPTIONS.get(key, "")
        metric_rows.append([key, shown, error, unit or "–", description, details])
    metric_headers = ["metric", "value", "± error", "unit", "definition", "details"]
    info_rows = [
        [str(k), v if isinstance(v, str) else json.dumps(v, ensure_ascii=False)]
        for k, v in info.items()
    ]

    folder.mkdir(parents=True, exist_ok=True)
    figure_paths = []
    for f, slug in zip(figures, slugs, strict=True):
        path = folder / f"{slug}.png"
        with atomic_output(path) as tmp:
            tmp.write_bytes(bytes(f.png_bytes))
        figure_paths.append(path)

    # ---- markdown
    md = [f"# {title}", ""]
    if notes:
        md += ["## Warnings and notes", ""]
        md += [f"- **{_md_cell(n)}**" for n in notes]
        md.append("")
    md += ["## Metrics", ""]
    md += _md_table(metric_headers, metric_rows)
    md.append("")
    for table, headers, rows in rendered_tables:
        md += [f"## {table.name}", ""]
        md += _md_table(headers, rows)
        if table.caption:
            md += ["", f"*{_md_cell(table.caption)}*"]
        md.append("")
    if figures:
        md += ["## Figures", ""]
        for f, slug in zip(figures, slugs, strict=True):
            md += [f"### {f.name}", "", f"![{_md_cell(f.caption or f.name)}]({slug}.png)", ""]
            if f.caption:
                md += [f"*{_md_cell(f.caption)}*", ""]
    if info_rows:
        md += ["## Run information", ""]
        md += _md_table(["key", "value"], info_rows)
        md.append("")
    md += [f"Generated by mzdpd {__version__}. Metrics in `metrics.json`.", ""]
    markdown_path = atomic_write_text(folder / "report.md", "\n".join(md))

    # ---- html
    body = [f"<h1>{_esc(title)}</h1>"]
    if notes:
        items = "\n".join(f"<li>{_esc(n)}</li>" for n in notes)
        body.append(
            f'<section class="notes"><h2>Warnings and notes</h2>\n<ul>\n{items}\n</ul></section>'
        )
    body.append("<h2>Metrics</h2>")
    body.append(_html_table(metric_headers, metric_rows))
    for table, headers, rows in rendered_tables:
        body.append(f"<h2>{_esc(table.name)}</h2>")
        body.append(_html_table(headers, rows))
        if table.caption:
            body.append(f'<p class="caption">{_esc(table.caption)}</p>')
    if figures:
        body.append("<h2>Figures</h2>")
        for f, slug in zip(figures, slugs, strict=True):
            data = base64.b64encode(bytes(f.png_bytes)).decode("ascii")
            caption = f"<figcaption>{_esc(f.caption)}</figcaption>" if f.caption else ""
            body.append(
                f'<figure id="{_esc(slug)}"><img alt="{_esc(f.name)}" '
                f'src="data:image/png;base64,{data}">{caption}</figure>'
            )
    if info_rows:
        body.append("<h2>Run information</h2>")
        body.append(_html_table(["key", "value"], info_rows, css="info"))
    body.append(f"<footer>Generated by mzdpd {_esc(__version__)}.</footer>")
    page = (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{_esc(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )
    html_path = atomic_write_text(folder / "report.html", page)

    # ---- metrics.json, last
    units = {k: METRIC_UNITS[k] for k in plain_metrics if k in METRIC_UNITS}
    summary = {
        "title": str(title),
        "mzdpd_version": __version__,
        "metrics": plain_metrics,
        "units": units,
        "notes": notes,
        "tables": plain_tables,
        "figures": {
            f.name: {"file": f"{slug}.png", "caption": f.caption}
            for f, slug in zip(figures, slugs, strict=True)
        },
        "run_info": info,
    }
    metrics_path = atomic_write_json(folder / "metrics.json", summary)
    return ReportFiles(
        html=html_path,
        markdown=markdown_path,
        metrics=metrics_path,
        figures=tuple(figure_paths),
    )
