"""Estimator stages (docs/design.md §5): ``rdf`` (the target), ``bi``, ``fm`` and ``ibi`` (the
conservative potentials), ``friction`` (Green–Kubo γ∥, γ⊥; with ``method = "memory"`` also the
pair memory kernel and its exponential modes), ``model`` (the CG model the engine runs) and
``potential`` (workflow ``static``: the potentials without friction)."""

from __future__ import annotations

import json
import math
import warnings
from typing import Any

import numpy as np

from mzdpd.estimators import EstimatorError
from mzdpd.io.atomic import atomic_h5
from mzdpd.pipeline.stages.common import (
    cg_start_state,
    cg_trajectory,
    load_friction_terms,
    load_potentials,
    load_rdf,
    save_friction_fits,
    save_potentials,
    save_rdf,
    skipped_frames,
    state_point,
    type_pairs,
)

RDF_FILE = "rdf.h5"
POTENTIAL_FILE = "potential.h5"
FRICTION_FILE = "friction.h5"
MEMORY_KERNEL_FILE = "memory_kernel.h5"
MODEL_FILE = "model.h5"


def _collect(caught: list[warnings.WarningMessage], context) -> list[str]:
    out = []
    for w in caught:
        text = str(w.message)
        out.append(text)
        context.log(f"warning: {text}")
    return out


def _rdf_range(context) -> float:
    est = context.scene.estimate
    box = state_point(context)["box"]
    return est.rdf.r_max or min(1.5 * est.cutoff, 0.49 * min(box))


def run_rdf(context) -> dict[str, Any]:
    """Target RDF of each bead-type pair, with block errors."""
    from mzdpd.estimators import rdf_from_h5md

    est = context.scene.estimate
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rdf = rdf_from_h5md(
            cg_trajectory(context),
            _rdf_range(context),
            est.rdf.bins,
            frames=skipped_frames(context),
            n_blocks=est.rdf.blocks,
        )
    save_rdf(context.folder / RDF_FILE, rdf, {"stage": "rdf"})
    return {
        "frames": rdf.n_frames,
        "r_max": float(rdf.edges[-1]),
        "warnings": _collect(caught, context),
    }


def _target(context) -> dict[str, Any]:
    return load_rdf(context.input("rdf") / RDF_FILE)


def run_bi(context) -> dict[str, Any]:
    """Boltzmann inversion U = −k_BT ln g with a finite repulsive core, per type pair."""
    from mzdpd.estimators import boltzmann_inversion

    rdf, kT, cutoff = _target(context), state_point(context)["kT"], context.scene.estimate.cutoff
    names = rdf["type_names"]
    tables, checks = {}, {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for i, j in type_pairs(names):
            table = boltzmann_inversion(
                rdf["r"], rdf["g"][i, j], rdf["g_error"][i, j], kT, cutoff=cutoff
            )
            tables[(names[i], names[j])] = table
            checks[f"{names[i]}-{names[j]}"] = table.g_at_cutoff
    save_potentials(context.folder / POTENTIAL_FILE, tables, route="bi", kT=kT)
    return {"g_at_cutoff": checks, "warnings": _collect(caught, context)}


def run_fm(context) -> dict[str, Any]:
    """Force matching (MS-CG) of the mapped bead forces."""
    from mzdpd.estimators import force_matching_from_h5md

    est = context.scene.estimate
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = force_matching_from_h5md(
            cg_trajectory(context),
            est.cutoff,
            est.fm.knots,
            r_min=est.fm.r_min,
            smoothing=est.fm.smoothing,
            frames=skipped_frames(context),
        )
    tables = {(p.type_a, p.type_b): p.table for p in result.pairs}
    save_potentials(context.folder / POTENTIAL_FILE, tables, route="fm")
    return {
        "frames": result.n_frames,
        "force_rms": result.force_rms,
        "residual_rms": result.residual_rms,
        "warnings": _collect(caught, context),
    }


def run_ibi(context) -> dict[str, Any]:
    """Iterative Boltzmann inversion with the built-in engine, from the BI potential, every
    type pair at once (one engine run per iteration); resumes from its iterations."""
    from mzdpd.estimators import IterativeBoltzmannInversion
    from mzdpd.model import WeightFriction

    scene, sp, rdf = context.scene, state_point(context), _target(context)
    ibi, names = scene.estimate.ibi, rdf["type_names"]
    pressure = sp.get("pressure") or {}
    estimator = IterativeBoltzmannInversion(
        rdf["r"],
        rdf["g"] if len(names) > 1 else rdf["g"][0, 0],
        rdf["g_error"] if len(names) > 1 else rdf["g_error"][0, 0],
        sp["kT"],
        scene.estimate.cutoff,
        bead_type=tuple(names) if len(names) > 1 else names[0],
        mass=tuple(sp["bead_type_masses"]) if len(names) > 1 else sp["bead_type_masses"][0],
        friction=WeightFriction(ibi.friction_parallel),
        alpha=ibi.alpha,
        max_iterations=ibi.max_iterations,
        max_production_steps=ibi.max_steps,
        max_total_steps=ibi.max_total_steps,
        pressure_target=pressure.get("mean") if ibi.pressure_correction else None,
        smooth_window=ibi.smooth_window,
        dt=ibi.dt,
        equilibration_steps=ibi.equilibration_steps,
        production_steps=ibi.steps,
        seed=scene.scene.seed,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = estimator.run(
            cg_start_state(context), checkpoint_dir=context.folder / "iterations"
        )
    tables = {
        (pair.type_a, pair.type_b): table
        for pair, table in zip(result.interactions, result.tables, strict=True)
    }
    save_potentials(
        context.folder / POTENTIAL_FILE,
        tables,
        route="ibi",
        status=result.status,
        errors=result.errors.tolist(),
    )
    with atomic_h5(context.folder / "iterations.h5") as f:
        f["error"] = result.errors
        f["error_noise"] = np.array([it.error_noise for it in result.iterations])
        f["error_sigma"] = np.array(
            [h.aggregate_sigma for h in estimator.history(result.iterations)]
        )
        f["production_steps"] = np.array([it.production_steps for it in result.iterations])
        f["pressure"] = np.array([it.pressure for it in result.iterations])
        f["pressure"].attrs["unit"] = "kJ mol-1 nm-3"
        for a, b in tables:
            g = f.create_group(f"{a}-{b}")
            records = [it.pair(a, b) for it in result.iterations]
            g["r"] = records[0].r
            g["r"].attrs["unit"] = "nm"
            g["rdf_g"] = np.stack([rec.rdf_g for rec in records])
            g["potential"] = np.stack([rec.potential for rec in records])
            g["potential"].attrs["unit"] = "kJ mol-1"
            g["error"] = np.array([rec.error for rec in records])
    return {
        "iterations": len(result.iterations),
        "status": result.status,
        "best_iteration": result.best_index,
        "rdf_error": float(result.best.error),
        "noise": float(result.best.error_noise),
        "warnings": _collect(caught, context),
    }


def run_friction(context) -> dict[str, Any]:
    """Green–Kubo γ∥(r), γ⊥(r) from the bead pair forces, and the time-scale separation."""
    from mzdpd.estimators import friction_from_h5md, timescale_separation

    scene, sp = context.scene, state_point(context)
    fr = scene.estimate.friction
    if len(sp["bead_types"]) != 1:
        raise EstimatorError(
            f"estimate.friction.method = {fr.method}: the Green–Kubo stage handles one bead "
            f"type, this trajectory has {len(sp['bead_types'])}; give the friction instead"
        )
    max_lag = max(2, round(fr.max_lag_ps / sp["cg_sample_dt"]))
    frames = skipped_frames(context)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = friction_from_h5md(
            cg_trajectory(context),
            scene.estimate.cutoff,
            sp["kT"],
            n_bins=fr.bins,
            max_lag=max_lag,
            frames=frames,
            fit=fr.fit,
            plateau=fr.plateau,
        )
        separation = timescale_separation(
            cg_trajectory(context), frames=frames, max_lag=max_lag, warn=True
        )
        memory = _memory_kernel(context, max_lag, frames) if fr.method == "memory" else None
    if result.fit_parallel is None:
        raise EstimatorError(
            "Green–Kubo friction: too few distance bins reached their plateau for a fit of "
            "friction_parallel; use a longer MD run, fewer estimate.friction.bins, a longer "
            'estimate.friction.max_lag_ps or estimate.friction.plateau = "knee"'
        )
    with atomic_h5(context.folder / FRICTION_FILE) as f:
        for name, unit in (
            ("r", "nm"),
            ("friction_parallel", "amu ps-1"),
            ("friction_parallel_error", "amu ps-1"),
            ("friction_perpendicular", "amu ps-1"),
            ("friction_perpendicular_error", "amu ps-1"),
            ("plateau_time_parallel", "ps"),
            ("plateau_time_perpendicular", "ps"),
            ("n_origins", "1"),
        ):
            f[name] = np.asarray(getattr(result, name))
            f[name].attrs["unit"] = unit
        # the running integrals I(K) per bin and the normalised force and velocity ACFs behind
        # the plateaus and tau_F / tau_v, for the report's figure
        for name, unit in (
            ("lag_time", "ps"),
            ("running_parallel", "amu ps-1"),
            ("running_parallel_error", "amu ps-1"),
            ("running_perpendicular", "amu ps-1"),
            ("running_perpendicular_error", "amu ps-1"),
        ):
            f[name] = np.asarray(getattr(result, name))
            f[name].attrs["unit"] = unit
        for name in ("lag_time", "force_acf", "velocity_acf"):
            f[f"timescale/{name}"] = np.asarray(getattr(separation, name))
            f[f"timescale/{name}"].attrs["unit"] = "ps" if name == "lag_time" else "1"
        save_friction_fits(f, scene.estimate.cutoff, result.fit_parallel, result.fit_perpendicular)
        f.attrs["tau_force_ps"] = separation.tau_force
        f.attrs["tau_velocity_ps"] = separation.tau_velocity
        f.attrs["timescale_ratio"] = separation.ratio
        f.attrs["separated"] = bool(separation.separated)
        f.attrs["warnings"] = json.dumps(list(result.warnings) + list(separation.warnings))
    fits = {}
    for which in ("parallel", "perpendicular"):
        fit = getattr(result, f"fit_{which}")
        if fit is not None:
            fits[which] = {
                "gamma0": fit.gamma0,
                "gamma0_error": fit.gamma0_error,
                "exponent": fit.exponent,
                "exponent_error": fit.exponent_error,
                "chi2_reduced": fit.chi2_reduced,
            }
    out = {
        "fits": fits,
        "timescale_ratio": separation.ratio,
        "tau_force_ps": separation.tau_force,
        "tau_velocity_ps": separation.tau_velocity,
        "separated": bool(separation.separated),
        "warnings": _collect(caught, context),
    }
    if memory is not None:
        from mzdpd.estimators.memory_kernel import write_memory_kernel

        write_memory_kernel(memory, context.folder / MEMORY_KERNEL_FILE)
        out["memory"] = memory_summary(memory)
        m = out["memory"]
        sampling = "resolved" if m["sampling"]["resolved"] else "too coarse"
        context.log(
            f"memory kernel: {m['n_modes']} mode(s), tau = "
            f"{', '.join(f'{t:.3g}' for t in m['relaxation_times_ps'])} ps, chi2/dof "
            f"{m['chi2_reduced']:.3g}; sampling {sampling}"
            f" (dt_s = {m['sampling']['sample_dt_ps']:.3g} ps, tau_F = "
            f"{m['sampling']['tau_force_ps']:.3g} ps)"
        )
    return out


def _memory_kernel(context, max_lag: int, frames):
    """``method = "memory"``: the pair memory kernel K∥(r, t), K⊥(r, t) of the mapped pair
    forces over the Green–Kubo lags, with its exponential fit (``modes``: "auto" tries up to
    ``AUTO_MEMORY_MODES``; a number n up to n, the fit's selection rule choosing)."""
    from mzdpd.config.schema import AUTO_MEMORY_MODES
    from mzdpd.estimators.memory_kernel import PairMemoryKernel

    scene, sp = context.scene, state_point(context)
    fr = scene.estimate.friction
    fit_max_lag = None
    if fr.fit_max_lag_ps is not None:
        fit_max_lag = min(max_lag, max(1, round(fr.fit_max_lag_ps / sp["cg_sample_dt"])))
    estimator = PairMemoryKernel(
        scene.estimate.cutoff,
        fr.bins,
        sp["kT"],
        max_lag,
        max_modes=AUTO_MEMORY_MODES if fr.modes == "auto" else int(fr.modes),
        fit_max_lag=fit_max_lag,
        plateau=fr.plateau,
    )
    result = estimator.compute(cg_trajectory(context), frames=frames)
    if result.fit is None:
        raise EstimatorError(
            'estimate.friction.method = "memory": the memory kernel could not be fitted by '
            f"positive exponential modes ({'; '.join(result.warnings) or 'no data'}); use a "
            'longer MD run, fewer estimate.friction.bins, or method = "green_kubo"'
        )
    return result


def memory_summary(result) -> dict[str, Any]:
    """What the friction stage reports of a :class:`PairMemoryKernelResult`: the modes (n, τ_k
    with errors, χ²/dof, the selection), the sampling check, and the Markovian limit Σ a τ
    against the Green–Kubo plateau γ (bins where a plateau was reached): the ratio of their
    sums over those bins and the largest |Σ a τ − γ| in combined errors."""
    fit = result.fit
    out: dict[str, Any] = {
        "n_modes": fit.n_modes,
        "relaxation_times_ps": [float(t) for t in fit.tau],
        "relaxation_times_error_ps": [float(t) for t in fit.tau_error],
        "chi2_reduced": float(fit.chi2_reduced),
        "candidate_chi2_reduced": [float(x) for x in fit.candidate_chi2_reduced],
        "selection_rule": fit.selection_rule,
        "fit_lags": int(fit.fit_lags),
        "sampling": {
            "sample_dt_ps": float(result.sample_dt),
            "tau_force_ps": float(result.tau_force),
            "resolved": bool(result.sampling_resolved),
            "rule": "sample_dt <= tau_F / 5",
        },
        "warnings": list(result.warnings),
    }
    limit = {}
    for which in ("parallel", "perpendicular"):
        mk = np.asarray(getattr(fit, f"markovian_{which}"), dtype=np.float64)
        mk_err = np.asarray(getattr(fit, f"markovian_{which}_error"), dtype=np.float64)
        gk = np.asarray(getattr(result, f"friction_{which}"), dtype=np.float64)
        gk_err = np.asarray(getattr(result, f"friction_{which}_error"), dtype=np.float64)
        ok = np.isfinite(mk) & np.isfinite(gk)
        entry: dict[str, Any] = {"bins_compared": int(ok.sum())}
        if ok.any():
            comb = np.hypot(np.where(np.isfinite(gk_err), gk_err, 0.0), np.nan_to_num(mk_err))
            with np.errstate(divide="ignore", invalid="ignore"):
                dev = np.abs(mk - gk) / comb
            entry["sum_a_tau_over_plateau"] = float(mk[ok].sum() / gk[ok].sum())
            entry["max_deviation_sigma"] = float(np.nanmax(np.where(ok, dev, np.nan)))
            entry["sum_a_tau_max"] = float(np.nanmax(mk[ok]))
            entry["plateau_max"] = float(np.nanmax(gk[ok]))
        limit[which] = entry
    out["markovian_limit"] = limit
    return out


def friction_source(context):
    """The friction of the model as :func:`~mzdpd.estimators.assemble.assemble_model` takes
    it: the Green–Kubo fits as the friction stage estimated them (weight-form parameters, or a
    spline's table on [0, r_c]), the given weight-form values, or None."""
    from mzdpd.estimators.assemble import PairFriction
    from mzdpd.model import WeightFriction

    fr = context.scene.estimate.friction
    if fr.method == "none":
        return None
    if fr.method == "given":
        return PairFriction(
            WeightFriction(fr.friction_parallel) if fr.friction_parallel else None,
            WeightFriction(fr.friction_perpendicular) if fr.friction_perpendicular else None,
        )
    return PairFriction(*load_friction_terms(context.input("friction") / FRICTION_FILE))


def model_memory(context):
    """The :class:`~mzdpd.model.MemoryModes` of ``method = "memory"`` from the friction stage's
    ``memory_kernel.h5`` (:func:`~mzdpd.estimators.assemble.memory_modes_from_fit`), or None."""
    if context.scene.estimate.friction.method != "memory":
        return None
    from mzdpd.estimators.assemble import memory_modes_from_fit
    from mzdpd.estimators.memory_kernel import read_memory_kernel

    kernel = read_memory_kernel(context.input("friction") / MEMORY_KERNEL_FILE)
    (bead_type,) = state_point(context)["bead_types"]  # the friction stage has one bead type
    return memory_modes_from_fit(
        kernel.fit, bead_type, bead_type, context.scene.estimate.cutoff, radii=kernel.r_mean
    )


def build_cg_model(
    context,
    route: str,
    variant: str = "radial+transverse",
    scale: float = 1.0,
    *,
    memory: bool | None = None,
):
    """The :class:`~mzdpd.model.CGModel` of potential ``route`` and a friction variant
    (``"radial"`` drops γ⊥, ``scale`` multiplies both), with its provenance.

    ``memory`` (default: ``method = "memory"``) gives the model the memory modes of the
    friction stage instead of the Markovian Green–Kubo friction: the memory carries the whole
    friction (docs/design.md §11; :mod:`mzdpd.estimators.assemble`), so the variant and scale
    apply to the Markovian model only. ``memory=False`` is that Markovian model (the Green–Kubo
    friction of the same stage)."""
    from mzdpd.estimators.assemble import assemble_model

    sp = state_point(context)
    scene = context.scene
    est = scene.slice("estimate")
    with_memory = scene.estimate.friction.method == "memory" if memory is None else memory
    modes = model_memory(context) if with_memory else None
    if with_memory and modes is None:
        raise EstimatorError('a memory model needs estimate.friction.method = "memory"')
    return assemble_model(
        load_potentials(context.input(route) / POTENTIAL_FILE),
        sp["bead_type_masses"],
        bead_types=sp["bead_types"],
        friction=None if modes is not None else friction_source(context),
        memory=modes,
        variant=variant,
        friction_scale=scale,
        estimator_settings={
            "potential": route,
            **{k: est[k] for k in (route, "friction", "rdf") if k in est},
        },
        provenance={
            "scene": str(scene.source),
            "seed": scene.scene.seed,
            "kT": sp["kT"],
            "cache_keys": {name: m.get("key") for name, m in context.manifests.items()},
            # what the friction stage estimated: the weight-form parameters with their errors
            **(
                {"friction_estimate": context.input_summary("friction").get("fits", {})}
                if "friction" in context.inputs
                else {}
            ),
        },
    )


SELECTION_FILE = "route_selection.json"


def choose_route(candidates: list[dict[str, Any]]) -> tuple[str, str]:
    """The route of the lowest RDF error among ``candidates`` (dicts with ``potential``,
    ``rdf_error``, ``rdf_error_err``, ``diffusion_rel_error``; unstable runs have NaN errors and
    never win while another is stable), ties broken by the D error: every route whose RDF error
    is within √(σ_i² + σ_best²) of the lowest is tied, and the tied one with the smallest
    |D_CG/D_MD − 1| wins (a NaN D error counts as the largest). Returns (route, reason)."""

    def finite(x: Any) -> float:
        x = float(x) if x is not None else math.nan
        return x if math.isfinite(x) else math.inf

    stable = [c for c in candidates if math.isfinite(finite(c["rdf_error"]))]
    if not stable:
        raise EstimatorError(
            'estimate.potential = "best": every candidate route blew up in its selection run '
            f"({[c['potential'] for c in candidates]}); name a route or lower dpd.dt"
        )
    best = min(stable, key=lambda c: finite(c["rdf_error"]))
    s_best = finite(best.get("rdf_error_err")) if best.get("rdf_error_err") is not None else 0.0
    tied = []
    for c in stable:
        s_c = c.get("rdf_error_err") or 0.0
        if finite(c["rdf_error"]) - finite(best["rdf_error"]) <= math.hypot(s_best, s_c):
            tied.append(c)
    winner = min(tied, key=lambda c: (finite(c.get("diffusion_rel_error")), finite(c["rdf_error"])))
    others = [c for c in stable if c is not winner]
    if not others:
        return winner["potential"], f"{winner['potential']}: the only stable candidate"
    runner = min(others, key=lambda c: finite(c["rdf_error"]))
    if len(tied) > 1:
        names = ", ".join(c["potential"] for c in tied)
        reason = (
            f"{winner['potential']}: RDF errors of {names} tied within their uncertainties "
            f"(lowest {finite(best['rdf_error']):.3g}); the lowest D error "
            f"{finite(winner.get('diffusion_rel_error')):.3g} decides"
        )
    else:
        reason = (
            f"{winner['potential']}: RDF error {finite(winner['rdf_error']):.3g} ± "
            f"{s_best:.2g}, lower than {runner['potential']} "
            f"({finite(runner['rdf_error']):.3g} ± {runner.get('rdf_error_err') or 0.0:.2g}) by "
            f"{finite(runner['rdf_error']) - finite(winner['rdf_error']):.3g}"
        )
    return winner["potential"], reason


def select_route(context) -> dict[str, Any]:
    """``estimate.potential = "best"``: one short engine run per candidate of
    ``estimate.compare`` (its potential with the radial + transverse friction, Shardlow with
    Δt = ``estimate.select_dt``, ``estimate.select_ps`` of production after a tenth of that of
    equilibration, from the last mapped MD frame) against the target
    RDF and the MD diffusion coefficient; :func:`choose_route` picks the model's route. Writes
    ``route_selection.json`` and returns its content."""
    from mzdpd.io.atomic import atomic_write_json, finite_or_none
    from mzdpd.pipeline.stages.common import md_dynamics
    from mzdpd.validation.sweep import engine_sweep

    scene, sp = context.scene, state_point(context)
    est = scene.estimate
    target = load_rdf(context.input("rdf") / RDF_FILE)
    max_lag = est.select_ps / 4.0
    d_md = md_dynamics(context, skipped_frames(context), max_lag_ps=max_lag)["D"]
    start = cg_start_state(context)
    rows = []
    for route in est.routes:
        result = engine_sweep(
            # the Markovian model (Green–Kubo friction): the choice is about the structure
            build_cg_model(context, route, memory=False),
            start,
            sp["kT"],
            [("shardlow", est.select_dt)],
            est.select_ps,
            seed=scene.scene.seed,
            reference_rdf=(target["r"], target["g"], target["g_error"]),
            reference_diffusion=(d_md.value, d_md.error),
            equilibration_ps=0.1 * est.select_ps,
            rdf_r_max=float(target["edges"][-1]),
            max_lag_ps=max_lag,
            fit_range=tuple(d_md.fit_range),
        )
        row = result.rows[0]
        rows.append(
            {
                "potential": route,
                **{
                    k: row.get(k)
                    for k in (
                        "status",
                        "rdf_error",
                        "rdf_error_err",
                        "diffusion",
                        "diffusion_err",
                        "diffusion_rel_error",
                        "diffusion_rel_error_err",
                        "simulated_ps",
                        "wall_s",
                    )
                },
            }
        )
        context.log(
            f"selection run {route}: rdf_error {row['rdf_error']:.3g}, D error "
            f"{row.get('diffusion_rel_error', math.nan):.3g}"
        )
    winner, reason = choose_route(rows)
    out = {
        "winner": winner,
        "reason": reason,
        "select_ps": est.select_ps,
        "diffusion_md": {"value": d_md.value, "error": d_md.error},
        "candidates": rows,
    }
    atomic_write_json(context.folder / SELECTION_FILE, finite_or_none(out))
    return out


def run_model(context) -> dict[str, Any]:
    """The CG model: the chosen potential (``best``: the winner of :func:`select_route`) and
    the friction, with provenance."""
    route = context.scene.estimate.potential
    out: dict[str, Any] = {}
    if route == "best":
        selection = select_route(context)
        route = selection["winner"]
        out["selection"] = {k: selection[k] for k in ("winner", "reason", "candidates")}
        context.log(f"best route: {selection['reason']}")
    model = build_cg_model(context, route)
    if model.memory is not None and context.scene.estimate.memory_correction.iterations > 0:
        model, correction = correct_memory(context, model, route)
        out["memory_correction"] = correction
    model, pressure = correct_pressure(context, model)
    if pressure is not None:
        out["pressure_correction"] = pressure
    model.save(context.folder / MODEL_FILE)
    if model.memory is not None:
        out["memory"] = {
            "n_modes": model.memory.n_modes,
            "origin": model.memory.origin,
            "relaxation_times_ps": [float(t) for t in model.memory.relaxation_times],
            "markovian_friction": "none: the memory carries the whole friction",
        }
    return {"potential": route, "friction": context.scene.estimate.friction.method, **out}


PRESSURE_FILE = "pressure_matching.json"
MEMORY_CORRECTION_FILE = "memory_correction.json"


def correct_memory(context, model, route: str):
    """``[estimate.memory_correction] iterations = k`` (with ``method = "memory"``): the
    iterative memory reconstruction of :mod:`mzdpd.estimators.memory_correction` (IOMK updates
    of the mode amplitudes from CG runs of the model against the MD's VACF and D, on the time
    grid the kernel was fitted on). It runs here, not in the friction stage, because it needs
    the model's potential (chosen here for ``potential = "best"``). Writes the history to
    ``memory_correction.json`` (a file of this stage's manifest) and returns the model with the
    chosen iteration's memory (origin ``"reconstruction"``, also in its provenance) and the
    summary for the manifest (the history without the amplitudes)."""
    import dataclasses

    from mzdpd.estimators.memory_correction import MemoryCorrection, TargetDynamics
    from mzdpd.estimators.memory_kernel import read_memory_kernel
    from mzdpd.io.atomic import atomic_write_json, finite_or_none
    from mzdpd.pipeline.stages.common import md_dynamics, subset_error
    from mzdpd.validation.metrics import vacf_error

    scene, sp = context.scene, state_point(context)
    mc = scene.estimate.memory_correction
    md = md_dynamics(context, skipped_frames(context), max_lag_ps=mc.ps / 5.0)
    vacf = md["vacf"]
    if vacf is None:
        raise EstimatorError(
            "estimate.memory_correction.iterations needs the MD velocities (the VACF), and "
            "this trajectory has none: set it to 0"
        )
    c_md, t_md = np.asarray(vacf.vacf), np.asarray(vacf.lag_time)
    c_md_err = subset_error(vacf.subset_vacf, vacf.subset_size)

    def vacf_metric(t, c, t_cg, c_cg):
        m = vacf_error(t, c_cg, c, t_cg=t_cg, c_md_err=c_md_err)
        return float(m.value), float(m.error), float(m.noise_floor)

    kernel = read_memory_kernel(context.input("friction") / MEMORY_KERNEL_FILE)
    grid = np.asarray(kernel.lag_time[: kernel.fit.fit_lags], dtype=np.float64)
    d = md["D"]
    correction = MemoryCorrection(
        TargetDynamics(t_md, c_md, float(d.value), float(d.error), tuple(d.fit_range)),
        sp["kT"],
        iterations=mc.iterations,
        time_grid=grid,
        cutoff=scene.estimate.cutoff,
        dt=mc.dt,
        production_ps=mc.ps,
        equilibration_ps=0.1 * mc.ps,
        max_lag_ps=mc.ps / 5.0,
        seed=scene.scene.seed,
        vacf_error=vacf_metric,
    )
    # the Markovian limit (the Green–Kubo friction of the same stage), measured alike
    markovian = build_cg_model(context, route, memory=False)
    result = correction.run(model, cg_start_state(context), log=context.log, baseline=markovian)
    record = result.record(scene.estimate.cutoff)
    record["diffusion_md"] = {"value": float(d.value), "error": float(d.error)}
    record["vacf_error_note"] = "the validation's VACF error (L1 of C/C(0) over its decay)"
    atomic_write_json(context.folder / MEMORY_CORRECTION_FILE, finite_or_none(record))
    context.log(
        f"memory correction: {result.status}, iteration {result.chosen} of "
        f"{len(result.iterations) - 1} kept (origin {result.memory.origin})"
    )
    corrected = dataclasses.replace(
        model,
        memory=result.memory,
        provenance={
            **model.provenance,
            "memory_origin": result.memory.origin,
            "memory_correction": {k: v for k, v in record.items() if k != "iterations"},
        },
    )
    summary = {k: v for k, v in record.items() if k not in ("iterations", "time_grid_ps")}
    summary["history"] = [
        {k: v for k, v in row.items() if k not in ("amplitudes", "factor")}
        for row in record["iterations"]
    ]
    return corrected, summary


def correct_pressure(context, model):
    """``[estimate.pressure]``: the model with its pressure correction toward the MD pressure
    (route ``ramp`` or ``volume``, :mod:`mzdpd.estimators.ibi.pressure_matching`), recorded in
    the model's provenance (``pressure_correction``) and in ``pressure_matching.json``; the
    model unchanged and None for route ``none``."""
    import dataclasses

    from mzdpd.estimators.ibi.pressure_matching import match_pressure_ramp, measure_model
    from mzdpd.io.atomic import atomic_write_json, finite_or_none

    cfg = context.scene.estimate.pressure
    if cfg.route == "none":
        return model, None
    sp = state_point(context)
    p_md = (sp.get("pressure") or {}).get("mean")
    if p_md is None or not math.isfinite(p_md) or p_md == 0.0:
        raise EstimatorError(
            f'estimate.pressure.route = "{cfg.route}" needs the MD pressure, and this '
            "trajectory has none: give trajectory.pressure or set estimate.pressure.route = none"
        )
    target = load_rdf(context.input("rdf") / RDF_FILE)
    start = cg_start_state(context)
    runs = {"dt": cfg.dt, "equilibration_steps": cfg.equilibration_steps}
    seed = context.scene.scene.seed
    if cfg.route == "ramp":
        result = match_pressure_ramp(
            model,
            start,
            sp["kT"],
            p_md,
            target["r"],
            target["g"],
            target["g_error"],
            iterations=cfg.iterations,
            tolerance=cfg.tolerance,
            restore_structure=cfg.restore_structure,
            relaxation=cfg.relaxation,
            production_steps=cfg.steps,
            seed=seed,
            log=context.log,
            **runs,
        )
        best = result.steps[result.best]
        if result.message is not None:
            context.log(f"warning: {result.message}")
        record = {
            "route": "ramp",
            "status": result.status,
            "message": result.message,
            "amplitude": result.amplitude,
            "amplitude_unit": "kJ mol-1",
            "best_step": result.best,
            "pressure_md": p_md,
            "pressure_cg": best.pressure,
            "pressure_cg_error": best.pressure_error,
            "rdf_error": best.rdf_error,
            "rdf_noise": best.rdf_noise,
            "steps": [dataclasses.asdict(s) for s in result.steps],
        }
        corrected = result.model
    else:
        m = measure_model(
            model,
            start,
            sp["kT"],
            float(target["edges"][-1]),
            target["r"].size,
            production_steps=cfg.steps,
            seed=seed,
            **runs,
        )
        volume_pressure = p_md - (m.pressure - model.volume_pressure)
        record = {
            "route": "volume",
            "volume_pressure": volume_pressure,
            "volume_pressure_unit": "kJ mol-1 nm-3",
            "pressure_md": p_md,
            "pressure_cg_pair_model": m.pressure - model.volume_pressure,
            "pressure_cg_pair_model_error": m.pressure_error,
            "note": "Pi0 = -dU0/dV fitted to P_MD at this state point by construction; no "
            "force, the structure is the pair model's; compressibility not fitted",
        }
        corrected = dataclasses.replace(model, volume_pressure=volume_pressure)
        context.log(
            f"pressure volume term: P_CG(pairs) = {record['pressure_cg_pair_model']:.4g} ± "
            f"{m.pressure_error:.2g}, P_MD = {p_md:.4g}: Pi0 = {volume_pressure:.4g} kJ/mol/nm^3"
        )
    corrected = dataclasses.replace(
        corrected, provenance={**corrected.provenance, "pressure_correction": record}
    )
    atomic_write_json(context.folder / PRESSURE_FILE, finite_or_none(record))
    summary = {k: v for k, v in record.items() if k != "steps"}
    return corrected, summary


def model_route(context) -> str:
    """The potential route of the model stage's model (for ``best``, the route it chose)."""
    route = context.scene.estimate.potential
    if route != "best":
        return route
    return context.input_summary("model")["potential"]


def run_potential(context) -> dict[str, Any]:
    """Workflow ``static``: the potentials of every route in one file (groups
    ``<route>_<a>-<b>``), and a model of the chosen one (friction as configured)."""
    est = context.scene.estimate
    if est.potential == "best":
        raise EstimatorError(
            'estimate.potential = "best" needs the engine runs of a dynamics workflow; the '
            "static workflow has none: name a route (bi, ibi or fm)"
        )
    if est.pressure.route != "none":
        raise EstimatorError(
            f'estimate.pressure.route = "{est.pressure.route}" needs the engine runs of a '
            'dynamics workflow; the static workflow has none: set it to "none"'
        )
    tables = {}
    for route in est.routes:
        for (a, b), table in load_potentials(context.input(route) / POTENTIAL_FILE).items():
            tables[(f"{route}_{a}", b)] = table
    save_potentials(context.folder / "potentials.h5", tables, routes=list(est.routes))
    build_cg_model(context, est.potential).save(context.folder / MODEL_FILE)
    return {"routes": list(est.routes), "model_potential": est.potential}
