"""Stage ``report`` of the ``md`` and ``dpd`` workflows: the report of a run that has no MD
reference to validate against (docs/design.md §7.4).

It reads only the files its input stage wrote — ``md_summary.json``, ``md_thermo.h5`` and
``cg.h5md`` of stage ``md``, or ``summary.json`` and ``observables.h5`` of stage ``dpd`` — and
writes ``report.html``, ``report.md``, the figure PNGs and ``metrics.json``
(:func:`mzdpd.validation.report.write_run_report`): what ran, each measured quantity with its
block error against its target (the thermostat's temperature, zero drift and zero momentum), the
thermo time series, and the g(r), MSD and VACF the run sampled.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mzdpd.pipeline.runner import read_manifest
from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

#: how the block errors of the thermo means are made (both stages use this estimator)
_BLOCKING = "block average (Flyvbjerg–Petersen)"


def _value(summary: dict[str, Any], key: str) -> tuple[float | None, float | None]:
    entry = summary.get(key)
    if isinstance(entry, dict):
        return entry.get("mean"), entry.get("error")
    return entry, None


def _run_info(run_dir: Path, stage: str) -> dict[str, Any]:
    """The wall and CPU time of ``stage`` from its manifest (nothing when it has none)."""
    manifest = read_manifest(run_dir / stage) or {}
    if not manifest:
        return {}
    times = {"wall_s": manifest.get("wall_seconds"), "cpu_s": manifest.get("cpu_seconds")}
    return {"stages": {stage: times}}


def _rdf_figure(r: np.ndarray, g: np.ndarray, g_error: np.ndarray | None, label: str, what: str):
    from mzdpd.validation.figures import Curve, rdf_figure
    from mzdpd.validation.report import ReportFigure

    return ReportFigure(
        "rdf",
        rdf_figure(
            Curve(label, r, g, g_error), [], difference=False, title=f"Radial distribution: {what}"
        ),
        f"g(r) of the {what} (±1σ block-error band). Look for: g → 1 at large r (a liquid), "
        "the first peak's height and position, and no structure at the box's half width.",
    )


def _thermo_caption(quantities: str) -> str:
    return (
        f"{quantities} against time over the production, with the running mean (thick), the "
        "production mean ± its standard error (black line and band) and the target (red "
        "dashes). Look for: a running mean that stays in the band (no drift, no slow "
        "relaxation left from the start)."
    )


# ---------------------------------------------------------------------------------------------
# md


def _bead_rdf(path: Path):
    """The number of beads of the CG trajectory ``path`` (H5MD, one particle group) and
    (type names, :class:`~mzdpd.analysis.rdf.RDFResult`) of its bead centres to 0.49 of the
    smallest box edge, or None when it has no frames."""
    from mzdpd.analysis.rdf import RadialDistribution
    from mzdpd.io.h5md import open_cg_frames

    cg = open_cg_frames(path, allow_empty=True)
    if cg.frames.size == 0:
        return cg.n_beads, None
    # below half the box: one image per pair
    rdf = RadialDistribution(len(cg.type_names), 0.49 * float(cg.box.min()), 100)
    for position, box, _ in cg.iter_frames():
        rdf.accumulate(position, box, cg.types)
    return cg.n_beads, (list(cg.type_names), rdf.result())


def md_run_report(
    md: Path, folder: Path, scene_name: str, run_dir: Path | None = None
) -> dict[str, Any]:
    """Write the run report of the md stage's folder ``md`` into ``folder``; ``run_dir`` (the
    run folder, for the stage times) defaults to ``md``'s parent. Returns the stage summary."""
    from mzdpd.validation.figures import TimeSeries, thermo_figure
    from mzdpd.validation.report import ReportFigure, RunQuantity, write_run_report

    md, folder = Path(md), Path(folder)
    run_dir = md.parent if run_dir is None else Path(run_dir)

    summary = json.loads((md / "md_summary.json").read_text())
    dt = float(summary["dt_ps"])
    kT_target = summary.get("kT_target")
    T_target = None if kT_target is None else float(kT_target) / BOLTZMANN_KJ_PER_MOL_K
    with h5py.File(md / "md_thermo.h5", "r") as f:
        series = {name: f[name][()] for name in f}
    t = series["step"] * dt
    n_beads, rdf = _bead_rdf(md / "cg.h5md")
    quantities = [
        RunQuantity("atoms", summary.get("n_atoms")),
        RunQuantity("beads (mapped on the fly)", n_beads),
        RunQuantity(
            "production", summary.get("production_steps", 0) * dt, "ps", how=f"Δt = {dt:g} ps"
        ),
        RunQuantity("CG frames", summary.get("cg_frames")),
    ]
    T, T_err = _value(summary, "temperature")
    quantities.append(
        RunQuantity("temperature", T, "K", T_err, T_target, _BLOCKING + "; target: thermostat")
    )
    P, P_err = _value(summary, "pressure")
    quantities.append(RunQuantity("pressure", P, "kJ mol⁻¹ nm⁻³", P_err, how=_BLOCKING))
    U, U_err = _value(summary, "potential_energy")
    quantities.append(RunQuantity("potential energy", U, "kJ/mol", U_err, how=_BLOCKING))
    drift = summary.get("energy_drift_kT_per_atom_per_ns")
    if drift is not None:
        quantities.append(
            RunQuantity(
                "NVE energy drift",
                drift,
                "k_BT per atom per ns",
                summary.get("energy_drift_error"),
                0.0,
                "least-squares slope of E(t) and its standard error",
            )
        )
    plain = summary.get("plain_stepping") or {}
    if plain.get("cpu_seconds_per_ps") is not None:
        quantities.append(
            RunQuantity(
                "production cost",
                plain["cpu_seconds_per_ps"],
                "CPU s per ps",
                how="plain stepping (no reporters), timed after the production",
            )
        )

    panels = [
        TimeSeries("T", "K", t, series["temperature"], T, T_err, T_target),
        TimeSeries("P", "kJ mol⁻¹ nm⁻³", t, series["pressure"], P, P_err),
        TimeSeries("U", "kJ/mol", t, series["potential_energy"], U, U_err),
    ]
    if "total_energy" in series:
        panels.append(TimeSeries("E total", "kJ/mol", t, series["total_energy"]))
    figures = [
        ReportFigure(
            "thermo",
            thermo_figure(panels, title="MD thermodynamics (production)"),
            _thermo_caption("Temperature, pressure, potential and total energy"),
        )
    ]
    notes = list(summary.get("warnings", []))
    if rdf is not None:
        names, result = rdf
        g_err = result.g_error[0, 0] if result.n_blocks else None
        what = "bead centres (mapped MD)"
        label = f"{names[0]}–{names[0]}"
        figures.append(_rdf_figure(result.r, result.g[0, 0], g_err, label, what))
        if len(names) > 1:
            notes.append(f"g(r) is shown for {label} only, of {len(names)} bead types")
    write_run_report(
        folder,
        f"mzdpd run report: {scene_name}",
        f"OpenMM MD of {summary.get('n_atoms')} atoms mapped on the fly to {n_beads} beads: "
        f"{summary.get('production_steps', 0) * dt:g} ps of production at Δt = {dt:g} ps. "
        "No CG model was built (workflow md): this report checks the MD itself.",
        quantities,
        figures,
        notes,
        _run_info(run_dir, "md"),
    )
    return {
        "scene": scene_name,
        "report": str(folder / "report.html"),
        "temperature_K": T,
        "pressure": P,
    }


# ---------------------------------------------------------------------------------------------
# dpd


def dpd_run_report(
    dpd: Path, folder: Path, scene_name: str, run_dir: Path | None = None
) -> dict[str, Any]:
    """Write the run report of the dpd stage's folder ``dpd`` into ``folder``; ``run_dir``
    (the run folder, for the stage times) defaults to ``dpd``'s parent. Returns the stage
    summary."""
    from mzdpd.validation.figures import Curve, TimeSeries, msd_vacf_figure, thermo_figure
    from mzdpd.validation.report import ReportFigure, RunQuantity, write_run_report

    dpd, folder = Path(dpd), Path(folder)
    run_dir = dpd.parent if run_dir is None else Path(run_dir)

    summary = json.loads((dpd / "summary.json").read_text())
    # an nve run has no thermostat: its temperature is the start's energy, not a target's
    thermostatted = summary.get("integrator") != "nve"
    kT = summary.get("kT_target") if thermostatted else None
    quantities = [
        RunQuantity("particles", summary.get("n_particles")),
        RunQuantity(
            "production",
            summary.get("steps", 0) * summary.get("dt", math.nan),
            "ps",
            how=f"{summary.get('integrator')}, Δt = {summary.get('dt')} ps",
        ),
    ]
    for key, name in (
        ("kT_kinetic", "k_BT kinetic"),
        ("kT_configurational", "k_BT configurational"),
    ):
        v, e = _value(summary, key)
        # shown even when undefined (one particle has no temperature: "–")
        how = _BLOCKING + ("; target: k_BT" if thermostatted else "")
        quantities.append(RunQuantity(name, v, "kJ/mol", e, kT, how))
    for key, name, how in (
        ("pressure", "pressure (total virial)", "includes the dissipative and random pair forces"),
        ("pressure_conservative", "pressure (conservative virial)", "the conservative forces only"),
        ("potential_energy", "potential energy", ""),
    ):
        v, e = _value(summary, key)
        if v is not None:
            unit = "kJ/mol" if key == "potential_energy" else "kJ mol⁻¹ nm⁻³"
            quantities.append(RunQuantity(name, v, unit, e, how=f"{_BLOCKING}; {how}".rstrip("; ")))
    msd = summary.get("diffusion_msd") or {}
    if msd.get("D") is not None:
        window = msd.get("fit_range_ps")
        how = "Einstein fit of the MSD"
        if window:
            how += f" over {window[0]:g}–{window[1]:g} ps"
        if msd.get("error_method"):
            how += f"; σ: {msd['error_method']}"
        quantities.append(RunQuantity("D (MSD)", msd["D"], "nm²/ps", msd.get("error"), how=how))
    gk = summary.get("diffusion_green_kubo") or {}
    if gk.get("D") is not None:
        quantities.append(
            RunQuantity("D (Green–Kubo)", gk["D"], "nm²/ps", gk.get("error"), how="∫ VACF / 3")
        )
    if summary.get("momentum_max_abs") is not None:
        quantities.append(
            RunQuantity(
                "largest |total momentum|",
                summary["momentum_max_abs"],
                "amu nm/ps",
                how="over the thermo records: pairwise forces keep the total momentum at its start "
                "value (zero for a thermalised start) to round-off",
            )
        )
    stepping = summary.get("stepping") or {}
    if stepping.get("cpu_seconds_per_ps") is not None:
        quantities.append(
            RunQuantity(
                "stepping cost",
                stepping["cpu_seconds_per_ps"],
                "CPU s per ps",
                how=f"{stepping.get('threads')} thread(s), samplers and compilation excluded",
            )
        )
    startup = summary.get("startup") or {}
    if startup.get("cpu_seconds") is not None:
        quantities.append(
            RunQuantity(
                "start-up (numba compilation)",
                startup["cpu_seconds"],
                "CPU s",
                how=f"numba cache {startup.get('numba_cache', '?')}",
            )
        )

    figures = []
    with h5py.File(dpd / "observables.h5", "r") as f:
        if "thermo" in f:
            th = f["thermo"]
            t = th["time"][()]
            panels = []
            for key, name, unit, target in (
                ("kT_kinetic", "k_BT kin", "kJ/mol", kT),
                ("kT_configurational", "k_BT conf", "kJ/mol", kT),
                ("pressure_conservative", "P cons", "kJ mol⁻¹ nm⁻³", None),
                ("potential_energy", "U", "kJ/mol", None),
            ):
                if key in th:
                    mean, err = _value(summary, key)
                    panels.append(TimeSeries(name, unit, t, th[key][()], mean, err, target))
            if not thermostatted and "kinetic_energy" in th and "potential_energy" in th:
                total = th["kinetic_energy"][()] + th["potential_energy"][()]
                panels.append(TimeSeries("E total", "kJ/mol", t, total))
            if panels:
                figures.append(
                    ReportFigure(
                        "thermo",
                        thermo_figure(panels, title="DPD thermodynamics (production)"),
                        _thermo_caption("Kinetic and configurational k_BT, pressure and energy"),
                    )
                )
        if "rdf" in f:
            g = f["rdf/g"][()]
            err = f["rdf/g_error"][()] if "rdf/g_error" in f else None
            figures.append(
                _rdf_figure(
                    f["rdf/r"][()],
                    g[0, 0],
                    None if err is None else err[0, 0],
                    "type 0–0",
                    "DPD particles",
                )
            )
        msd_c = [Curve("MSD", f["msd/lag_time"][()], f["msd/msd"][()])] if "msd" in f else []
        vacf_c = [Curve("VACF", f["vacf/lag_time"][()], f["vacf/vacf"][()])] if "vacf" in f else []
        if msd_c or vacf_c:
            figures.append(
                ReportFigure(
                    "dynamics",
                    msd_vacf_figure(msd_c, vacf_c),
                    "Mean squared displacement (nm², log–log) and normalised velocity "
                    "autocorrelation against lag time (ps). Look for: an MSD of slope 1 "
                    "(diffusive) over the fit window, and a VACF that decays to zero in the lags.",
                )
            )
    notes = []
    if not thermostatted:
        notes.append(
            "integrator nve: no thermostat, so the temperature is set by the start's energy and "
            "is not compared with the scene's k_BT; the total energy is the quantity to watch"
        )
    for key, name in (("kT_kinetic", "kinetic"), ("kT_configurational", "configurational")):
        v, e = _value(summary, key)
        if kT and v is not None and e and abs(v / kT - 1.0) > 0.01 and abs(v - kT) > 3.0 * e:
            notes.append(
                f"the {name} temperature is {100 * (v / kT - 1):+.2f} % off k_BT ({v:.4g} ± "
                f"{e:.2g} against {kT:g}): a time-step artefact of the integrator (the "
                "configurational one is the more sensitive); a smaller dpd.dt reduces it"
            )
    write_run_report(
        folder,
        f"mzdpd run report: {scene_name}",
        f"DPD run of {summary.get('n_particles')} particles with the {summary.get('integrator')} "
        f"integrator, {summary.get('steps')} steps of Δt = {summary.get('dt')} ps. No MD reference "
        "(workflow dpd): this report checks the run itself.",
        quantities,
        figures,
        notes,
        _run_info(run_dir, "dpd"),
    )
    v, _ = _value(summary, "kT_kinetic")
    return {"scene": scene_name, "report": str(folder / "report.html"), "kT_kinetic": v}


def run(context) -> dict[str, Any]:
    name = context.scene.scene.name
    if "md" in context.inputs:
        return md_run_report(context.input("md"), context.folder, name, context.run_dir)
    return dpd_run_report(context.input("dpd"), context.folder, name, context.run_dir)


def rewrite_run_report(run_dir: Path) -> str:
    """``mzdpd report RUN`` of an md or dpd run: write its run report again."""
    run_dir = Path(run_dir)
    md, dpd = read_manifest(run_dir / "md"), read_manifest(run_dir / "dpd")
    # the scene's name as the report stage last wrote it, else the scene file's name
    last = (read_manifest(run_dir / "report") or {}).get("summary", {})
    name = last.get("scene") or Path(str((md or dpd or {}).get("scene", run_dir.name))).stem
    if md is not None:
        summary = md_run_report(run_dir / "md", run_dir / "report", name, run_dir)
    else:
        summary = dpd_run_report(run_dir / "dpd", run_dir / "report", name, run_dir)
    return f"report written: {summary['report']}"
