"""Stage ``validate`` (docs/design.md §7): the CG model against the MD data, each with its error.

* the MD reference from the mapped trajectory: g(r) (stage ``rdf``), MSD, D and VACF of the
  beads measured the same way as in the engine, the MD pressure;
* the CG run of stage ``dpd``: RDF error, pressure, D, VACF error, speed-up;
* variants side by side: each potential route (``estimate.compare``) × each friction variant
  (``validate.friction_variants``: radial + transverse, radial only, rescaled so that D_CG
  matches D_MD), each one engine run of the ``dpd`` length;
* error against run time: the engine (integrator × Δt: errors of k_BT, g(r) and D against
  wall time) and the estimators (MD length used against the errors of g(r), γ and D).

Writes ``validation.json`` (metrics, tables, notes) and ``curves.h5`` (what the figures plot).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from typing import Any

import h5py
import numpy as np

from mzdpd.io.atomic import atomic_h5, atomic_write_json, finite_or_none
from mzdpd.pipeline.stages.common import (
    cg_start_state,
    cg_trajectory,
    load_rdf,
    md_dynamics,
    skipped_frames,
    state_point,
)
from mzdpd.pipeline.stages.estimate import (
    FRICTION_FILE,
    POTENTIAL_FILE,
    RDF_FILE,
    build_cg_model,
    load_potentials,
    model_route,
)

VALIDATION_FILE = "validation.json"
CURVES_FILE = "curves.h5"


def _curve(result, name: str) -> np.ndarray:
    a = np.asarray(getattr(result, name))
    return a[0] if a.ndim > 1 else a


def _cg_observables(folder) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with h5py.File(folder / "observables.h5", "r") as f:
        for group, names in (
            ("rdf", ("r", "g", "g_error")),
            ("msd", ("lag_time", "msd")),
            ("vacf", ("lag_time", "vacf")),
        ):
            if group in f:
                out[group] = {n: f[group][n][()] for n in names}
    out["summary"] = json.loads((folder / "summary.json").read_text())
    return out


def _route_choice(
    context, route: str, variant_rows: list[dict[str, Any]], notes: list[str]
) -> dict[str, Any]:
    """Which potential route the model has and why: the model stage's selection for
    ``estimate.potential = "best"`` (its short runs), checked against this stage's full-length
    variant runs (radial + transverse friction) of every route."""
    out: dict[str, Any] = {"value": route, "chosen_by": context.scene.estimate.potential}
    selection = context.input_summary("model").get("selection")
    if selection is None:
        return out
    out["reason"] = selection["reason"]
    out["selection_runs"] = selection["candidates"]
    notes.append(f'model potential "best": {selection["reason"]} (selection runs)')
    full = {
        row["potential"]: row
        for row in variant_rows
        if row["friction"] == "radial+transverse" and math.isfinite(row.get("rdf_error", math.nan))
    }
    if route in full and len(full) > 1:
        lowest = min(full, key=lambda k: full[k]["rdf_error"])
        out["lowest_rdf_error_in_validation"] = lowest
        if lowest != route:
            a, b = full[route], full[lowest]
            notes.append(
                f'model potential "best" = {route}, but in the full-length validation runs '
                f"{lowest} has the lower RDF error ({b['rdf_error']:.3g} against "
                f"{a['rdf_error']:.3g}): the selection runs (estimate.select_ps) may be too "
                "short to tell them apart"
            )
    return out


def _conservative_pressure(summary: dict[str, Any], p_md: dict[str, Any], notes: list[str]):
    """(P_CG conservative as {"mean", "error"}, its relative error against P_MD or None): the
    virial of the conservative forces is the model's pressure; the mean of the dissipative and
    random parts is a time-step artefact (:class:`mzdpd.dpd.thermo.ThermoSeries`). A dpd summary
    from before the conservative pressure existed falls back on the total, with a note."""
    from mzdpd.validation.metrics import pressure_error

    p_cons = summary.get("pressure_conservative")
    if p_cons is None:
        p_cons = summary["pressure"]
        notes.append("pressure: the dpd run has no conservative pressure; compared the total")
    if p_md["mean"] is None or not math.isfinite(p_md["mean"]) or p_md["mean"] == 0:
        notes.append("pressure: no MD pressure (give trajectory.pressure); not compared")
        return p_cons, None
    err = pressure_error(p_cons["mean"], p_cons["error"], p_md["mean"], p_md["error"])
    return p_cons, err


def _pressure_route(context, notes: list[str]) -> dict[str, Any]:
    """The model's pressure correction (``[estimate.pressure]``, the model stage's record):
    ``value`` the route, with its correction (ramp amplitude A in kJ/mol, or the volume term
    Π₀ = −dU₀/dV in kJ mol⁻¹ nm⁻³). The compressibility is not compared: a Kirkwood–Buff
    integral of the RDFs of a box of a few dozen beads is dominated by its finite size."""
    record = context.input_summary("model").get("pressure_correction")
    if record is None:
        return {"value": "none"}
    out = {"value": record["route"], **{k: v for k, v in record.items() if k != "route"}}
    if record["route"] == "volume":
        notes.append(
            f"pressure: the model has a volume term Pi0 = -dU0/dV = "
            f"{record['volume_pressure']:.4g} kJ/mol/nm^3 fitted to P_MD at this state point "
            "(no force; the compressibility is the pair model's, not the MD's)"
        )
    elif record.get("message"):
        notes.append(record["message"])
    else:
        notes.append(
            f"pressure: the model has a pressure ramp A (1 - r/r_c), A = "
            f"{record['amplitude']:.4g} kJ/mol ({record['status']})"
        )
    notes.append("pressure: the variant runs use the models without the pressure correction")
    notes.append(
        "compressibility: not compared (a Kirkwood-Buff integral of the RDF of so few beads "
        "in a finite box is not a reliable estimate)"
    )
    return out


def _metric(m) -> dict[str, float]:
    return {"value": float(m.value), "error": float(m.error)}


def run(context) -> dict[str, Any]:
    from mzdpd.validation.metrics import rdf_error, relative_error, speedup
    from mzdpd.validation.metrics import vacf_error as vacf_error_of
    from mzdpd.validation.sweep import engine_sweep

    scene, sp = context.scene, state_point(context)
    val, dpd = scene.validate_, scene.dpd
    notes: list[str] = []
    target = load_rdf(context.input("rdf") / RDF_FILE)
    r, g_md, g_md_err = target["r"], target["g"][0, 0], target["g_error"][0, 0]
    r_cut = scene.estimate.cutoff
    frames = skipped_frames(context)
    cg_ps = dpd.steps * dpd.dt
    # ---- the CG run of stage dpd ----------------------------------------------------------
    cg = _cg_observables(context.input("dpd"))
    # the MD MSD over the lags of the CG MSD, so both D come from the same fit range
    md_lag_ps = float(cg["msd"]["lag_time"][-1])
    md = md_dynamics(context, frames, max_lag_ps=md_lag_ps)
    D_md = md["D"]
    if abs(md["D"].fit_range[1] - 0.8 * md_lag_ps) > 0.05 * md_lag_ps:
        notes.append(
            f"D_MD is fitted up to {md['D'].fit_range[1]:.3g} ps, D_CG up to "
            f"{0.8 * md_lag_ps:.3g} ps: the MD trajectory is too short for the CG lags"
        )
    summary = cg["summary"]
    rdf_err = rdf_error(
        r,
        cg["rdf"]["g"][0, 0],
        g_md,
        r_cut,
        cg["rdf"]["g_error"][0, 0],
        g_md_err,
        r_cg=cg["rdf"]["r"],
    )
    D_cg = summary.get("diffusion_msd", {})
    diffusion_rel = relative_error(
        D_cg.get("D", math.nan), D_cg.get("error"), D_md.value, D_md.error
    )
    vacf = None
    if md["vacf"] is None:
        notes.append("VACF: the MD trajectory holds no velocities; not compared")
    else:
        vacf = vacf_error_of(
            _curve(md["vacf"], "lag_time"),
            cg["vacf"]["vacf"][0] if cg["vacf"]["vacf"].ndim > 1 else cg["vacf"]["vacf"],
            _curve(md["vacf"], "vacf"),
            t_cg=cg["vacf"]["lag_time"],
        )
    p_md = sp.get("pressure") or {"mean": math.nan, "error": math.nan}
    p_cg = summary["pressure"]
    p_cons, p_err = _conservative_pressure(summary, p_md, notes)
    dpd_manifest = context.manifests["dpd"]
    cg_simulated = (dpd.steps + dpd.equilibration_steps) * dpd.dt
    speed = None
    if sp.get("md_cpu_seconds"):
        speed = speedup(
            sp["md_cpu_seconds"], sp["simulated_ps"], dpd_manifest["cpu_seconds"], cg_simulated
        )
    else:
        notes.append("speed-up: the trajectory came without its MD cost; not measured")
    timescale = None
    if "friction" in context.inputs:
        with h5py.File(context.input("friction") / FRICTION_FILE, "r") as f:
            timescale = {
                k: float(f.attrs[k]) for k in ("timescale_ratio", "tau_force_ps", "tau_velocity_ps")
            }
            if not bool(f.attrs["separated"]):
                notes.append(
                    f"poor time-scale separation: tau_F/tau_v = {timescale['timescale_ratio']:.3g}"
                    " > 0.1; the Markovian DPD friction is not justified (expect memory effects)"
                )

    # every CG diffusion coefficient from the MSD over the lags and fit range of D_MD: the star
    # melt is subdiffusive for tens of ps, so D depends on the range
    same_fit = {"max_lag_ps": md_lag_ps, "fit_range": tuple(D_md.fit_range)}

    # ---- variants: potentials x friction ---------------------------------------------------
    start = cg_start_state(context)
    variant_rows: list[dict[str, Any]] = []
    curves: dict[str, dict[str, np.ndarray]] = {}
    reference_rdf = (r, g_md, g_md_err)
    reference_D = (D_md.value, D_md.error)
    variants = val.friction_variants if scene.estimate.friction.method != "none" else ()
    for route in scene.estimate.routes:
        for variant in variants:
            scale = 1.0
            base = "radial+transverse" if variant == "rescaled" else variant
            row = None
            for attempt in range(2 if variant == "rescaled" else 1):
                model = build_cg_model(context, route, base, scale)
                result = engine_sweep(
                    model,
                    start,
                    sp["kT"],
                    [(dpd.integrator, dpd.dt)],
                    cg_ps,
                    seed=scene.scene.seed,
                    reference_rdf=reference_rdf,
                    reference_diffusion=reference_D,
                    equilibration_ps=dpd.equilibration_steps * dpd.dt,
                    rdf_r_max=float(target["edges"][-1]),
                    **same_fit,
                )
                row = result.rows[0]
                if variant == "rescaled" and attempt == 0 and np.isfinite(row["diffusion"]):
                    # D ∝ 1/γ where friction dominates: one rescaling step toward D_MD
                    scale = float(row["diffusion"] / D_md.value)
            row = {"potential": route, "friction": variant, "friction_scale": scale, **row}
            variant_rows.append(row)
            run_ = result.runs[0]
            if run_.rdf is not None:
                curves[f"rdf/{route}/{variant}"] = {"r": run_.rdf.r, "g": run_.rdf.g[0, 0]}
            context.log(
                f"variant {route} / {variant}: rdf_error {row['rdf_error']:.3g}, "
                f"D {row['diffusion']:.4g} (MD {D_md.value:.4g}) nm^2/ps"
            )

    # ---- error against run time: the engine ------------------------------------------------
    dts = val.sweep_dt or tuple(dpd.dt * f for f in (0.5, 1.0, 2.0, 4.0))
    sweep_ps = val.sweep_ps or cg_ps
    route = model_route(context)
    model = build_cg_model(context, route)
    sweep = engine_sweep(
        model,
        start,
        sp["kT"],
        [(i, dt) for i in val.sweep_integrators for dt in dts],
        sweep_ps,
        seed=scene.scene.seed,
        reference_rdf=reference_rdf,
        reference_diffusion=reference_D,
        equilibration_ps=dpd.equilibration_steps * dpd.dt,
        rdf_r_max=float(target["edges"][-1]),
        **same_fit,
    )
    engine_rows = sweep.rows

    # ---- error against run time: the estimators (MD length used) -------------------------
    estimator_rows = _estimator_rows(context, val.md_fractions, target, D_md, frames, md_lag_ps)

    metrics = {
        "rdf_error": _metric(rdf_err),
        "pressure_md": {"value": p_md["mean"], "error": p_md["error"]},
        "pressure_cg": {"value": p_cg["mean"], "error": p_cg["error"]},
        "pressure_cg_conservative": {"value": p_cons["mean"], "error": p_cons["error"]},
        "pressure_rel_error": _metric(p_err) if p_err is not None else None,
        "pressure_route": _pressure_route(context, notes),
        "diffusion_md": _metric(D_md),
        "diffusion_cg": {"value": D_cg.get("D", math.nan), "error": D_cg.get("error", math.nan)},
        "diffusion_rel_error": _metric(diffusion_rel),
        "vacf_error": _metric(vacf) if vacf is not None else None,
        "speedup": _metric(speed) if speed is not None else None,
        "timescale_separation": timescale,
        "kT": sp["kT"],
        "error_vs_runtime": {"engine": engine_rows, "estimators": estimator_rows},
        "variants": variant_rows,
        "model_potential": _route_choice(context, route, variant_rows, notes),
    }
    atomic_write_json(
        context.folder / VALIDATION_FILE, finite_or_none({"metrics": metrics, "notes": notes})
    )
    _write_curves(context, md, cg, target, curves, sweep)
    return {
        "rdf_error": rdf_err.value,
        "diffusion_rel_error": diffusion_rel.value,
        "speedup": None if speed is None else speed.value,
        "notes": notes,
    }


def _estimator_rows(
    context, fractions, target, D_md, frames: slice, max_lag_ps: float
) -> list[dict[str, Any]]:
    """Errors of g(r), γ∥ (Green–Kubo, if estimated) and D_MD from the first fraction f of the
    MD trajectory against those from all of it, with the wall time of each estimate."""
    from mzdpd.estimators import friction_from_h5md, rdf_from_h5md
    from mzdpd.validation.metrics import rdf_error, relative_error

    scene, sp = context.scene, state_point(context)
    est = scene.estimate
    with h5py.File(cg_trajectory(context), "r") as f:
        n_total = f["particles/trajectory/position/value"].shape[0]
    first = frames.start or 0
    n_used = n_total - first
    gamma_full = None
    if "friction" in context.inputs:
        with h5py.File(context.input("friction") / FRICTION_FILE, "r") as f:
            gamma_full = float(np.nanmax(f["fit_parallel"][()]))
    rows = []
    r_max = float(target["edges"][-1])
    for fraction in sorted(set(fractions)):
        n = max(8, round(fraction * n_used))
        sel = slice(first, first + n)
        row: dict[str, Any] = {"md_fraction": fraction, "md_ps": n * sp["cg_sample_dt"]}
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rdf = rdf_from_h5md(cg_trajectory(context), r_max, target["r"].size, frames=sel)
        err = rdf_error(target["r"], rdf.g[0, 0], target["g"][0, 0], est.cutoff, rdf.g_error[0, 0])
        row["rdf_error"], row["rdf_s"] = err.value, time.perf_counter() - t0
        t0 = time.perf_counter()
        md = md_dynamics(context, sel, max_lag_ps=max_lag_ps)
        d = relative_error(md["D"].value, md["D"].error, D_md.value, None)
        row["diffusion_md"], row["diffusion_rel_error"] = md["D"].value, d.value
        row["diffusion_s"] = time.perf_counter() - t0
        row["friction_parallel_max"] = row["friction_parallel_rel_error"] = math.nan
        row["friction_s"] = math.nan
        if gamma_full is not None:
            fr = est.friction
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = friction_from_h5md(
                    cg_trajectory(context),
                    est.cutoff,
                    sp["kT"],
                    n_bins=fr.bins,
                    max_lag=max(2, round(fr.max_lag_ps / sp["cg_sample_dt"])),
                    frames=sel,
                    fit=fr.fit,
                    plateau=fr.plateau,
                )
            row["friction_s"] = time.perf_counter() - t0
            if result.fit_parallel is not None:
                grid = np.linspace(0.0, est.cutoff, 201)
                g_max = float(np.nanmax(result.fit_parallel(grid, est.cutoff)))
                row["friction_parallel_max"] = g_max
                row["friction_parallel_rel_error"] = abs(g_max / gamma_full - 1.0)
        rows.append(row)
        context.log(
            f"MD fraction {fraction:g}: rdf_error {row['rdf_error']:.3g}, "
            f"|dD/D| {row['diffusion_rel_error']:.3g}, "
            f"|d friction_parallel / friction_parallel| {row['friction_parallel_rel_error']:.3g}"
        )
    return rows


def _write_curves(context, md, cg, target, curves, sweep) -> None:
    with atomic_h5(context.folder / CURVES_FILE) as f:
        g = f.create_group("md")
        g["r"], g["g"], g["g_error"] = target["r"], target["g"][0, 0], target["g_error"][0, 0]
        g["msd_t"], g["msd"] = _curve(md["msd"], "lag_time"), _curve(md["msd"], "msd")
        if md["vacf"] is not None:
            g["vacf_t"], g["vacf"] = _curve(md["vacf"], "lag_time"), _curve(md["vacf"], "vacf")
        g = f.create_group("cg")
        g["r"], g["g"] = cg["rdf"]["r"], cg["rdf"]["g"][0, 0]
        g["g_error"] = cg["rdf"]["g_error"][0, 0]
        for name in ("msd", "vacf"):
            data = cg[name][name]
            g[f"{name}_t"], g[name] = cg[name]["lag_time"], data[0] if data.ndim > 1 else data
        for key, values in curves.items():
            grp = f.require_group(key)
            for name, value in values.items():
                grp[name] = value
        scene = context.scene
        for route in scene.estimate.routes:
            for (a, b), table in load_potentials(context.input(route) / POTENTIAL_FILE).items():
                grp = f.require_group(f"potential/{route}/{a}-{b}")
                grp["r"], grp["potential"], grp["force"] = table.r, table.potential, table.force
        if "friction" in context.inputs:
            with h5py.File(context.input("friction") / FRICTION_FILE, "r") as src:
                src.copy(src["/"], f, name="friction")
