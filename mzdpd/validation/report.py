"""The validation report (docs/design.md §7): ``report.html``, ``report.md`` and ``metrics.json``.

:func:`write_report` takes the metrics, tables, figures (PNG bytes, e.g. from
:mod:`mzdpd.validation.figures`), notes and run information and writes, into one folder:

* ``report.html`` — self-contained: inline CSS, figures embedded as base64 ``data:`` URIs, no
  scripts and no external resources, so it opens from disk without a server;
* ``report.md`` — the same content in Markdown, tables as Markdown tables, each figure written
  as ``<name>.png`` next to it and linked;
* ``metrics.json`` — the metrics, units, the verdict, tables, notes and run info, NaN and
  infinities as ``null`` (:func:`~mzdpd.io.atomic.finite_or_none`), written last.

The page reads top down: **the verdict first** (what was coarse-grained and into what, which
model, and one row per headline quantity — g(r), D, VACF, pressure, speed-up — with its MD and
CG value, error ± uncertainty, the MD noise floor and pass / warn / fail against the tolerances,
:mod:`mzdpd.validation.verdict`), the notes and warnings under it; then the tables (variants,
sweeps), the figures, every other metric as a flat table, and the run information (stage | wall
s | CPU s). Nothing is printed as a raw dict or list: nested mappings become dotted keys, lists
of numbers comma-separated values, lists of rows tables.

Every file is written under a temporary name and renamed when complete
(:mod:`mzdpd.io.atomic`), so a failed report never leaves a half-written file.

The metrics must hold the keys of :data:`REQUIRED_METRICS` (None for one not measured); a
metric is a :class:`~mzdpd.validation.metrics.Metric` (or any object with ``as_dict()``), a
mapping with ``value`` and ``error``, a number, a string, or a mapping of such; the errors of
plain-number metrics may be given in ``metrics["uncertainties"]`` (metric name → standard
error); ``error_vs_runtime`` maps each table name (e.g. ``"engine"``, ``"estimators"``) to its
rows. Keys the report does not know are shown in the metrics table; absent optional keys are
left out.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd import __version__
from mzdpd.io.atomic import atomic_output, atomic_write_json, atomic_write_text, finite_or_none
from mzdpd.validation.verdict import fmt, headline, merge_tolerances, pm, value_error

__all__ = [
    "METRIC_DESCRIPTIONS",
    "METRIC_UNITS",
    "REQUIRED_METRICS",
    "ReportFigure",
    "ReportFiles",
    "ReportTable",
    "RunQuantity",
    "rows_table",
    "write_report",
    "write_run_report",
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

#: Units of the metrics ("" dimensionless).
METRIC_UNITS = {
    "rdf_error": "",
    "rdf_noise_floor": "",
    "pressure_md": "kJ mol-1 nm-3",
    "pressure_cg": "kJ mol-1 nm-3",
    "pressure_cg_conservative": "kJ mol-1 nm-3",
    "pressure_rel_error": "",
    "compressibility_md": "nm3 mol kJ-1",
    "compressibility_cg": "nm3 mol kJ-1",
    "compressibility_rel_error": "",
    "diffusion_md": "nm2 ps-1",
    "diffusion_cg": "nm2 ps-1",
    "diffusion_rel_error": "",
    "vacf_error": "",
    "vacf_noise_floor": "",
    "vacf_t_max_ps": "ps",
    "vacf_decay_time_md": "ps",
    "vacf_decay_time_cg": "ps",
    "speedup": "",
    "timescale_separation": "",
    "kT": "kJ mol-1",
    "kT_md_measured": "kJ mol-1",
    "dt_cg": "ps",
    "dt_md": "ps",
    "recommended_dt": "ps",
}

#: One-line definitions shown next to the metrics.
METRIC_DESCRIPTIONS = {
    "rdf_error": "∫|g_CG − g_MD| dr / ∫ g_MD dr over [0, r_c]",
    "rdf_noise_floor": "RDF error expected from the curves' noise alone",
    "pressure_md": "virial pressure of the MD reference",
    "pressure_cg": "virial pressure of the CG model (all pair forces)",
    "pressure_cg_conservative": "virial pressure of the CG model, conservative forces only",
    "pressure_rel_error": "|P_CG / P_MD − 1|",
    "compressibility_md": "isothermal compressibility κ_T = S(q→0)/(ρ k_BT) of the MD beads",
    "compressibility_cg": "isothermal compressibility κ_T = S(q→0)/(ρ k_BT) of the CG model",
    "compressibility_rel_error": "|κ_CG / κ_MD − 1|",
    "diffusion_md": "self-diffusion coefficient, MD (mapped beads)",
    "diffusion_cg": "self-diffusion coefficient, CG model",
    "diffusion_rel_error": "|D_CG / D_MD − 1|",
    "diffusion_md_error_method": "error of D_MD: the larger of time blocks and particle subsets",
    "diffusion_cg_error_method": "error of D_CG: the larger of time blocks and particle subsets",
    "vacf_error": "∫|Ĉ_CG − Ĉ_MD| dt / ∫|Ĉ_MD| dt over the first correlation times",
    "vacf_noise_floor": "VACF error expected from the MD VACF's noise alone",
    "vacf_decay_time_md": "first lag where Ĉ_MD < 1/e",
    "vacf_decay_time_cg": "first lag where Ĉ_CG < 1/e",
    "speedup": "(MD CPU s per ps) / (CG CPU s per ps)",
    "timescale_separation": "force correlation time / momentum relaxation time",
    "kT": "k_BT of the validation",
}

#: Keys shown in their own sections, not in the flat metrics table.
_SECTION_KEYS = {
    "error_vs_runtime",
    "variants",
    "uncertainties",
    "coarse_graining",
    "memory",
    "speedup_parts",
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


def rows_table(
    name: str,
    rows: Iterable[Mapping[str, Any]],
    columns: Sequence[tuple[str, str]],
    caption: str = "",
) -> ReportTable:
    """A :class:`ReportTable` of dict rows, one column per ``(key, header)`` that any row has;
    a value with a standard error in ``row[key + "_err"]`` is shown as ``value ± error``."""
    rows = [dict(r) for r in rows]
    present = [(k, h) for k, h in columns if any(r.get(k) is not None for r in rows)]
    cells = []
    for r in rows:
        line = []
        for key, _ in present:
            v, e = r.get(key), r.get(f"{key}_err")
            if isinstance(v, int | float) and not isinstance(v, bool | int):
                line.append(pm(float(v), float(e)) if isinstance(e, int | float) else fmt(v))
            else:
                line.append(_number(_plain(v)))
        cells.append(line)
    return ReportTable(
        name, [k for k, _ in present], cells, caption, headers=[h for _, h in present]
    )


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
    """A cell: numbers in 4 significant figures, lists comma-separated, mappings as
    ``key = value`` pairs; never a Python repr."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "–"
    if isinstance(v, list | tuple):
        return ", ".join(_number(x) for x in v)
    if isinstance(v, Mapping):
        return "; ".join(f"{k} = {_number(x)}" for k, x in v.items())
    return str(v)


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
    return str(text).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " — ")


def _md_table(headers: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(_md_cell(h) for h in headers) + " |"]
    lines.append("|" + "|".join("---" for _ in headers) + "|")
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
    return lines


def _esc(text: Any) -> str:
    return html.escape(str(text), quote=True)


_STATUS_CLASS = {"pass": "pass", "warn": "warn", "fail": "fail", "n/a": "na"}


def _html_cell(text: str) -> str:
    cls = _STATUS_CLASS.get(text)
    if cls is not None:
        return f'<td class="status {cls}">{_esc(text)}</td>'
    # a second line (after a newline) is a smaller sub-line, e.g. a quantity's error measure
    first, _, rest = str(text).partition("\n")
    sub = f'<br><span class="sub">{_esc(rest)}</span>' if rest else ""
    css = "" if _NUMERIC.match(first) else ' class="text"'
    return f"<td{css}>{_esc(first)}{sub}</td>"


#: A cell that starts like a number (or is empty, "–") is right-aligned; text is left-aligned.
_NUMERIC = re.compile(r"^\s*([−+-]?[\d.]|–|$)")


def _html_table(headers: list[str], rows: list[list[str]], css: str = "") -> str:
    if len(headers) >= 10:  # many columns: a smaller font, and a scroll bar before overflow
        css = f"{css} wide".strip()
    cls = f' class="{css}"' if css else ""
    head = "".join(f"<th>{_esc(h)}</th>" for h in headers)
    body = "\n".join("<tr>" + "".join(_html_cell(c) for c in row) + "</tr>" for row in rows)
    return (
        f'<div class="scroll"><table{cls}>\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n'
        "</tbody>\n</table></div>"
    )


_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1100px; padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; border-bottom: 2px solid #ccc; padding-bottom: .2em; }
h2 { font-size: 1.25em; margin-top: 1.8em; }
h3 { font-size: 1.05em; margin: 1em 0 .3em; }
table { border-collapse: collapse; margin: .6em 0; font-size: .9em; }
th, td { border: 1px solid #ccc; padding: .25em .6em; text-align: right; }
th { background: #f0f0f0; text-align: left; vertical-align: bottom; }
td:first-child, th:first-child { text-align: left; }
table.info td { text-align: left; }
td { white-space: nowrap; }
table.headline { width: 100%; }
table.headline td:last-child, table.headline th:last-child { text-align: left; }
table.headline td:last-child { color: #555; font-size: .85em; white-space: normal;
  width: 20%; }
td.text { text-align: left; }
div.scroll { overflow-x: auto; }
table.wide { font-size: .8em; }
table.metrics td:last-child, table.info td { white-space: normal; }
span.sub { font-size: .8em; color: #555; white-space: nowrap; }
table.metrics td:last-child { text-align: left; }
td.status { font-weight: bold; text-align: center; }
td.pass { background: #d9f2d9; color: #175e17; }
td.warn { background: #fff0c2; color: #7a5a00; }
td.fail { background: #f8d4d4; color: #8a1c1c; }
td.na { color: #888; }
section.verdict { border: 2px solid #bbb; border-radius: 6px; padding: .2em 1.2em .8em; }
section.verdict h2 { margin-top: .6em; }
p.summary { font-size: 1.1em; }
.notes { background: #fff6d5; border: 1px solid #e0c060; padding: .3em 1em; }
.notes h3 { margin-top: .4em; }
.caption, figcaption { color: #555; font-size: .9em; }
figure { margin: 1.2em 0; }
img { max-width: 100%; height: auto; border: 1px solid #eee; }
footer { margin-top: 3em; color: #888; font-size: .8em; }
"""


# ---------------------------------------------------------------------------------------------
# content blocks, rendered to both HTML and Markdown


@dataclass(frozen=True)
class _Block:
    kind: str  # h2 | h3 | p | caption | table | notes | figure | section_start | section_end
    text: str = ""
    headers: tuple[str, ...] = ()
    rows: tuple[tuple[str, ...], ...] = ()
    css: str = ""
    items: tuple[str, ...] = ()
    figure: ReportFigure | None = None
    slug: str = ""


def _table_block(headers: Sequence[str], rows: Iterable[Sequence[str]], css: str = "") -> _Block:
    return _Block(
        "table",
        headers=tuple(str(h) for h in headers),
        rows=tuple(tuple(str(c) for c in r) for r in rows),
        css=css,
    )


def _render_html(title: str, blocks: Sequence[_Block]) -> str:
    body = [f"<h1>{_esc(title)}</h1>"]
    for b in blocks:
        if b.kind in ("h2", "h3"):
            body.append(f"<{b.kind}>{_esc(b.text)}</{b.kind}>")
        elif b.kind == "p":
            body.append(f"<p>{_esc(b.text)}</p>")
        elif b.kind == "summary":
            body.append(f'<p class="summary"><strong>{_esc(b.text)}</strong></p>')
        elif b.kind == "caption":
            body.append(f'<p class="caption">{_esc(b.text)}</p>')
        elif b.kind == "table":
            body.append(_html_table(list(b.headers), [list(r) for r in b.rows], b.css))
        elif b.kind == "notes":
            items = "\n".join(f"<li>{_esc(n)}</li>" for n in b.items)
            body.append(f'<div class="notes"><h3>{_esc(b.text)}</h3>\n<ul>\n{items}\n</ul></div>')
        elif b.kind == "figure":
            f = b.figure
            data = base64.b64encode(bytes(f.png_bytes)).decode("ascii")
            caption = f"<figcaption>{_esc(f.caption)}</figcaption>" if f.caption else ""
            body.append(
                f'<figure id="{_esc(b.slug)}"><img alt="{_esc(f.name)}" '
                f'src="data:image/png;base64,{data}">{caption}</figure>'
            )
        elif b.kind == "section_start":
            body.append(f'<section class="{_esc(b.css)}">')
        elif b.kind == "section_end":
            body.append("</section>")
    body.append(f"<footer>Generated by mzdpd {_esc(__version__)}.</footer>")
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{_esc(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )


def _render_markdown(title: str, blocks: Sequence[_Block]) -> str:
    md = [f"# {title}", ""]
    for b in blocks:
        if b.kind == "h2":
            md += [f"## {b.text}", ""]
        elif b.kind == "h3":
            md += [f"### {b.text}", ""]
        elif b.kind == "p":
            md += [_md_cell(b.text), ""]
        elif b.kind == "summary":
            md += [f"**{_md_cell(b.text)}**", ""]
        elif b.kind == "caption":
            md += [f"*{_md_cell(b.text)}*", ""]
        elif b.kind == "table":
            md += [*_md_table(list(b.headers), [list(r) for r in b.rows]), ""]
        elif b.kind == "notes":
            md += [f"**{_md_cell(b.text)}**", ""]
            md += [f"- {_md_cell(n)}" for n in b.items]
            md.append("")
        elif b.kind == "figure":
            f = b.figure
            md += [f"### {f.name}", "", f"![{_md_cell(f.caption or f.name)}]({b.slug}.png)", ""]
            if f.caption:
                md += [f"*{_md_cell(f.caption)}*", ""]
    md += [f"Generated by mzdpd {__version__}. Metrics in `metrics.json`.", ""]
    return "\n".join(md)


# ---------------------------------------------------------------------------------------------
# the verdict


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _scalar(metrics: Mapping[str, Any], key: str) -> Any:
    v = metrics.get(key)
    if isinstance(v, Mapping):
        return v.get("value", v.get("route"))
    return v


def _what_sentence(cg: Mapping[str, Any]) -> str:
    parts = []
    atoms, beads = cg.get("n_atoms"), cg.get("n_beads")
    if atoms or beads:
        parts.append(f"{fmt(atoms)} atoms → {fmt(beads)} beads")
    types, masses = cg.get("bead_types") or [], cg.get("bead_masses_amu") or []
    if types:
        described = [
            f"{t} ({m:.4g} amu)" if _finite(m) else str(t)
            for t, m in zip(types, list(masses) + [None] * len(types), strict=False)
        ]
        parts.append("bead type" + ("s " if len(types) > 1 else " ") + ", ".join(described))
    if cg.get("mapping"):
        parts.append(f'mapping "{cg["mapping"]}" (centre of mass)')
    box = cg.get("box_nm") or []
    if box:
        parts.append("box " + " × ".join(f"{x:.3g}" for x in box) + " nm")
    md = []
    if _finite(cg.get("md_ps")):
        md.append(f"{cg['md_ps']:.4g} ps of MD")
    if _finite(cg.get("dt_md_ps")):
        md.append(f"Δt_MD = {cg['dt_md_ps']:g} ps")
    if _finite(cg.get("cg_sample_dt_ps")):
        md.append(f"mapped every {cg['cg_sample_dt_ps']:g} ps")
    if _finite(cg.get("temperature_md_K")):
        md.append(f"T_MD = {cg['temperature_md_K']:.4g} K")
    if md:
        parts.append(", ".join(md))
    return "Coarse-grained: " + "; ".join(parts) + "." if parts else ""


def _dt_text(value: Any) -> str:
    """A time step: a number (ps) or a mapping with ``value`` or ``dt`` (None: no step met
    the rule of ``metrics.recommended_dt``)."""
    if isinstance(value, Mapping):
        v = value.get("value", value.get("dt"))
        if v is None:
            return "none (no swept Δt meets the rule)"
        return f"{fmt(v)} ps"
    return f"{fmt(value)} ps" if _finite(value) else str(value)


def _first(metrics: Mapping[str, Any], key: str, fallback: Any) -> Any:
    v = metrics.get(key)
    return fallback if v is None else v


def _model_sentence(metrics: Mapping[str, Any], cg: Mapping[str, Any]) -> str:
    parts = []
    route = _scalar(metrics, "model_potential") or cg.get("potential")
    if route:
        text = f"potential {route}"
        mp = metrics.get("model_potential")
        if isinstance(mp, Mapping) and mp.get("chosen_by") == "best":
            text += ' (chosen by "best": lowest RDF error of the candidates)'
        if _finite(cg.get("cutoff_nm")):
            text += f", r_c = {cg['cutoff_nm']:g} nm"
        parts.append(text)
    memory = metrics.get("memory")
    friction = cg.get("friction")
    if isinstance(memory, Mapping) and memory:
        taus = memory.get("relaxation_times_ps") or []
        parts.append(
            f"friction with memory: {fmt(memory.get('n_modes'))} mode(s)"
            + (", τ = " + ", ".join(f"{t:.3g}" for t in taus if _finite(t)) + " ps" if taus else "")
        )
    elif friction:
        names = {"green_kubo": "Green–Kubo pair friction (Markovian DPD)", "none": "no friction"}
        parts.append("friction " + names.get(str(friction), str(friction)))
    dt_cg = _first(metrics, "dt_cg", cg.get("dt_cg_ps"))
    if dt_cg is not None:
        text = f"Δt_CG = {_dt_text(dt_cg)}"
        if cg.get("integrator"):
            text += f" ({cg['integrator']})"
        parts.append(text)
    dt_md = _first(metrics, "dt_md", cg.get("dt_md_ps"))
    if dt_md is not None:
        parts.append(f"Δt_MD = {_dt_text(dt_md)}")
    if metrics.get("recommended_dt") is not None:
        parts.append(f"recommended Δt_CG = {_dt_text(metrics['recommended_dt'])}")
    route_p = _scalar(metrics, "pressure_route")
    if route_p:
        parts.append(f"pressure route {route_p}")
    if _finite(cg.get("cg_ps")):
        parts.append(f"CG run {cg['cg_ps']:.4g} ps")
    kt = _scalar(metrics, "kT")
    if _finite(kt):
        nominal = _scalar(metrics, "kT_nominal")
        if _finite(nominal) and abs(nominal - kt) > 1e-12 * abs(nominal):
            parts.append(f"k_BT = {kt:.5g} kJ/mol (the MD's measured; nominal {nominal:.5g})")
        else:
            parts.append(f"k_BT = {kt:.4g} kJ/mol")
    return "Model: " + "; ".join(parts) + "." if parts else ""


_RULE = (
    "pass: error ≤ tolerance; warn: error ≤ {warn_factor:g} × tolerance, or within "
    "{n_sigma:g} σ of it (this run cannot tell); fail: otherwise. The MD noise floor is the "
    "error a perfect model would show from the MD reference's own noise; where it reaches the "
    "tolerance, the MD is too short to test that quantity. κ_T warns instead of failing (no "
    "pressure route fits it). Tolerances: [validate.tolerances]."
)


def _verdict_blocks(
    metrics: Mapping[str, Any], tol: Mapping[str, float], notes: Sequence[str]
) -> tuple[list[_Block], list[dict[str, Any]]]:
    rows = headline(metrics, tol)
    counts = {s: sum(r.status == s for r in rows) for s in ("pass", "warn", "fail", "n/a")}
    summary = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
    blocks = [
        _Block("section_start", css="verdict"),
        _Block("h2", "Verdict"),
        _Block("summary", summary),
    ]
    cg = metrics.get("coarse_graining")
    cg = cg if isinstance(cg, Mapping) else {}
    for sentence in (_what_sentence(cg), _model_sentence(metrics, cg)):
        if sentence:
            blocks.append(_Block("p", sentence))
    table = []
    for r in rows:
        table.append(
            [
                f"{r.quantity} ({r.unit})\n{r.metric}" if r.unit else f"{r.quantity}\n{r.metric}",
                r.md,
                r.cg,
                pm(r.error, r.error_sigma),
                fmt(r.noise_floor, 3),
                r.tolerance,
                r.status,
                r.comment,
            ]
        )
    blocks.append(
        _table_block(
            [
                "quantity, error measure",
                "MD",
                "CG",
                "error ± σ",
                "MD noise floor",
                "tolerance",
                "verdict",
                "comment",
            ],
            table,
            css="headline",
        )
    )
    blocks.append(_Block("caption", _RULE.format(**tol)))
    parts = metrics.get("speedup_parts")
    if isinstance(parts, Mapping) and parts.get("definition"):
        blocks.append(_Block("caption", f"Speed-up: {parts['definition']}"))
    recommended = metrics.get("recommended_dt")
    if isinstance(recommended, Mapping) and (recommended.get("rule") or recommended.get("reason")):
        text = "Recommended Δt_CG: " + _dt_text(recommended)
        if recommended.get("reason"):
            text += f" — {recommended['reason']}"
        if recommended.get("rule"):
            text += f". Rule: {recommended['rule']}."
        blocks.append(_Block("caption", text))
    if notes:
        blocks.append(_Block("notes", "Notes and warnings", items=tuple(notes)))
    blocks.append(_Block("section_end"))
    return blocks, [r.as_dict() for r in rows]


# ---------------------------------------------------------------------------------------------
# the other sections


def _flatten(prefix: str, value: Any, out: list[tuple[str, Any]], tables: list) -> None:
    """Scalars and lists of scalars as (dotted key, value); lists of mappings as tables."""
    if isinstance(value, Mapping):
        if "value" in value and not isinstance(value.get("value"), Mapping | list):
            out.append((prefix, value))
            for k, v in value.items():
                if k not in ("value", "error"):
                    _flatten(f"{prefix}.{k}", v, out, tables)
            return
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out, tables)
    elif isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
        tables.append((prefix, value))
    else:
        out.append((prefix, value))


def _dict_rows_block(rows: Sequence[Mapping[str, Any]]) -> _Block:
    columns: list[str] = []
    for r in rows:
        columns += [k for k in r if k not in columns and not k.endswith("_err")]
    cells = []
    for r in rows:
        line = []
        for c in columns:
            v, e = r.get(c), r.get(f"{c}_err")
            line.append(pm(v, e) if _finite(v) and _finite(e) else _number(v))
        cells.append(line)
    return _table_block(columns, cells)


def _metrics_blocks(metrics: Mapping[str, Any]) -> list[_Block]:
    flat: list[tuple[str, Any]] = []
    tables: list[tuple[str, list]] = []
    for key, value in metrics.items():
        if key in _SECTION_KEYS:
            continue
        _flatten(key, value, flat, tables)
    rows = []
    for key, value in flat:
        if isinstance(value, Mapping):
            v, e = value_error({key: value}, key)
            shown = _number(value.get("value")) if not _finite(v) else fmt(v)
        else:
            v, e = value_error(metrics, key) if key in metrics else (math.nan, math.nan)
            shown = _number(value)
        rows.append(
            [
                key,
                shown,
                f"{e:.2g}" if _finite(e) else "",
                METRIC_UNITS.get(key, "") or "–",
                METRIC_DESCRIPTIONS.get(key, ""),
            ]
        )
    blocks = [
        _Block("h2", "All metrics"),
        _table_block(["metric", "value", "± error", "unit", "definition"], rows, "metrics"),
    ]
    for name, table_rows in tables:
        blocks += [_Block("h3", name), _dict_rows_block(table_rows)]
    return blocks


_MEMORY_LABELS = {
    "rdf_error": "RDF error",
    "diffusion_cg": "D_CG (nm²/ps)",
    "diffusion_rel_error": "|D_CG/D_MD − 1|",
    "vacf_error": "VACF error",
    "pressure_cg": "P_CG (kJ mol⁻¹ nm⁻³)",
    "pressure_cg_conservative": "P_CG conservative (kJ mol⁻¹ nm⁻³)",
    "pressure_rel_error": "|P_CG/P_MD − 1|",
}


def _memory_blocks(memory: Any) -> list[_Block]:
    if not isinstance(memory, Mapping) or not memory:
        return []
    blocks = [_Block("h2", "Memory model against its Markovian limit")]
    taus = memory.get("relaxation_times_ps") or []
    reconstruction = memory.get("origin") == "reconstruction"
    blocks.append(
        _Block(
            "p",
            f"{fmt(memory.get('n_modes'))} memory mode(s)"
            + (f", relaxation times {_number(taus)} ps" if taus else "")
            + (
                "; the amplitudes are a reconstruction (iterative correction against the MD's "
                "VACF), not the first-principles kernel: a fit to the MD's dynamics."
                if reconstruction
                else "; first-principles kernel (the MD's pair force correlations)."
            ),
        )
    )
    sides = [s for s in ("markovian", "memory") if isinstance(memory.get(s), Mapping)]
    if sides:
        keys: list[str] = []
        for s in sides:
            keys += [k for k in memory[s] if k not in keys and not k.endswith("_err")]
        rows = []
        for k in keys:
            line = [_MEMORY_LABELS.get(k, k)]
            for s in sides:
                entry = memory[s]
                v, e = value_error(entry, k)
                line.append(pm(v, e) if _finite(v) else _number(entry.get(k)))
            rows.append(line)
        memory_label = "memory (reconstruction)" if reconstruction else "memory"
        headers = ["quantity"] + [
            "Markovian (Green–Kubo)" if s == "markovian" else memory_label for s in sides
        ]
        blocks.append(_table_block(headers, rows))
    blocks += _reconstruction_blocks(memory.get("reconstruction"))
    return blocks


def _reconstruction_blocks(record: Any) -> list[_Block]:
    """The history of the iterative memory reconstruction (the model stage's
    ``memory_correction`` summary): iteration 0 is the first-principles kernel."""
    if not isinstance(record, Mapping) or not isinstance(record.get("history"), list):
        return []
    blocks = [_Block("h3", "Memory reconstruction history")]
    blocks.append(
        _Block(
            "p",
            f"{record.get('method', 'IOMK')}. Status {record.get('status')}, iteration "
            f"{fmt(record.get('chosen_iteration'))} kept. Every row is a CG run of the same "
            "length, seed and start against the same MD; iteration 0 is the first-principles "
            "kernel, and the Markovian limit is measured alike.",
        )
    )

    def row(name: str, entry: Mapping[str, Any]) -> list[str]:
        d, d_err = entry.get("diffusion_rel_error"), entry.get("diffusion_rel_error_err")
        v, v_err = entry.get("vacf_error"), entry.get("vacf_error_err")
        return [
            name,
            pm(d, d_err) if _finite(d) and _finite(d_err) else _number(d),
            pm(v, v_err) if _finite(v) and _finite(v_err) else _number(v),
            _number(entry.get("friction_ratio")),
        ]

    rows = []
    if isinstance(record.get("baseline"), Mapping):
        rows.append(row("Markovian limit", record["baseline"]))
    for entry in record["history"]:
        if isinstance(entry, Mapping):
            i = entry.get("iteration")
            name = f"{fmt(i)} (first principles)" if i == 0 else fmt(i)
            if i == record.get("chosen_iteration"):
                name += " ← kept"
            rows.append(row(name, entry))
    headers = ["iteration", "D_CG/D_MD − 1", "VACF error", "Σ a τ / first principles"]
    blocks.append(_table_block(headers, rows))
    return blocks


def _speedup_blocks(parts: Any) -> list[_Block]:
    if not isinstance(parts, Mapping) or not parts:
        return []
    units = parts.get("units") if isinstance(parts.get("units"), Mapping) else {}
    flat: list[tuple[str, Any]] = []
    tables: list = []
    for k, v in parts.items():
        if k in ("units", "definition", "headline"):
            continue
        _flatten(k, v, flat, tables)
    # a long text (the projection's assumption) goes below the table: as a cell it widened the
    # table past the page, and the right-aligned numbers scrolled out of sight
    long = [(k, v) for k, v in flat if isinstance(v, str) and len(v) > 60]
    rows = [[k, _number(v), str(units.get(k, ""))] for k, v in flat if (k, v) not in long]
    blocks = [_Block("h2", "Speed-up, in its parts")]
    if parts.get("headline"):
        blocks.append(_Block("p", str(parts["headline"])))
    if parts.get("definition"):
        blocks.append(_Block("p", str(parts["definition"])))
    blocks.append(_table_block(["part", "value", "unit"], rows))
    blocks.extend(_Block("p", f"{k}: {v}") for k, v in long)
    return blocks


def _run_info_blocks(info: Mapping[str, Any]) -> list[_Block]:
    if not info:
        return []
    blocks = [_Block("h2", "Run information")]
    stages = info.get("stages")
    rest = {k: v for k, v in info.items() if k != "stages"}
    if isinstance(stages, Mapping) and stages:
        rows = []
        total_wall = total_cpu = 0.0
        for name, t in stages.items():
            t = t if isinstance(t, Mapping) else {}
            wall, cpu = t.get("wall_s"), t.get("cpu_s")
            total_wall += wall if _finite(wall) else 0.0
            total_cpu += cpu if _finite(cpu) else 0.0
            rows.append([name, fmt(wall, 3), fmt(cpu, 3)])
        rows.append(["total", fmt(total_wall, 3), fmt(total_cpu, 3)])
        blocks.append(_table_block(["stage", "wall s", "CPU s"], rows))
    elif stages is not None:
        rest["stages"] = stages
    flat: list[tuple[str, Any]] = []
    tables: list = []
    for k, v in rest.items():
        _flatten(k, v, flat, tables)
    if flat:
        blocks.append(_table_block(["key", "value"], [[k, _number(v)] for k, v in flat], "info"))
    for name, table_rows in tables:
        blocks += [_Block("h3", name), _dict_rows_block(table_rows)]
    return blocks


# ---------------------------------------------------------------------------------------------


def _remove_old_figures(folder: Path, keep: set[str]) -> None:
    """Delete the PNGs a previous report in ``folder`` listed in its ``metrics.json`` and this
    one does not write (e.g. after ``mzdpd report RUN`` with another set of figures); files the
    report did not write are never touched."""
    try:
        previous = json.loads((folder / "metrics.json").read_text())
        files = [v["file"] for v in previous.get("figures", {}).values()]
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return
    for name in files:
        path = folder / str(name)
        if str(name) not in keep and path.parent == folder and path.suffix == ".png":
            path.unlink(missing_ok=True)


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
    if not isinstance(evr, Mapping):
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


def _figure_slugs(figures: Sequence[ReportFigure]) -> list[str]:
    """The figures' file names (without .png), checked: unique, PNG data, not reserved."""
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
    return slugs


def _write_pages(
    folder: Path,
    title: str,
    blocks: Sequence[_Block],
    figures: Sequence[ReportFigure],
    slugs: Sequence[str],
) -> tuple[list[Path], Path, Path]:
    """Write the figure PNGs (removing those an earlier report listed and this one does not),
    ``report.md`` and ``report.html`` into ``folder``, each atomically; their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    _remove_old_figures(folder, {f"{slug}.png" for slug in slugs})
    figure_paths = []
    for f, slug in zip(figures, slugs, strict=True):
        path = folder / f"{slug}.png"
        with atomic_output(path) as tmp:
            tmp.write_bytes(bytes(f.png_bytes))
        figure_paths.append(path)
    markdown_path = atomic_write_text(folder / "report.md", _render_markdown(title, blocks))
    html_path = atomic_write_text(folder / "report.html", _render_html(title, blocks))
    return figure_paths, markdown_path, html_path


def write_report(
    folder: str | os.PathLike[str],
    title: str,
    metrics: Mapping[str, Any],
    tables: Sequence[ReportTable] = (),
    figures: Sequence[ReportFigure] = (),
    notes: Sequence[str] = (),
    run_info: Mapping[str, Any] | None = None,
    *,
    tolerances: Mapping[str, Any] | None = None,
) -> ReportFiles:
    """Write ``report.html``, ``report.md``, the figure PNGs and ``metrics.json`` into
    ``folder`` (created if missing); return their paths.

    Parameters
    ----------
    folder : output folder.
    title : report title.
    metrics : metric name → value; must contain :data:`REQUIRED_METRICS` (units
        :data:`METRIC_UNITS`), ``error_vs_runtime`` mapping table names to their rows. Read
        when present: ``uncertainties`` (name → standard error), ``coarse_graining`` (what was
        coarse-grained and the model's settings), ``rdf_peak_md``/``_cg``, ``rdf_noise_floor``,
        ``vacf_noise_floor``, ``vacf_decay_time_md``/``_cg``, ``diffusive_window``,
        ``pressure_cg_conservative``, ``pressure_route``, ``speedup_parts`` (with
        ``definition``), ``dt_cg``, ``dt_md``, ``recommended_dt``, ``memory``.
    tables : :class:`ReportTable`, shown in order after the verdict (e.g. the variants, the
        engine sweep and the MD-length tables behind ``error_vs_runtime``).
    figures : :class:`ReportFigure` with PNG bytes, shown in order.
    notes : warnings and remarks (e.g. poor time-scale separation), shown under the verdict.
    run_info : provenance and settings; ``stages`` (name → {wall_s, cpu_s}) is shown as a
        table of stage, wall time and CPU time.
    tolerances : the tolerances of the verdict (``[validate.tolerances]``; defaults
        :data:`~mzdpd.validation.verdict.DEFAULT_TOLERANCES`).

    Raises
    ------
    ValueError
        If a required metric is missing (the message names every missing key), if
        ``error_vs_runtime`` is not a mapping of row lists, if two figures or tables share a
        name, if a figure is not PNG data, or a tolerance is unknown. Nothing is written then.
    """
    _check_metrics(metrics)
    tol = merge_tolerances(tolerances)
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
    slugs = _figure_slugs(figures)

    # NaN, not None, for absent values in the verdict's arithmetic
    verdict_blocks, verdict = _verdict_blocks(_plain(metrics, "metrics"), tol, notes)
    blocks = list(verdict_blocks)
    blocks += _memory_blocks(plain_metrics.get("memory"))
    for table, headers, rows in rendered_tables:
        blocks += [_Block("h2", table.name), _table_block(headers, rows)]
        if table.caption:
            blocks.append(_Block("caption", table.caption))
    blocks += _speedup_blocks(plain_metrics.get("speedup_parts"))
    if figures:
        blocks.append(_Block("h2", "Figures"))
        blocks += [
            _Block("figure", figure=f, slug=slug) for f, slug in zip(figures, slugs, strict=True)
        ]
    blocks += _metrics_blocks(plain_metrics)
    blocks += _run_info_blocks(info)

    figure_paths, markdown_path, html_path = _write_pages(folder, title, blocks, figures, slugs)

    # ---- metrics.json, last
    units = {k: METRIC_UNITS[k] for k in plain_metrics if k in METRIC_UNITS}
    summary = {
        "title": str(title),
        "mzdpd_version": __version__,
        "metrics": plain_metrics,
        "units": units,
        "verdict": finite_or_none(verdict),
        "tolerances": tol,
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


# ---------------------------------------------------------------------------------------------
# the report of a run without validation (the md and dpd workflows)


@dataclass(frozen=True)
class RunQuantity:
    """One row of a run report's summary: a measured ``value`` with its standard ``error``
    (None when there is none) and ``unit``, an optional ``reference`` value it is compared
    with (e.g. the thermostat's k_BT) and ``how`` it was measured."""

    name: str
    value: float | int | str | None
    unit: str = ""
    error: float | None = None
    reference: float | None = None
    how: str = ""


def _quantity_cells(q: RunQuantity) -> list[str]:
    if isinstance(q.value, int | float) and not isinstance(q.value, bool):
        value = pm(float(q.value), float(q.error)) if _finite(q.error) else fmt(q.value)
    else:
        value = "–" if q.value is None else str(q.value)
    if q.reference is not None and _finite(q.reference) and _finite(q.value):
        ref = fmt(q.reference)
        if q.reference != 0.0:
            dev = float(q.value) / float(q.reference) - 1.0
            sig = ""
            if _finite(q.error) and q.error > 0.0:
                sig = f" ({abs(float(q.value) - float(q.reference)) / float(q.error):.1f} σ)"
            ref += f"; {dev:+.2%}{sig}"
    else:
        ref = "–"
    return [q.name, value, q.unit or "–", ref, q.how or "–"]


def write_run_report(
    folder: str | os.PathLike[str],
    title: str,
    summary: str,
    quantities: Sequence[RunQuantity],
    figures: Sequence[ReportFigure] = (),
    notes: Sequence[str] = (),
    run_info: Mapping[str, Any] | None = None,
) -> ReportFiles:
    """The report of a run that has no MD to validate against (the ``md`` and ``dpd``
    workflows): ``summary`` (one sentence: what ran), a table of the measured ``quantities``
    (value ± standard error, unit, the reference it is compared with and the relative and σ
    deviation, how it was measured), the ``notes``, the ``figures`` and the run information.
    Written as :func:`write_report` writes its files (``report.html``, ``report.md``, the
    PNGs, ``metrics.json`` last, each under a temporary name first); ``metrics.json`` holds
    ``"kind": "run"`` and the quantities.

    Raises
    ------
    ValueError
        If two figures share a file name, a figure is not PNG data or a name is reserved.
        Nothing is written then.
    """
    folder = Path(folder)
    figures = list(figures)
    slugs = _figure_slugs(figures)
    notes = [str(n) for n in notes]
    info = finite_or_none(_plain(dict(run_info or {}), "run_info"))

    blocks = [_Block("summary", summary), _Block("h2", "Summary")]
    blocks.append(
        _table_block(
            ["quantity", "value ± σ", "unit", "reference; deviation", "how"],
            [_quantity_cells(q) for q in quantities],
            "metrics",
        )
    )
    blocks.append(
        _Block(
            "caption",
            "σ is the standard error of the mean (block averages, see 'how'); the deviation "
            "from a reference is relative and in units of σ.",
        )
    )
    if notes:
        blocks.append(_Block("notes", "Notes and warnings", items=tuple(notes)))
    if figures:
        blocks.append(_Block("h2", "Figures"))
        blocks += [
            _Block("figure", figure=f, slug=slug) for f, slug in zip(figures, slugs, strict=True)
        ]
    blocks += _run_info_blocks(info)

    figure_paths, markdown_path, html_path = _write_pages(folder, title, blocks, figures, slugs)
    record = {
        "title": str(title),
        "kind": "run",
        "mzdpd_version": __version__,
        "summary": summary,
        "quantities": finite_or_none([dataclasses.asdict(q) for q in quantities]),
        "notes": notes,
        "figures": {
            f.name: {"file": f"{slug}.png", "caption": f.caption}
            for f, slug in zip(figures, slugs, strict=True)
        },
        "run_info": info,
    }
    metrics_path = atomic_write_json(folder / "metrics.json", record)
    return ReportFiles(
        html=html_path, markdown=markdown_path, metrics=metrics_path, figures=tuple(figure_paths)
    )
