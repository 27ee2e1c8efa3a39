"""Stage ``report``: ``report.html`` (self-contained), ``report.md`` and ``metrics.json`` from
the outputs of stage ``validate``; ``mzdpd report RUN`` writes them again."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mzdpd.estimators.friction.common import friction_dataset
from mzdpd.pipeline.runner import read_manifest
from mzdpd.pipeline.stages.validate import CURVES_FILE, VALIDATION_FILE

ENGINE_COLUMNS = (
    "integrator",
    "dt",
    "status",
    "wall_s",
    "kT_error",
    "rdf_error",
    "diffusion",
    "diffusion_rel_error",
)
ESTIMATOR_COLUMNS = (
    "md_fraction",
    "md_ps",
    "rdf_error",
    "rdf_s",
    "diffusion_rel_error",
    "diffusion_s",
    "friction_parallel_rel_error",
    "friction_s",
)
VARIANT_COLUMNS = (
    "potential",
    "friction",
    "friction_scale",
    "rdf_error",
    "diffusion",
    "diffusion_rel_error",
    "kT_error",
    "wall_s",
)

#: the side-by-side table of a model with memory (rows of the variants table)
MEMORY_COLUMNS = (
    "friction",
    "rdf_error",
    "diffusion",
    "diffusion_err",
    "diffusion_rel_error",
    "vacf_error",
    "pressure",
    "pressure_err",
)


def _rows(rows: list[dict[str, Any]], columns: tuple[str, ...]) -> list[list[Any]]:
    return [[row.get(c) for c in columns] for row in rows]


def _figures(curves: Path, metrics: dict[str, Any], cutoff: float):
    from mzdpd.validation.figures import (
        Curve,
        error_vs_runtime_figure,
        friction_figure,
        msd_vacf_figure,
        potentials_figure,
        rdf_figure,
        sweep_series,
    )
    from mzdpd.validation.report import ReportFigure

    out = []
    with h5py.File(curves, "r") as f:
        md, cg = f["md"], f["cg"]
        cg_curves = [Curve("CG (model)", cg["r"][()], cg["g"][()], cg["g_error"][()])]
        if "rdf" in f:
            for route in f["rdf"]:
                for variant in f["rdf"][route]:
                    g = f["rdf"][route][variant]
                    cg_curves.append(Curve(f"CG {route}, {variant}", g["r"][()], g["g"][()]))
        out.append(
            ReportFigure(
                "rdf",
                rdf_figure(
                    Curve("MD (mapped)", md["r"][()], md["g"][()], md["g_error"][()]),
                    cg_curves,
                    cutoff=cutoff,
                ),
                "g(r) of the bead centres: the MD target against the CG runs",
            )
        )
        if "potential" in f:
            pots, forces = [], []
            for route in f["potential"]:
                for pair in f["potential"][route]:
                    p = f["potential"][route][pair]
                    pots.append(Curve(f"{route} {pair}", p["r"][()], p["potential"][()]))
                    forces.append(Curve(f"{route} {pair}", p["r"][()], p["force"][()]))
            out.append(
                ReportFigure(
                    "potentials",
                    potentials_figure(pots, forces),
                    "Pair potentials and forces of each route",
                )
            )
        if "friction" in f:
            fr = f["friction"]
            fits = [
                Curve("fit friction_parallel", fr["fit_r"][()], fr["fit_parallel"][()]),
                Curve("fit friction_perpendicular", fr["fit_r"][()], fr["fit_perpendicular"][()]),
            ]
            out.append(
                ReportFigure(
                    "friction",
                    friction_figure(
                        fr["r"][()],
                        *(
                            friction_dataset(fr, name)
                            for name in (
                                "friction_parallel",
                                "friction_parallel_error",
                                "friction_perpendicular",
                                "friction_perpendicular_error",
                            )
                        ),
                        fits=fits,
                        cutoff=cutoff,
                    ),
                    "Green–Kubo pair friction with block errors",
                )
            )
        msd = [
            Curve("MD", md["msd_t"][()], md["msd"][()]),
            Curve("CG", cg["msd_t"][()], cg["msd"][()]),
        ]
        vacf = [Curve("CG", cg["vacf_t"][()], cg["vacf"][()])]
        if "vacf" in md:  # an MD trajectory without velocities has none
            vacf.insert(0, Curve("MD", md["vacf_t"][()], md["vacf"][()]))
        out.append(
            ReportFigure(
                "dynamics",
                msd_vacf_figure(msd, vacf),
                "Mean squared displacement and VACF of the beads",
            )
        )
    engine = metrics["error_vs_runtime"]["engine"]
    for y, label in (
        ("kT_error", "|<k_BT>/k_BT - 1|"),
        ("rdf_error", "RDF error"),
        ("diffusion_rel_error", "|D_CG/D_MD - 1|"),
    ):
        out.append(
            ReportFigure(
                f"engine_{y}",
                error_vs_runtime_figure(
                    sweep_series(engine, "wall_s", y),
                    xlabel="wall time (s)",
                    ylabel=label,
                    title=f"CG engine: {label} against run time",
                ),
                f"Engine sweep (integrator x time step): {label} against wall time",
            )
        )
    estimators = metrics["error_vs_runtime"]["estimators"]
    series = [
        Curve(name, [r["md_ps"] for r in estimators], [r[key] for r in estimators])
        for name, key in (
            ("g(r)", "rdf_error"),
            ("D_MD", "diffusion_rel_error"),
            ("friction_parallel", "friction_parallel_rel_error"),
        )
        if any(np.isfinite(r[key] or np.nan) for r in estimators)
    ]
    out.append(
        ReportFigure(
            "estimators",
            error_vs_runtime_figure(
                series,
                xlabel="MD trajectory used (ps)",
                ylabel="error against the full-length estimate",
                title="Estimators: error against MD length",
            ),
            "Estimators: error of g(r), D and friction_parallel against the MD length used",
        )
    )
    return out


def _value(entry: Any) -> Any:
    if isinstance(entry, dict) and "value" in entry:
        return entry["value"]
    return entry


def write(run_dir: Path, folder: Path, scene_name: str, cutoff: float) -> dict[str, Any]:
    from mzdpd.validation.report import ReportTable, write_report

    data = json.loads((run_dir / "validate" / VALIDATION_FILE).read_text())
    metrics = data["metrics"]
    flat = {k: _value(v) for k, v in metrics.items() if k not in ("error_vs_runtime", "variants")}
    if isinstance(metrics.get("timescale_separation"), dict):
        flat["timescale_separation"] = metrics["timescale_separation"]["timescale_ratio"]
    flat["error_vs_runtime"] = metrics["error_vs_runtime"]
    flat["variants"] = metrics["variants"]
    flat["uncertainties"] = {
        k: v.get("error") for k, v in metrics.items() if isinstance(v, dict) and "error" in v
    }
    tables = [
        ReportTable(
            "CG engine: error against run time",
            list(ENGINE_COLUMNS),
            _rows(metrics["error_vs_runtime"]["engine"], ENGINE_COLUMNS),
            "one run per integrator and time step, same simulated time",
        ),
        ReportTable(
            "Estimators: error against MD length",
            list(ESTIMATOR_COLUMNS),
            _rows(metrics["error_vs_runtime"]["estimators"], ESTIMATOR_COLUMNS),
            "errors against the estimate from the whole trajectory; times in s",
        ),
        ReportTable(
            "Potentials and friction variants",
            list(VARIANT_COLUMNS),
            _rows(metrics["variants"], VARIANT_COLUMNS),
            "each a CG run of the dpd stage's length",
        ),
    ]
    if isinstance(metrics.get("memory"), dict):
        memory = metrics["memory"]
        side = [
            row
            for row in metrics["variants"]
            if row["potential"] == memory.get("potential")
            and row["friction"] in ("memory", "radial+transverse")
        ]
        tau = ", ".join(f"{t:.3g}" for t in memory.get("relaxation_times_ps", []))
        tables.append(
            ReportTable(
                "Memory model and its Markovian limit",
                list(MEMORY_COLUMNS),
                _rows(side, MEMORY_COLUMNS),
                f"{memory.get('n_modes')} memory modes (tau = {tau} ps) against the same potential "
                "with the Green-Kubo friction; same length, seed and dt (the memory force is not "
                "in the pressure yet)",
            )
        )
    stages = {}
    for p in sorted(run_dir.iterdir()):
        m = read_manifest(p) if p.is_dir() else None
        if m:
            stages[p.name] = {"wall_s": m["wall_seconds"], "cpu_s": m["cpu_seconds"]}
    figures = _figures(run_dir / "validate" / CURVES_FILE, metrics, cutoff)
    write_report(
        folder,
        f"mzdpd validation: {scene_name}",
        flat,
        tables,
        figures,
        data.get("notes", []),
        {"run_dir": str(run_dir), "stages": stages},
    )
    headline = {
        "RDF error": flat["rdf_error"],
        "|D_CG/D_MD - 1|": flat["diffusion_rel_error"],
        "speed-up": flat.get("speedup"),
    }
    for row in metrics["variants"]:
        headline[f"|D_CG/D_MD - 1| ({row['potential']}, {row['friction']})"] = row.get(
            "diffusion_rel_error"
        )
    return {
        "headline": {k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in headline.items()},
        "report": str(folder / "report.html"),
    }


def run(context) -> dict[str, Any]:
    return write(
        context.run_dir, context.folder, context.scene.scene.name, context.scene.estimate.cutoff
    )


def rewrite_report(run_dir: Path) -> str:
    """``mzdpd report RUN``: write the report of a finished validation again."""
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir / "validate")
    if manifest is None:
        from mzdpd.io.errors import MzdpdIOError

        raise MzdpdIOError(f"{run_dir}: no finished validate stage; run `mzdpd run SCENE` first")
    # the CG cutoff is a config key of the rdf stage (validate does not read it)
    rdf = read_manifest(run_dir / "rdf") or {}
    cutoff = rdf.get("key_record", {}).get("config", {}).get("estimate.cutoff")
    summary = write(run_dir, run_dir / "report", Path(manifest["scene"]).stem, cutoff)
    return f"report written: {summary['report']}"
