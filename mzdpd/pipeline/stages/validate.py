"""Stage ``validate`` (docs/design.md §7): the CG model against the MD data, each with its error.

* the MD reference from the mapped trajectory: g(r) (stage ``rdf``), MSD, D and VACF of the
  beads measured the same way as in the engine, the MD pressure;
* the CG run of stage ``dpd``: RDF error, pressure, D, VACF error;
* the speed-up (:func:`speedup_metrics`): the plain MD production stepping per ps against the
  engine's stepping per ps at the dpd stage's Δt, with its parts; the time steps
  (:func:`time_step_metrics`): ``dt_cg``, ``dt_md`` and the largest safe Δt of the engine
  sweep (``recommended_dt``);
* variants side by side: each potential route (``estimate.compare``) × each friction variant
  (``validate.friction_variants``: radial + transverse, radial only, rescaled so that D_CG
  matches D_MD), each one engine run of the ``dpd`` length;
* a model with memory (``estimate.friction.method = "memory"``) beside its Markovian limit: the
  same potential with the Green–Kubo friction instead of the memory, run as the ``dpd`` stage
  runs (same length, seed, Δt, observables; folder ``markovian/``) and measured the same way
  (RDF error, D and its error, VACF error, pressure). Both are rows of the variants table
  (friction ``"memory"`` and ``"radial+transverse"``) and ``metrics.memory`` holds them;
* error against run time: the engine (integrator × Δt: errors of k_BT, g(r) and D against
  wall time) and the estimators (MD length used against the errors of g(r), γ and D).

Writes ``validation.json`` (metrics, tables, notes) and ``curves.h5`` (what the figures plot;
group ``cg_markovian`` the Markovian limit of a memory model, as ``cg``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import warnings
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mzdpd.errors import MzdpdError
from mzdpd.io.atomic import atomic_h5, atomic_write_json, finite_or_none
from mzdpd.pipeline.stages.common import (
    cg_start_state,
    cg_trajectory,
    load_rdf,
    md_dynamics,
    skipped_frames,
    state_point,
    subset_error,
)
from mzdpd.pipeline.stages.estimate import (
    FRICTION_FILE,
    MODEL_FILE,
    POTENTIAL_FILE,
    RDF_FILE,
    build_cg_model,
    load_potentials,
    model_route,
)

VALIDATION_FILE = "validation.json"
CURVES_FILE = "curves.h5"
#: the folder (in the validate stage's) of a memory model's Markovian-limit run
MARKOVIAN_FOLDER = "markovian"
#: friction column of the memory model's row in the variants table
MEMORY_VARIANT = "memory"
#: |Σ a τ / γ_plateau − 1| above which the validation notes that the memory's friction is not
#: the Green–Kubo plateau's
MARKOVIAN_LIMIT_TOLERANCE = 0.2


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
        if "vacf" in f and "vacf_error" in f["vacf"]:  # the CG VACF's time-block error
            out["vacf"]["vacf_error"] = f["vacf"]["vacf_error"][()]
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
    Π₀ = −dU₀/dV in kJ mol⁻¹ nm⁻³). The compressibility is :func:`compressibility_metrics`'s."""
    record = context.input_summary("model").get("pressure_correction")
    if record is None:
        return {"value": "none"}
    out = {"value": record["route"], **{k: v for k, v in record.items() if k != "route"}}
    if record["route"] == "volume":
        notes.append(
            f"pressure: the model has a volume term Pi0 = -dU0/dV = "
            f"{record['volume_pressure']:.4g} kJ/mol/nm^3 fitted to P_MD at this state point "
            "(no force; U0 is linear in V, so the model's compressibility is the pair model's)"
        )
    elif record.get("message"):
        notes.append(record["message"])
    else:
        notes.append(
            f"pressure: the model has a pressure ramp A (1 - r/r_c), A = "
            f"{record['amplitude']:.4g} kJ/mol ({record['status']})"
        )
    notes.append("pressure: the variant runs use the models without the pressure correction")
    return out


#: Contiguous blocks of frames behind the compressibility's error (fewer with fewer frames).
COMPRESSIBILITY_BLOCKS = 10
#: The compressibility's fit reaches at most this many times the box's smallest wavenumber.
FIT_Q_MAX_OVER_Q_MIN = 6.0
#: Frames read at once from a trajectory for the structure factor.
_FRAME_CHUNK = 500


def _structure_factor(path, frames: slice, q_fit: float):
    """S(q) of the beads of a CG H5MD trajectory (group ``trajectory``) over ``frames``, read
    in chunks, on the shells |q| ≤ ``q_fit``, at least the box's smallest q_min = 2π/L_max and
    at most :data:`FIT_Q_MAX_OVER_Q_MIN` q_min (a g(r) peak at r → 0 would ask for every q); its box
    must be fixed. None without frames."""
    from mzdpd.analysis.compressibility import StructureFactor
    from mzdpd.io.h5md import read_h5md

    with h5py.File(path, "r") as f:
        n_total = f["particles/trajectory/position/value"].shape[0]
    index = np.arange(n_total)[frames]
    sf = None
    for start in range(0, index.size, _FRAME_CHUNK):
        sel = index[start : start + _FRAME_CHUNK]
        tr = read_h5md(path, "trajectory", frames=slice(int(sel[0]), int(sel[-1]) + 1))
        if sf is None:
            q_min = 2.0 * math.pi / float(np.max(tr.box[0]))
            q_max = min(max(q_fit, q_min * (1.0 + 1e-9)), FIT_Q_MAX_OVER_Q_MIN * q_min)
            sf = StructureFactor(tr.box[0], q_max)
        sf.accumulate(tr.position, tr.box)
    return sf


def compressibility_metrics(
    context, frames: slice, sp: dict[str, Any], notes: list[str]
) -> dict[str, Any]:
    """κ_T of the MD (the mapped beads, ``frames`` of md/cg.h5md) and of the CG run (the dpd
    stage's trajectory) from S(q → 0) = ρ k_BT κ_T (:mod:`mzdpd.analysis.compressibility`),
    fitted over the shells |q| ≤ π/r_peak (half the main peak of S, r_peak the MD g(r)'s
    peak). Where either side's box is too small to extrapolate to q → 0, both are compared at
    the box's smallest wavevector, S(q_min)/(ρ k_BT), like for like, with a note. Keys
    ``compressibility_md``, ``compressibility_cg`` (nm³ mol kJ⁻¹), ``compressibility_rel_error``
    (|κ_CG/κ_MD − 1|) and ``compressibility`` (both estimates, what was compared, what the
    model's κ_T includes); all None, with a note, where not measured. Only for one bead type
    and one bead per molecule (a model without bonds): S(0) of beads bonded into molecules is
    not ρ k_BT κ_T."""
    from mzdpd.analysis.compressibility import MAX_EXTRAPOLATION, isothermal_compressibility
    from mzdpd.model import CGModel
    from mzdpd.validation.metrics import relative_error
    from mzdpd.validation.verdict import pm

    out: dict[str, Any] = {
        "compressibility_md": None,
        "compressibility_cg": None,
        "compressibility_rel_error": None,
        "compressibility": None,
    }
    model = CGModel.load(context.input("model") / MODEL_FILE)
    cg_path = context.input("dpd") / "trajectory.h5md"
    why = None
    if len(sp.get("bead_types", [])) != 1 or model.bond_types:
        why = (
            "the beads are of several types or bonded into molecules; S(q → 0) = ρ k_BT κ_T "
            "needs one bead per molecule of one type"
        )
    elif not cg_path.is_file():
        why = "the dpd stage stored no trajectory: set dpd.trajectory_interval"
    if why is not None:
        notes.append(f"compressibility: not measured ({why})")
        return out
    target = load_rdf(context.input("rdf") / RDF_FILE)
    r_peak = _peak(target["r"], target["g"][0, 0])["r_nm"]
    kT = float(sp["kT"])
    estimates = {}
    q_min = math.nan
    for side, path, sel in (("md", cg_trajectory(context), frames), ("cg", cg_path, slice(None))):
        try:
            sf = _structure_factor(path, sel, math.pi / r_peak)
            if sf is None or sf.n_frames < 4:
                raise ValueError("fewer than 4 frames")
            sq = sf.result(n_blocks=min(COMPRESSIBILITY_BLOCKS, sf.n_frames // 2))
            estimates[side] = isothermal_compressibility(sq, kT, float(sf.shell_q[-1]))
        except (ValueError, MzdpdError) as exc:  # e.g. an NPT trajectory: no fixed box
            notes.append(f"compressibility: not measured (the {side.upper()} trajectory: {exc})")
            return out
        q_min = float(sq.q[0])
    md, cg = estimates["md"], estimates["cg"]
    extrapolated = md.extrapolated and cg.extrapolated
    key = "kappa_T" if extrapolated else "kappa_q_min"
    value = {s: (getattr(e, key), getattr(e, f"{key}_error")) for s, e in estimates.items()}
    out["compressibility_md"] = {"value": value["md"][0], "error": value["md"][1]}
    out["compressibility_cg"] = {"value": value["cg"][0], "error": value["cg"][1]}
    out["compressibility_rel_error"] = _metric(
        relative_error(value["cg"][0], value["cg"][1], value["md"][0], value["md"][1])
    )
    volume = model.volume_pressure != 0.0
    includes = (
        "the pair model's: the volume term U₀(V) is linear in V (fitted at one state point), "
        "with no curvature to add to 1/κ_T; the route fixes P, not κ_T"
        if volume
        else "the pair model's (no volume term)"
    )
    compared = (
        "κ_T: S(q) extrapolated to q → 0"
        if extrapolated
        else "κ(q_min) = S(q_min)/(ρ k_BT): the box is too small for q → 0"
    )
    out["compressibility"] = {
        "compared": compared,
        "method": "S(q) on the box's wavevectors, 1/S = 1/S0 + B q^2 over |q| <= pi/r_peak",
        "includes": includes,
        "md": md.as_dict(),
        "cg": cg.as_dict(),
    }
    if not extrapolated:
        short = [s.upper() for s, e in estimates.items() if not e.extrapolated]
        ratios = ", ".join(
            f"{e.S_q_min / e.S0 if e.S0 > 0 else math.nan:.3g} {s.upper()}"
            for s, e in estimates.items()
        )
        notes.append(
            f"compressibility: the box (L = {2.0 * math.pi / q_min:.3g} nm, q_min = 2π/L = "
            f"{q_min:.3g} nm⁻¹) "
            f"is too small to extrapolate S(q) to q → 0 for {' and '.join(short)} "
            f"(S(q_min)/S₀ = {ratios}; trusted up to {MAX_EXTRAPOLATION:g}): both are compared "
            "at q_min, S(q_min)/(ρ k_BT), an upper bound on κ_T"
        )
    name = "κ_T" if extrapolated else "κ(q_min)"
    notes.append(
        f"compressibility: {name} MD {pm(*value['md'])}, CG {pm(*value['cg'])} nm³ mol kJ⁻¹ "
        f"(S(q) of the beads); the CG value is {includes}"
    )
    return out


def _metric(m) -> dict[str, float]:
    return {"value": float(m.value), "error": float(m.error)}


def run(context) -> dict[str, Any]:
    from mzdpd.validation.sweep import engine_sweep

    scene, sp = context.scene, state_point(context)
    val, dpd = scene.validate_, scene.dpd
    notes: list[str] = []
    kT_measured, nominal = sp.get("kT_md_measured"), sp.get("kT_nominal", sp["kT"])
    if kT_measured is not None and sp["kT"] != nominal:
        notes.append(
            f"state point: validated at the MD's measured k_BT = {kT_measured['mean']:.5g} ± "
            f"{kT_measured['error']:.2g} kJ/mol (NVE production; nominal {nominal:.5g} kJ/mol)"
        )
    target = load_rdf(context.input("rdf") / RDF_FILE)
    r, g_md, g_md_err = target["r"], target["g"][0, 0], target["g_error"][0, 0]
    r_cut = scene.estimate.cutoff
    frames = skipped_frames(context)
    # ---- the CG run of stage dpd ----------------------------------------------------------
    cg = _cg_observables(context.input("dpd"))
    # the time step the dpd stage ran at (dpd.dt, or the timestep stage's for "auto")
    dpd = dpd.model_copy(update={"dt": float(cg["summary"]["dt"])})
    cg_ps = dpd.steps * dpd.dt
    # the MD MSD over the lags of the CG MSD, so both D come from the same fit range
    md_lag_ps = float(cg["msd"]["lag_time"][-1])
    started = time.perf_counter()
    md = md_dynamics(context, frames, max_lag_ps=md_lag_ps)
    md_seconds = time.perf_counter() - started
    D_md = md["D"]
    if abs(md["D"].fit_range[1] - 0.8 * md_lag_ps) > 0.05 * md_lag_ps:
        notes.append(
            f"D_MD is fitted up to {md['D'].fit_range[1]:.3g} ps, D_CG up to "
            f"{0.8 * md_lag_ps:.3g} ps: the MD trajectory is too short for the CG lags"
        )
    notes += md_length_notes(md, sp, longer_scene(scene.source))
    summary = cg["summary"]
    notes += cg_length_notes(summary.get("diffusion_msd", {}), D_md)
    notes.append(diffusion_error_note(D_md, summary.get("diffusion_msd", {})))
    p_md = sp.get("pressure") or {"mean": math.nan, "error": math.nan}
    if md["vacf"] is None:
        notes.append("VACF: the MD trajectory holds no velocities; not compared")
    measured = _measure(cg, md, target, r_cut, p_md, notes)  # (its pressure notes follow)
    rdf_err, D_cg, diffusion_rel = measured["rdf"], measured["D_cg"], measured["D_rel"]
    vacf, p_cg, p_err = measured["vacf"], summary["pressure"], measured["p_err"]
    p_cons = measured["p_cons"]
    speed_metrics = speedup_metrics(context, sp, summary, notes)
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
    # the MD VACF, for the sweep's and the variants' VACF errors (None without MD velocities)
    reference_vacf = None
    if md["vacf"] is not None:
        reference_vacf = (
            _curve(md["vacf"], "lag_time"),
            _curve(md["vacf"], "vacf"),
            subset_error(md["vacf"].subset_vacf, md["vacf"].subset_size),
        )
    variants = val.friction_variants if scene.estimate.friction.method != "none" else ()
    memory = None
    if scene.estimate.friction.method == "memory":
        memory = _memory_side_by_side(context, cg, md, target, r_cut, p_md, notes)
        variant_rows.extend(memory.pop("rows"))
    variant_runs: dict[tuple[str, str, float], Any] = {}  # (route, friction, scale): its run
    for route in scene.estimate.routes:
        for variant in variants:
            if (
                memory is not None
                and route == memory["potential"]
                and variant == "radial+transverse"
            ):
                continue  # its Markovian-limit run above is this variant
            scale = 1.0
            base = "radial+transverse" if variant == "rescaled" else variant
            row = None
            for attempt in range(2 if variant == "rescaled" else 1):
                key = (route, base, scale)
                if key in variant_runs:
                    # the same model, seed, start and run as a variant already run (the first
                    # step of "rescaled" is "radial+transverse" at scale 1): the engine is
                    # deterministic, so its run is this one
                    result = variant_runs[key]
                else:
                    # the variants are Markovian models (the Green–Kubo friction)
                    model = build_cg_model(context, route, base, scale, memory=False)
                    result = variant_runs[key] = engine_sweep(
                        model,
                        start,
                        sp["kT"],
                        [(dpd.integrator, dpd.dt)],
                        cg_ps,
                        seed=scene.scene.seed,
                        reference_rdf=reference_rdf,
                        reference_diffusion=reference_D,
                        reference_vacf=reference_vacf,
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
        reference_vacf=reference_vacf,
        equilibration_ps=dpd.equilibration_steps * dpd.dt,
        rdf_r_max=float(target["edges"][-1]),
        **same_fit,
    )
    engine_rows = sweep.rows
    time_steps = time_step_metrics(context, sp, dpd, engine_rows, notes)

    # ---- error against run time: the estimators (MD length used) -------------------------
    estimator_rows = _estimator_rows(
        context, val.md_fractions, target, D_md, frames, md_lag_ps, md_seconds
    )

    metrics = {
        "rdf_error": _metric(rdf_err),
        "pressure_md": {"value": p_md["mean"], "error": p_md["error"]},
        "pressure_cg": {"value": p_cg["mean"], "error": p_cg["error"]},
        "pressure_cg_conservative": {"value": p_cons["mean"], "error": p_cons["error"]},
        "pressure_rel_error": _metric(p_err) if p_err is not None else None,
        "pressure_route": _pressure_route(context, notes),
        **compressibility_metrics(context, frames, sp, notes),
        "diffusion_md": {**_metric(D_md), "error_method": D_md.error_method},
        "diffusion_cg": {
            "value": D_cg.get("D", math.nan),
            "error": D_cg.get("error", math.nan),
            "error_method": D_cg.get("error_method", "particle subsets"),
        },
        "diffusion_rel_error": _metric(diffusion_rel),
        "vacf_error": _metric(vacf) if vacf is not None else None,
        **speed_metrics,
        **time_steps,
        "timescale_separation": timescale,
        # the k_BT of the CG runs and of the estimators (the MD's measured one after an NVE
        # production, see mzdpd.pipeline.md_scene.state_point_kT), and what it came from
        "kT": sp["kT"],
        "kT_md_measured": sp.get("kT_md_measured"),
        "kT_nominal": sp.get("kT_nominal", sp["kT"]),
        "error_vs_runtime": {"engine": engine_rows, "estimators": estimator_rows},
        "variants": variant_rows,
        "model_potential": _route_choice(context, route, variant_rows, notes),
    }
    metrics.update(_report_context(context, md, cg, rdf_err, vacf, notes))
    if memory is not None:
        metrics["memory"] = memory
    atomic_write_json(
        context.folder / VALIDATION_FILE, finite_or_none({"metrics": metrics, "notes": notes})
    )
    _write_curves(context, md, cg, target, curves, sweep)
    return {
        "rdf_error": rdf_err.value,
        "diffusion_rel_error": diffusion_rel.value,
        "speedup": (speed_metrics["speedup"] or {}).get("value"),
        "notes": notes,
    }


def _molecule_count(scene) -> int | None:
    """Molecules (stars) of the ``[md]`` system, for the speed-up's projection; None without."""
    md = scene.md
    if md is None:
        return None
    if md.system == "star_melt" and md.star_melt is not None:
        return int(md.star_melt.n_stars)
    if md.system == "neopentane" and md.neopentane is not None:
        return int(md.neopentane.n_molecules)
    return None


def speedup_metrics(
    context, sp: dict[str, Any], summary: dict[str, Any], notes: list[str]
) -> dict[str, Any]:
    """``speedup`` (the production stepping cost per ps of the plain MD against that of the CG
    engine at the model's Δt: :func:`~mzdpd.validation.metrics.stepping_speedup`), its parts
    (``speedup_parts``: per particle, the projection to 10⁵ molecules, the CG start-up), and
    ``stage_cpu_ratio``: the older whole-stage number (MD production CPU, mapping and writing
    included, per ps against the ``dpd`` stage's CPU per ps, compilation and observables
    included), kept only under that name. A trajectory from another engine has no MD cost:
    speedup None, with a note."""
    from mzdpd.validation.metrics import speedup, stepping_speedup

    out: dict[str, Any] = {"speedup": None, "speedup_parts": None, "stage_cpu_ratio": None}
    dpd = context.scene.dpd
    dt = summary.get("dt", dpd.dt)
    if not sp.get("md_cpu_seconds"):
        notes.append(
            "speed-up: the trajectory came from another engine, without its MD cost; not measured"
        )
        return out
    cg_simulated = (dpd.steps + dpd.equilibration_steps) * dt
    ratio = speedup(
        sp["md_cpu_seconds"],
        sp["simulated_ps"],
        context.manifests["dpd"]["cpu_seconds"],
        cg_simulated,
    )
    out["stage_cpu_ratio"] = _metric(ratio)
    plain, stepping = sp.get("md_plain_stepping"), summary.get("stepping")
    if not plain or not stepping or not stepping.get("cpu_seconds_per_ps"):
        notes.append(
            "speed-up: the MD or dpd stage predates the stepping timings; rerun them "
            "(mzdpd run SCENE --force md) for the speed-up"
        )
        return out
    metric, parts = stepping_speedup(
        plain["cpu_seconds_per_ps"],
        plain["wall_seconds_per_ps"],
        int(sp.get("n_atoms") or 0),
        stepping["cpu_seconds_per_ps"],
        stepping["wall_seconds_per_ps"],
        int(stepping["n_particles"]),
        n_molecules=_molecule_count(context.scene),
    )
    parts["md_timing"] = plain
    parts["cg_timing"] = stepping
    # the engine without samplers (the longest compiled calls), as the MD side runs: the
    # speed-up the dynamics alone gives
    cg_plain = summary.get("plain_stepping")
    parts["cg_plain_timing"] = cg_plain
    parts["plain_speedup"] = parts["plain_speedup_cg_timing_error"] = None
    if cg_plain and cg_plain.get("cpu_seconds_per_ps"):
        parts["plain_speedup"] = plain["cpu_seconds_per_ps"] / cg_plain["cpu_seconds_per_ps"]
        parts["units"]["plain_speedup"] = "1"
        sd = cg_plain.get("cpu_seconds_per_ps_sd")
        if sd is not None and math.isfinite(sd):
            # the CG side's timing scatter only: the md stage times the MD once
            parts["plain_speedup_cg_timing_error"] = (
                parts["plain_speedup"] * sd / float(cg_plain["cpu_seconds_per_ps"])
            )
            parts["units"]["plain_speedup_cg_timing_error"] = "1"
    parts["cg_startup"] = summary.get("startup")
    parts["stage_cpu_ratio"] = ratio.value
    parts["units"]["stage_cpu_ratio"] = "1"
    parts["headline"] = speedup_headline(metric.value, parts, dt, context.scene.dpd.integrator)
    out["speedup"], out["speedup_parts"] = _metric(metric), parts
    return out


def speedup_headline(value: float, parts: dict[str, Any], dt: float, integrator: str) -> str:
    """The speed-up and its parts in one line: the plain MD's and the CG engine's stepping
    CPU-s per ps at Δt, with and without the in-loop observables, the start-up apart."""
    md, cg = parts["md_cpu_seconds_per_ps"], parts["cg_cpu_seconds_per_ps"]
    line = (
        f"speed-up {value:.0f}× = plain MD stepping {md:.3g} CPU-s/ps / CG stepping {cg:.3g} "
        f"CPU-s/ps ({integrator}, Δt = {dt:g} ps, in-loop observables)"
    )
    plain = parts.get("cg_plain_timing") or {}
    if parts.get("plain_speedup"):
        error = parts.get("plain_speedup_cg_timing_error")
        spread = f" ± {error:.0f} (CG timing scatter, {plain.get('repeats', 1)} timings)"
        line += (
            f"; without observables {parts['plain_speedup']:.0f}×"
            + (spread if error is not None else "")
            + f" (CG {plain['cpu_seconds_per_ps']:.3g} CPU-s/ps)"
        )
    startup = parts.get("cg_startup") or {}
    if startup.get("cpu_seconds") is not None:
        line += (
            f"; CG start-up {startup['cpu_seconds']:.3g} CPU-s (numba cache "
            f"{startup.get('numba_cache', '?')}), not in the ratio"
        )
    return line + "; the MD timed once (benchmarks/speedup.py repeats both sides)"


def time_step_metrics(
    context, sp: dict[str, Any], dpd, engine_rows: list[dict[str, Any]], notes: list[str]
) -> dict[str, Any]:
    """``dt_cg`` (the dpd stage's time step), ``dt_md`` (the MD's; None for a trajectory from
    elsewhere), and ``recommended_dt``: :func:`~mzdpd.validation.sweep.recommend_dt` of the
    engine sweep's rows of ``dpd.integrator`` (None if the sweep has none), with the
    ``timestep`` stage's choice under ``auto`` when ``dpd.dt = "auto"``."""
    from mzdpd.pipeline.stages.timestep import auto_dt, read_choice
    from mzdpd.validation.sweep import recommend_dt

    recommended = None
    if any(row["integrator"] == dpd.integrator for row in engine_rows):
        recommended = recommend_dt(engine_rows, dpd.integrator).as_dict()
        notes.append(f"time step ({dpd.integrator}): {recommended['reason']} by the engine sweep")
        if recommended["dt"] is not None and recommended["dt"] < dpd.dt:
            notes.append(
                f"the dpd stage ran at dt = {dpd.dt:g} ps, above the sweep's recommended "
                f"{recommended['dt']:g} ps"
            )
    else:
        notes.append(
            f"time step: the engine sweep has no {dpd.integrator} runs (validate."
            "sweep_integrators); no recommendation"
        )
    if auto_dt(context.scene):
        recommended = dict(recommended or {})
        recommended["auto"] = read_choice(context.input("timestep"))
    return {"dt_cg": dpd.dt, "dt_md": sp.get("md_dt"), "recommended_dt": recommended}


def _measure(cg, md, target, r_cut, p_md, notes: list[str] | None = None) -> dict[str, Any]:
    """The headline measurements of one CG run (observables and summary of
    :func:`_cg_observables`) against the MD: RDF error, D_CG (MSD fit of the run) and
    |D_CG/D_MD − 1|, VACF error (None without MD velocities), pressure error (None without an
    MD pressure)."""
    from mzdpd.validation.metrics import rdf_error, relative_error
    from mzdpd.validation.metrics import vacf_error as vacf_error_of

    summary = cg["summary"]
    out: dict[str, Any] = {}
    out["rdf"] = rdf_error(
        target["r"],
        cg["rdf"]["g"][0, 0],
        target["g"][0, 0],
        r_cut,
        cg["rdf"]["g_error"][0, 0],
        target["g_error"][0, 0],
        r_cg=cg["rdf"]["r"],
    )
    D_md = md["D"]
    D_cg = summary.get("diffusion_msd", {})
    out["D_cg"] = D_cg
    out["D_rel"] = relative_error(
        D_cg.get("D", math.nan), D_cg.get("error"), D_md.value, D_md.error
    )
    out["vacf"] = None
    if md["vacf"] is not None:
        out["vacf"] = vacf_error_of(
            _curve(md["vacf"], "lag_time"),
            cg["vacf"]["vacf"][0] if cg["vacf"]["vacf"].ndim > 1 else cg["vacf"]["vacf"],
            _curve(md["vacf"], "vacf"),
            t_cg=cg["vacf"]["lag_time"],
            c_cg_err=cg["vacf"].get("vacf_error"),
            c_md_err=subset_error(md["vacf"].subset_vacf, md["vacf"].subset_size),
        )
    # the model's pressure is the conservative virial's (:func:`_conservative_pressure`)
    out["p_cons"], out["p_err"] = _conservative_pressure(
        summary, p_md, notes if notes is not None else []
    )
    return out


def measure_cg_run(folder, md, target, r_cut, p_md, notes: list[str] | None = None):
    """The headline measurements of the CG run in ``folder`` (the outputs of
    :func:`mzdpd.pipeline.dpd_scene.run_cg`: ``observables.h5``, ``summary.json``) against the
    MD (``md`` of :func:`~mzdpd.pipeline.stages.common.md_dynamics`, ``target`` the MD RDF,
    ``p_md`` the MD pressure), as this stage measures the ``dpd`` stage's run: ``rdf``, ``D_cg``,
    ``D_rel``, ``vacf`` (or None), ``p_cons``, ``p_err`` (or None); and ``summary``."""
    cg = _cg_observables(folder)
    return {**_measure(cg, md, target, r_cut, p_md, notes), "summary": cg["summary"]}


def _headline(measured: dict[str, Any], summary: dict[str, Any]) -> dict[str, Any]:
    """The headline keys of ``metrics`` for one run (as the top level of ``metrics`` has them)."""
    D_cg, p_cg = measured["D_cg"], summary["pressure"]
    return {
        "rdf_error": _metric(measured["rdf"]),
        "diffusion_cg": {"value": D_cg.get("D", math.nan), "error": D_cg.get("error", math.nan)},
        "diffusion_rel_error": _metric(measured["D_rel"]),
        "vacf_error": _metric(measured["vacf"]) if measured["vacf"] is not None else None,
        "pressure_cg": {"value": p_cg["mean"], "error": p_cg["error"]},
        "pressure_cg_conservative": (
            {"value": p_cons["mean"], "error": p_cons["error"]}
            if (p_cons := summary.get("pressure_conservative"))
            else None
        ),
        "pressure_rel_error": _metric(measured["p_err"]) if measured["p_err"] is not None else None,
    }


def _side_row(
    route: str, friction: str, measured: dict[str, Any], summary: dict[str, Any], kT: float
) -> dict[str, Any]:
    """A variants-table row of one of the side-by-side runs (the keys of the sweep rows it
    shares, plus the VACF error)."""
    from mzdpd.validation.metrics import relative_error

    D_cg, p_cg = measured["D_cg"], summary["pressure"]
    kT_run = summary.get("kT_kinetic", {})
    kT_err = relative_error(kT_run.get("mean", math.nan), kT_run.get("error"), kT, None)
    vacf, rdf, d_rel = measured["vacf"], measured["rdf"], measured["D_rel"]
    return {
        "potential": route,
        "friction": friction,
        "friction_scale": 1.0,
        "status": "ok",
        "integrator": summary.get("integrator"),
        "dt": summary.get("dt"),
        "steps": summary.get("steps"),
        "wall_s": summary.get("wall_time_s"),
        "kT_mean": kT_run.get("mean"),
        "kT_error": kT_err.value,
        "kT_error_err": kT_err.error,
        "pressure": p_cg["mean"],
        "pressure_err": p_cg["error"],
        "rdf_error": float(rdf.value),
        "rdf_error_err": float(rdf.error),
        "diffusion": D_cg.get("D", math.nan),
        "diffusion_err": D_cg.get("error", math.nan),
        "diffusion_rel_error": float(d_rel.value),
        "diffusion_rel_error_err": float(d_rel.error),
        "vacf_error": None if vacf is None else float(vacf.value),
        "vacf_error_err": None if vacf is None else float(vacf.error),
    }


def _memory_side_by_side(context, cg, md, target, r_cut, p_md, notes) -> dict[str, Any]:
    """``metrics.memory``: the memory model (the ``dpd`` stage's run) and its Markovian limit
    (the Green–Kubo friction, run here as the ``dpd`` stage runs), measured alike; ``rows``
    (popped by the caller) are their variants-table rows."""
    from mzdpd.model import CGModel
    from mzdpd.pipeline.dpd_scene import run_cg
    from mzdpd.pipeline.stages.dpd import cg_settings

    scene, sp = context.scene, state_point(context)
    model = CGModel.load(context.input("model") / MODEL_FILE)
    route = model_route(context)
    # the same potential as the memory model, so the same volume term Π₀ (fitted for it)
    markovian = dataclasses.replace(
        build_cg_model(context, route, memory=False), volume_pressure=model.volume_pressure
    )
    folder = context.folder / MARKOVIAN_FOLDER
    run_cg(
        markovian,
        cg_start_state(context),
        folder,
        kT=sp["kT"],
        dpd=cg_settings(context),
        seed=scene.scene.seed,
        name=f"{scene.scene.name} (Markovian limit)",
        provenance={"stage": "validate", "model": markovian.provenance, "dpd": scene.slice("dpd")},
        progress=context.progress,
        log=context.log,
    )
    cg_markov = _cg_observables(folder)
    measured = {
        MEMORY_VARIANT: _measure(cg, md, target, r_cut, p_md),
        "radial+transverse": _measure(cg_markov, md, target, r_cut, p_md),
    }
    summaries = {MEMORY_VARIANT: cg["summary"], "radial+transverse": cg_markov["summary"]}
    rows = [
        _side_row(route, name, measured[name], summaries[name], sp["kT"])
        for name in (MEMORY_VARIANT, "radial+transverse")
    ]
    mem, mk = rows
    context.log(
        f"memory model: D error {mem['diffusion_rel_error']:.3g}, VACF error "
        f"{mem['vacf_error'] if mem['vacf_error'] is not None else math.nan:.3g}; Markovian "
        f"limit: D error {mk['diffusion_rel_error']:.3g}, VACF error "
        f"{mk['vacf_error'] if mk['vacf_error'] is not None else math.nan:.3g}"
    )
    origin = model.memory.origin
    correction = context.input_summary("model").get("memory_correction")
    if origin == "reconstruction":
        notes.append(
            "memory model: a reconstruction (iterative IOMK correction of the amplitudes "
            "against the MD's VACF, estimate.memory_correction), not a first-principles kernel; "
            "a fit to the MD's dynamics, so its D error is not a prediction"
        )
    notes.append(
        f"memory model ({origin}; {model.memory.n_modes} modes, tau = "
        f"{', '.join(f'{t:.3g}' for t in model.memory.relaxation_times)} ps) against its "
        f"Markovian limit (Green–Kubo friction), same run length, seed and dt: "
        f"|D_CG/D_MD - 1| = {mem['diffusion_rel_error']:.3g} against "
        f"{mk['diffusion_rel_error']:.3g}; the memory force does not enter the engine's "
        "pressure (virial) yet"
    )
    kernel = _kernel_summary(context)
    for which, limit in kernel.get("markovian_limit", {}).items():
        ratio = limit.get("sum_a_tau_over_plateau")
        if ratio is not None and abs(ratio - 1.0) > MARKOVIAN_LIMIT_TOLERANCE:
            notes.append(
                f"memory: the friction of the memory, sum a tau ({which}), is {ratio:.3g} times "
                "the Green–Kubo plateau: the fit gives a slow tail (or a fast part) a weight the "
                "plateau does not; a tail beyond the plateau is left out with a shorter "
                "estimate.friction.fit_max_lag_ps"
            )
    return {
        "potential": route,
        "n_modes": model.memory.n_modes,
        "origin": origin,
        **({"reconstruction": correction} if correction else {}),
        "relaxation_times_ps": [float(t) for t in model.memory.relaxation_times],
        "markovian": _headline(measured["radial+transverse"], summaries["radial+transverse"]),
        "memory": _headline(measured[MEMORY_VARIANT], summaries[MEMORY_VARIANT]),
        "kernel": kernel,
        "rows": rows,
    }


def _kernel_summary(context) -> dict[str, Any]:
    """The friction stage's account of the kernel fit (modes, χ²/dof, sampling, Σ a τ)."""
    summary = context.input_summary("friction").get("memory", {})
    keep = ("chi2_reduced", "sampling", "markovian_limit", "relaxation_times_error_ps")
    return {k: summary[k] for k in keep if k in summary}


def validation_of_model(model_path) -> dict[str, Any] | None:
    """The ``metrics`` of the validation that ran ``model_path`` when it is a pipeline model
    (``RUN/model/model.h5``) whose run folder holds a finished validate stage of that very model
    (its manifest's input key of ``model`` is the model stage's key); else None."""
    from pathlib import Path

    from mzdpd.pipeline.runner import read_manifest

    model_path = Path(model_path).resolve()
    stage, run_dir = model_path.parent, model_path.parent.parent
    model_manifest = read_manifest(stage)
    validate_manifest = read_manifest(run_dir / "validate")
    if not model_manifest or not validate_manifest or stage.name != "model":
        return None
    inputs = validate_manifest.get("key_record", {}).get("inputs", {})
    if inputs.get("model") != model_manifest.get("key"):
        return None
    path = run_dir / "validate" / VALIDATION_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text()).get("metrics")


#: Relative error of D_MD above which the validation says the MD is too short for D.
D_RELATIVE_ERROR_NOTE = 0.05
#: The D agreement the project targets (issue 15): |D_CG/D_MD - 1| <= 0.05, shown at 2σ only
#: when D_MD is known to half of it.
D_TARGET = 0.05


def longer_scene(source: str) -> str | None:
    """The scene file ``<stem>_long.toml`` beside scene file ``source`` (the same scene with an
    MD long enough for D, e.g. configs/star_melt_small_long.toml), or None if there is none."""
    path = Path(source)
    longer = path.with_name(f"{path.stem}_long{path.suffix}")
    return str(longer) if path.suffix == ".toml" and longer.is_file() else None


def md_length_notes(md: dict[str, Any], sp: dict[str, Any], longer: str | None = None) -> list[str]:
    """Notes where the MD is too short for a headline quantity's error bar: D_MD of relative
    error above 5 % (too short for D) or above 2.5 % (too short to show |D_CG/D_MD − 1| ≤ 5 %
    at 2σ; both say how many times longer the MD must be, error ∝ 1/√T, and name ``longer``,
    a scene with a longer MD, if given) or from fewer than 2 independent time blocks, a
    pressure series whose blocking found no plateau."""
    notes = []
    d, blocks = md["D"], md.get("D_blocks")
    rel = abs(d.error / d.value) if d.value else math.nan
    claim = D_TARGET / 2
    need = (
        f"a {D_TARGET:.0%} D agreement needs D_MD to {claim:.1%} (2σ), about "
        f"{math.ceil((rel / claim) ** 2)} times this MD"
        + (f" ({longer} is this scene with a longer MD)" if longer else "")
        if math.isfinite(rel)
        else ""
    )
    if blocks is not None and blocks.n_blocks < 2:
        notes.append(
            f"D_MD: the MD holds {blocks.n_blocks} time block(s) of {blocks.block_ps:.3g} ps "
            f"(twice the fit's largest lag, {d.fit_range[1]:.3g} ps): too short for an error "
            "that covers a second run (the particle-subset error is given); run the MD longer"
        )
    if rel > D_RELATIVE_ERROR_NOTE:
        notes.append(
            f"D_MD = {d.value:.4g} ± {d.error:.2g} nm²/ps ({d.error_method}): relative error "
            f"{rel:.0%} > {D_RELATIVE_ERROR_NOTE:.0%}, the MD is too short "
            f"for D; compare D_CG with care or run the MD longer: {need}"
        )
    elif rel > claim:
        notes.append(
            f"D_MD = {d.value:.4g} ± {d.error:.2g} nm²/ps ({d.error_method}): relative error "
            f"{rel:.1%}, the MD is too short for a {D_TARGET:.0%} D claim: {need}"
        )
    p = sp.get("pressure") or {}
    if p.get("plateau") is False:
        notes.append(
            f"P_MD: the blocking of the MD pressure series found no plateau ({p.get('n_blocks')} "
            "blocks left): the MD is too short for the pressure's correlation time and its error "
            "is a lower bound; run the MD longer"
        )
    return notes


def cg_length_notes(d_cg: dict[str, Any], d_md) -> list[str]:
    """The CG counterpart of :func:`md_length_notes` for D (``d_cg`` the dpd summary's
    ``diffusion_msd``, ``d_md`` the :class:`~mzdpd.validation.metrics.DiffusionMetric` of the
    MD): the CG run holds fewer than 2 time blocks, or it is the limit of the D comparison (a
    relative error of D_CG above 5 % and at least D_MD's)."""
    notes: list[str] = []
    value, error = d_cg.get("D"), d_cg.get("error")
    if value is None or error is None or not math.isfinite(error):
        return notes
    blocks = d_cg.get("time_blocks")
    if blocks is not None and blocks.get("n_blocks", 0) < 2:
        notes.append(
            f"D_CG: the CG run holds {blocks.get('n_blocks', 0)} complete time block(s) of "
            f"{blocks.get('block_ps', math.nan):.3g} ps (twice the fit's largest lag): too short "
            "for an error that covers a second run (the particle-subset error is given); run "
            "the CG longer (dpd.steps)"
        )
    rel = abs(error / value) if value else math.inf
    rel_md = abs(d_md.error / d_md.value) if d_md.value else math.inf
    if rel > D_RELATIVE_ERROR_NOTE and rel >= rel_md:
        method = d_cg.get("error_method", "particle subsets")
        notes.append(
            f"D_CG = {value:.4g} ± {error:.2g} nm²/ps ({method}): relative error {rel:.0%} > "
            f"{D_RELATIVE_ERROR_NOTE:.0%} (D_MD's {rel_md:.0%}): the CG run is too short for D "
            "and the limit of the comparison; run it longer (dpd.steps)"
        )
    return notes


def diffusion_error_note(d_md, d_cg: dict[str, Any]) -> str:
    """Which error each side's D has (the D row's σ combines both)."""
    cg_method = d_cg.get("error_method", "particle subsets")
    return (
        f"D errors: MD {d_md.error_method or 'particle subsets'}; CG {cg_method} (the larger of "
        "the time-block and particle-subset errors; |D_CG/D_MD - 1| propagates both)"
    )


#: The MSD is diffusive where its local exponent d ln MSD / d ln t lies within this of 1.
DIFFUSIVE_TOLERANCE = 0.1


def _report_context(context, md, cg, rdf_err, vacf, notes: list[str]) -> dict[str, Any]:
    """What the report's verdict needs beyond the metrics: what was coarse-grained and how
    (``coarse_graining``), the noise floors of the RDF and VACF errors, and whether the MSD fit
    windows are diffusive (``diffusive_window``, with a note where not, and the statement that
    no Yeh–Hummer finite-size correction is applied)."""
    from mzdpd.analysis.diffusion import diffusive_window

    scene, sp = context.scene, state_point(context)
    dpd, est = scene.dpd, scene.estimate
    # the time step the dpd stage ran at (dpd.dt, or the timestep stage's for "auto")
    dpd = dpd.model_copy(update={"dt": float(cg["summary"].get("dt", dpd.dt))})
    md_dt = scene.md.dt if scene.md is not None else None  # None: a trajectory from elsewhere
    # the time step the dpd stage ran at (its summary; dpd.dt may be "auto")
    cg_dt = cg["summary"].get("dt", dpd.dt)
    cg_dt = float(cg_dt) if isinstance(cg_dt, int | float) else None
    mapping = scene.mapping.scheme if scene.mapping is not None else None
    coarse = {
        "n_atoms": sp.get("n_atoms"),
        "n_beads": int(sum(sp.get("bead_counts", []))),
        "bead_types": list(sp.get("bead_types", [])),
        "bead_masses_amu": list(sp.get("bead_type_masses", [])),
        "mapping": mapping,
        "box_nm": list(sp.get("box", [])),
        "md_ps": sp.get("simulated_ps"),
        "cg_sample_dt_ps": sp.get("cg_sample_dt"),
        "dt_md_ps": md_dt,
        "dt_cg_ps": cg_dt,
        "integrator": dpd.integrator,
        "cg_ps": dpd.steps * cg_dt if cg_dt else None,
        "potential": model_route(context),
        "friction": est.friction.method,
        "cutoff_nm": est.cutoff,
        "kT": sp.get("kT"),
        "temperature_md_K": (sp.get("temperature") or {}).get("mean"),
    }
    if sp.get("md_cpu_seconds") and sp.get("simulated_ps"):
        coarse["md_cpu_s_per_ps"] = sp["md_cpu_seconds"] / sp["simulated_ps"]
    if cg_dt:
        cg_simulated = (dpd.steps + dpd.equilibration_steps) * cg_dt
        coarse["cg_cpu_s_per_ps"] = context.manifests["dpd"]["cpu_seconds"] / cg_simulated
    out: dict[str, Any] = {"coarse_graining": coarse}
    out["rdf_noise_floor"] = float(rdf_err.noise_floor)
    target = load_rdf(context.input("rdf") / RDF_FILE)
    out["rdf_peak_md"] = _peak(target["r"], target["g"][0, 0])
    out["rdf_peak_cg"] = _peak(cg["rdf"]["r"], cg["rdf"]["g"][0, 0])
    if vacf is not None:
        out["vacf_noise_floor"] = float(vacf.noise_floor)
        out["vacf_t_max_ps"] = float(vacf.t_max)
        out["vacf_decay_time_md"] = _decay_time(
            _curve(md["vacf"], "lag_time"), _curve(md["vacf"], "vacf")
        )
    out["vacf_decay_time_cg"] = _decay_time(cg["vacf"]["lag_time"], _curve_1d(cg["vacf"]["vacf"]))
    windows: dict[str, Any] = {"tolerance": DIFFUSIVE_TOLERANCE}
    fit_md = tuple(md["D"].fit_range)
    fit_cg = tuple(cg["summary"].get("diffusion_msd", {}).get("fit_range_ps", fit_md))
    for side, t, y, fit in (
        ("md", _curve(md["msd"], "lag_time"), _curve(md["msd"], "msd"), fit_md),
        ("cg", cg["msd"]["lag_time"], _curve_1d(cg["msd"]["msd"]), fit_cg),
    ):
        try:
            w = diffusive_window(t, y, fit, DIFFUSIVE_TOLERANCE)
        except ValueError:
            continue
        windows[side] = w.as_dict()
        if not w.diffusive:
            notes.append(
                f"D_{side.upper()}: the MSD is not diffusive over its fit window "
                f"{w.fit_range[0]:.3g}–{w.fit_range[1]:.3g} ps (local exponent d ln MSD/d ln t "
                f"{w.local_min:.2f} to {w.local_max:.2f}, over the window {w.exponent:.2f}; "
                f"diffusive is 1 ± {DIFFUSIVE_TOLERANCE:g}): D is an apparent, window-dependent "
                "value; longer runs and lags would reach the diffusive regime"
            )
    box = coarse["box_nm"]
    windows["yeh_hummer_applied"] = False
    notes.append(
        "D_CG and D_MD are compared in the same box"
        + (f" (L = {min(box):.3g} nm)" if box else "")
        + " without the Yeh–Hummer finite-size correction ΔD = 2.837 k_BT/(6πηL): it needs the "
        "shear viscosities, which are not estimated; absolute D values carry that box-size offset"
    )
    out["diffusive_window"] = windows
    return out


def _peak(r: np.ndarray, g: np.ndarray) -> dict[str, float]:
    """The main peak of g(r): its position (nm) and height."""
    k = int(np.nanargmax(g))
    return {"r_nm": float(r[k]), "g": float(g[k])}


def _decay_time(t: np.ndarray, c: np.ndarray) -> float:
    """The first lag (ps) where C(t)/C(0) falls below 1/e (linear interpolation); NaN if never."""
    c = np.asarray(c, dtype=np.float64)
    if not c.size or c[0] == 0.0:
        return math.nan
    x = c / c[0] - math.exp(-1.0)
    below = np.flatnonzero(x < 0.0)
    if not below.size or below[0] == 0:
        return math.nan
    k = int(below[0])
    return float(t[k - 1] + (t[k] - t[k - 1]) * x[k - 1] / (x[k - 1] - x[k]))


def _curve_1d(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    return a[0] if a.ndim > 1 else a


def _estimator_rows(
    context,
    fractions,
    target,
    D_md,
    frames: slice,
    max_lag_ps: float,
    md_seconds: float | None = None,
) -> list[dict[str, Any]]:
    """Errors of g(r), γ∥ (Green–Kubo, if estimated) and D_MD from the first fraction f of the
    MD trajectory against those from all of it, with the wall time of each estimate.

    Fraction 1 is the estimate from all of it, which the ``rdf`` and ``friction`` stages and
    the validation's D_MD (``md_seconds`` its wall time) already made with the same
    parameters: its errors are 0 by definition, and its times are those of the stages (wall
    seconds of their manifests), not of a second, identical estimate."""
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
        if n == n_used and md_seconds is not None:
            rows.append(_full_estimator_row(context, row, D_md, gamma_full, md_seconds))
            continue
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


def _full_estimator_row(
    context, row: dict[str, Any], D_md, gamma_full: float | None, md_seconds: float
) -> dict[str, Any]:
    """The row of fraction 1 of :func:`_estimator_rows`: the stages' own estimates."""
    rdf_seconds = context.manifests.get("rdf", {}).get("wall_seconds", math.nan)
    row.update(rdf_error=0.0, rdf_s=float(rdf_seconds))
    row.update(diffusion_md=D_md.value, diffusion_rel_error=0.0, diffusion_s=md_seconds)
    row["friction_parallel_max"] = row["friction_parallel_rel_error"] = math.nan
    row["friction_s"] = math.nan
    if gamma_full is not None:
        friction_seconds = context.manifests.get("friction", {}).get("wall_seconds", math.nan)
        row.update(
            friction_parallel_max=gamma_full,
            friction_parallel_rel_error=0.0,
            friction_s=float(friction_seconds),
        )
    context.log(
        f"MD fraction 1: the estimates of stages rdf, friction and D_MD "
        f"(rdf {row['rdf_s']:.3g} s, D {row['diffusion_s']:.3g} s, friction "
        f"{row['friction_s']:.3g} s)"
    )
    return row


def _write_curves(context, md, cg, target, curves, sweep) -> None:
    with atomic_h5(context.folder / CURVES_FILE) as f:
        g = f.create_group("md")
        g["r"], g["g"], g["g_error"] = target["r"], target["g"][0, 0], target["g_error"][0, 0]
        g["msd_t"], g["msd"] = _curve(md["msd"], "lag_time"), _curve(md["msd"], "msd")
        msd_err = subset_error(md["msd"].subset_msd, md["msd"].subset_size)
        if msd_err is not None:
            g["msd_error"] = msd_err
        if md["vacf"] is not None:
            g["vacf_t"], g["vacf"] = _curve(md["vacf"], "lag_time"), _curve(md["vacf"], "vacf")
            vacf_err = subset_error(md["vacf"].subset_vacf, md["vacf"].subset_size)
            if vacf_err is not None:
                g["vacf_error"] = vacf_err
        g.attrs["diffusion_fit_range_ps"] = list(md["D"].fit_range)
        runs = [("cg", cg)]
        markovian = context.folder / MARKOVIAN_FOLDER
        if (markovian / "observables.h5").is_file():
            # a memory model's Markovian limit, measured as the model's run (group "cg")
            runs.append(("cg_markovian", _cg_observables(markovian)))
        for group, run in runs:
            g = f.create_group(group)
            g["r"], g["g"] = run["rdf"]["r"], run["rdf"]["g"][0, 0]
            g["g_error"] = run["rdf"]["g_error"][0, 0]
            for name in ("msd", "vacf"):
                data = run[name][name]
                g[f"{name}_t"], g[name] = run[name]["lag_time"], data[0] if data.ndim > 1 else data
            fit = run["summary"].get("diffusion_msd", {}).get("fit_range_ps")
            if fit is not None:
                g.attrs["diffusion_fit_range_ps"] = list(fit)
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
