"""Stage ``report``: ``report.html`` (self-contained), ``report.md`` and ``metrics.json`` from
the outputs of stage ``validate``; ``mzdpd report RUN`` writes them again.

The verdict's tolerances are the config key ``validate.tolerances`` of this stage (changing
them rewrites the report only)."""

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
    ("integrator", "integrator"),
    ("dt", "Δt (ps)"),
    ("status", "status"),
    ("wall_s", "wall (s)"),
    ("kT_error", "|⟨k_BT⟩/k_BT − 1|"),
    ("rdf_error", "RDF error"),
    ("rdf_noise_floor", "RDF noise floor"),
    ("diffusion", "D (nm²/ps)"),
    ("diffusion_rel_error", "|D_CG/D_MD − 1|"),
)
ESTIMATOR_COLUMNS = (
    ("md_fraction", "MD fraction"),
    ("md_ps", "MD used (ps)"),
    ("rdf_error", "g(r) error"),
    ("rdf_s", "g(r) (s)"),
    ("diffusion_rel_error", "|ΔD_MD/D_MD|"),
    ("diffusion_s", "D (s)"),
    ("friction_parallel_rel_error", "|Δγ∥/γ∥|"),
    ("friction_s", "γ (s)"),
)
VARIANT_COLUMNS = (
    ("potential", "potential"),
    ("friction", "friction"),
    ("friction_scale", "friction scale"),
    ("rdf_error", "RDF error"),
    ("diffusion", "D (nm²/ps)"),
    ("diffusion_rel_error", "|D_CG/D_MD − 1|"),
    ("vacf_error", "VACF error"),
    ("pressure", "P (kJ mol⁻¹ nm⁻³)"),
    ("pressure_conservative", "P conservative (kJ mol⁻¹ nm⁻³)"),
    ("kT_error", "|⟨k_BT⟩/k_BT − 1|"),
    ("wall_s", "wall (s)"),
)


def _attr_range(group, name: str) -> tuple[float, float] | None:
    if name not in group.attrs:
        return None
    a = np.asarray(group.attrs[name], dtype=np.float64)
    return (float(a[0]), float(a[1])) if a.size == 2 else None


def _dataset(group, name: str) -> np.ndarray | None:
    return group[name][()] if name in group else None


def _figures(curves: Path, metrics: dict[str, Any], cutoff: float | None):
    from mzdpd.validation.figures import (
        Curve,
        engine_sweep_figure,
        error_vs_runtime_figure,
        friction_figure,
        green_kubo_figure,
        msd_figure,
        potentials_figure,
        rdf_figure,
        vacf_figure,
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
                "g(r) of the bead centres, the MD target (black, ±1σ block-error band) against "
                "the CG model and each variant run; below, g_CG − g_MD against the MD band "
                "around zero. Look for: the first peak's height and position, and a difference "
                "that leaves the band (a systematic structural error, not noise).",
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
                    "Pair potential U(r) (kJ/mol) and force −dU/dr (kJ mol⁻¹ nm⁻¹) of each "
                    "route. Look for: routes that agree on the repulsive core and the well, and "
                    "a force that goes smoothly to zero at the cutoff.",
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
                    "Green–Kubo pair friction γ∥(r), γ⊥(r) (amu/ps) per distance bin with block "
                    "errors, and the smooth fits the CG model uses. Look for: fits that follow "
                    "the points within their errors; bins left out reached no plateau.",
                )
            )
            if "running_parallel" in fr and "lag_time" in fr:
                ts = fr["timescale"] if "timescale" in fr else None
                out.append(
                    ReportFigure(
                        "green_kubo",
                        green_kubo_figure(
                            fr["lag_time"][()],
                            fr["r"][()],
                            fr["running_parallel"][()],
                            _dataset(fr, "running_parallel_error"),
                            fr["plateau_time_parallel"][()],
                            _dataset(fr, "running_perpendicular"),
                            _dataset(fr, "running_perpendicular_error"),
                            _dataset(fr, "plateau_time_perpendicular"),
                            bead_force_acf=(
                                (ts["lag_time"][()], ts["force_acf"][()]) if ts else None
                            ),
                            bead_velocity_acf=(
                                (ts["lag_time"][()], ts["velocity_acf"][()]) if ts else None
                            ),
                        ),
                        "Left: the pair-force autocorrelation per distance bin (colour: r), "
                        "normalised, with the single-bead force and velocity ACFs (their decay "
                        "times are τ_F and τ_v). Right: the running Green–Kubo integral I(t) "
                        "(amu/ps) of γ∥ (solid, ±1σ) and γ⊥ (dotted), the chosen plateau τ* "
                        "marked. Look for: a force ACF that decays well before the velocity "
                        "ACF (a Markovian friction is justified) and a flat I(t) at τ* (a "
                        "friction that does not depend on where it is read).",
                    )
                )
        msd = [Curve("MD", md["msd_t"][()], md["msd"][()], _dataset(md, "msd_error"))]
        msd.append(Curve("CG", cg["msd_t"][()], cg["msd"][()]))
        windows = [
            _attr_range(md, "diffusion_fit_range_ps"),
            _attr_range(cg, "diffusion_fit_range_ps"),
        ]
        tolerance = (metrics.get("diffusive_window") or {}).get("tolerance", 0.1)
        out.append(
            ReportFigure(
                "msd",
                msd_figure(msd, windows, tolerance=tolerance),
                "Mean squared displacement of the beads (nm², log–log; MD black with ±1σ "
                "from particle subsets) with the Einstein fit window of each shaded, and below "
                "its local exponent α = d ln MSD / d ln t. Look for: α inside the green band "
                f"(1 ± {tolerance:g}) over the shaded window; where it is below, the motion is "
                "still sub-diffusive and D is an apparent, window-dependent value.",
            )
        )
        vacf_md = None
        if "vacf" in md:  # an MD trajectory without velocities has none
            vacf_md = Curve("MD", md["vacf_t"][()], md["vacf"][()], _dataset(md, "vacf_error"))
        t_window = metrics.get("vacf_t_max_ps")
        out.append(
            ReportFigure(
                "vacf",
                vacf_figure(
                    vacf_md,
                    [Curve("CG", cg["vacf_t"][()], cg["vacf"][()])],
                    t_window=t_window if isinstance(t_window, float) else None,
                ),
                "Velocity autocorrelation of the beads on a logarithmic lag axis, normalised "
                "C(t)/C(0) (left) and in nm²/ps² (right; C(0) = 3k_BT/M), MD black with ±1σ "
                "from particle subsets; the shaded lags are those of the VACF error. Look for: "
                "the decay time (1/e line) and the depth of the negative back-scattering lobe; "
                "a CG VACF that decays too slowly means too little friction.",
            )
        )
    engine = metrics["error_vs_runtime"].get("engine", [])
    if engine:
        out.append(
            ReportFigure(
                "engine_sweep",
                engine_sweep_figure(engine),
                "Engine sweep (one run per integrator × time step, labels Δt in ps): the "
                "thermostat, RDF and D errors against the wall time of each run. Look for: the "
                "cheapest (leftmost) point whose errors are still those of the smallest Δt; an "
                "RDF error at the dashed noise floor cannot be improved by a smaller Δt.",
            )
        )
    estimators = metrics["error_vs_runtime"].get("estimators", [])
    series = [
        Curve(name, [r["md_ps"] for r in estimators], [r[key] for r in estimators])
        for name, key in (
            ("g(r)", "rdf_error"),
            ("D_MD", "diffusion_rel_error"),
            ("friction_parallel", "friction_parallel_rel_error"),
        )
        if any(np.isfinite(r.get(key) or np.nan) for r in estimators)
    ]
    if series:
        out.append(
            ReportFigure(
                "estimators",
                error_vs_runtime_figure(
                    series,
                    xlabel="MD trajectory used (ps)",
                    ylabel="error against the full-length estimate",
                    title="Estimators: error against MD length",
                ),
                "Error of g(r), D and friction_parallel from the first part of the MD against "
                "the whole trajectory. Look for: errors that fall as the MD grows; a flat curve "
                "near the full length means the MD is long enough for that estimator.",
            )
        )
    return out


def _value(entry: Any) -> Any:
    if isinstance(entry, dict) and "value" in entry:
        return entry["value"]
    return entry


def write(
    run_dir: Path,
    folder: Path,
    scene_name: str,
    cutoff: float | None,
    tolerances: dict[str, Any] | None = None,
) -> dict[str, Any]:
    from mzdpd.validation.report import ReportTable, rows_table, write_report
    from mzdpd.validation.verdict import headline

    data = json.loads((run_dir / "validate" / VALIDATION_FILE).read_text())
    metrics = data["metrics"]
    flat = {k: _value(v) for k, v in metrics.items() if k not in ("error_vs_runtime", "variants")}
    if isinstance(metrics.get("timescale_separation"), dict):
        flat["timescale_separation"] = metrics["timescale_separation"]["timescale_ratio"]
    flat["error_vs_runtime"] = metrics["error_vs_runtime"]
    flat["variants"] = metrics.get("variants", [])
    flat["uncertainties"] = {
        k: v.get("error") for k, v in metrics.items() if isinstance(v, dict) and "error" in v
    }
    for side in ("md", "cg"):  # which error each D has (time blocks or particle subsets)
        entry = metrics.get(f"diffusion_{side}")
        if isinstance(entry, dict) and entry.get("error_method"):
            flat[f"diffusion_{side}_error_method"] = entry["error_method"]
    tables: list[ReportTable] = []
    if flat["variants"]:
        tables.append(
            rows_table(
                "Variants: potential × friction",
                flat["variants"],
                VARIANT_COLUMNS,
                "one row per potential route and friction variant, each a CG run of the dpd "
                "stage's length from the same start and seed; ± one standard error",
            )
        )
    for name, rows, columns, caption in (
        (
            "CG engine: error against run time",
            metrics["error_vs_runtime"].get("engine", []),
            ENGINE_COLUMNS,
            "one run per integrator and time step, same simulated time",
        ),
        (
            "Estimators: error against MD length",
            metrics["error_vs_runtime"].get("estimators", []),
            ESTIMATOR_COLUMNS,
            "errors against the estimate from the whole trajectory; times in s",
        ),
    ):
        if rows:
            tables.append(rows_table(name, rows, columns, caption))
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
        tolerances=tolerances,
    )
    summary: dict[str, Any] = {
        row.key: f"{row.status} ({row.error:.4g})" for row in headline(flat, tolerances)
    }
    summary = {
        "RDF error": flat["rdf_error"],
        "|D_CG/D_MD - 1|": flat["diffusion_rel_error"],
        "speed-up": flat.get("speedup"),
        **{f"verdict {k}": v for k, v in summary.items()},
    }
    for row in metrics.get("variants", []):
        summary[f"|D_CG/D_MD - 1| ({row['potential']}, {row['friction']})"] = row.get(
            "diffusion_rel_error"
        )
    return {
        "headline": {k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in summary.items()},
        "report": str(folder / "report.html"),
    }


def _tolerances(scene) -> dict[str, Any] | None:
    table = getattr(scene, "validate_", None)
    return None if table is None else table.tolerances.model_dump()


def run(context) -> dict[str, Any]:
    return write(
        context.run_dir,
        context.folder,
        context.scene.scene.name,
        context.scene.estimate.cutoff,
        _tolerances(context.scene),
    )


def rewrite_report(run_dir: Path) -> str:
    """``mzdpd report RUN``: write the report of a finished validation again (with the
    tolerances the report stage last used, else the defaults)."""
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir / "validate")
    if manifest is None and any(read_manifest(run_dir / name) for name in ("md", "dpd")):
        # a run of the md or dpd workflow: its report is the run report
        from mzdpd.pipeline.stages.run_report import rewrite_run_report

        return rewrite_run_report(run_dir)
    if manifest is None:
        from mzdpd.io.errors import MzdpdIOError

        raise MzdpdIOError(f"{run_dir}: no finished validate stage; run `mzdpd run SCENE` first")
    # the CG cutoff is a config key of the rdf stage (validate does not read it)
    rdf = read_manifest(run_dir / "rdf") or {}
    cutoff = rdf.get("key_record", {}).get("config", {}).get("estimate.cutoff")
    report = read_manifest(run_dir / "report") or {}
    tolerances = report.get("key_record", {}).get("config", {}).get("validate.tolerances")
    summary = write(
        run_dir, run_dir / "report", Path(manifest["scene"]).stem, cutoff, tolerances or None
    )
    return f"report written: {summary['report']}"
