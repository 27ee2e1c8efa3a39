"""The ``dpd`` workflow: run the built-in engine on a scene's CG model and write its outputs.

Outputs in the run folder, each written under a temporary name and renamed when complete:

* ``model.h5``         the CG model (:meth:`mzdpd.model.CGModel.save`)
* ``trajectory.h5md``  H5MD trajectory of the production run (group ``trajectory``, so
                       ``MDAnalysis.Universe("trajectory.h5md")`` opens it), unwrapped positions
* ``observables.h5``   thermo series, RDF, MSD, VACF, each dataset with a ``unit`` attribute
* ``summary.json``     averages with block errors, diffusion coefficients, run speed, the
                       start-up (compilation) and the stepping cost alone (s per ps)

The pipeline's runner then writes the stage's ``manifest.json`` (files with their SHA-256,
cache key, timings) last.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np

from mzdpd import __version__
from mzdpd.analysis import (
    CorrelationSampler,
    MeanSquaredDisplacement,
    RadialDistribution,
    RDFSampler,
    VelocityAutocorrelation,
    block_average,
    block_error,
    diffusion_coefficient,
    diffusion_with_time_blocks,
    green_kubo_diffusion,
    student_t_factor,
)
from mzdpd.dpd.engine import DPDEngine, RunResult, State
from mzdpd.io.atomic import (
    atomic_h5,
    atomic_write_json,
    finite_or_none,
)
from mzdpd.io.h5md import H5MDWriter
from mzdpd.pipeline.builders import build_model, build_state

TRAJECTORY_GROUP = "trajectory"


class _TrajectorySampler:
    def __init__(self, writer: H5MDWriter, interval: int, store: tuple[str, ...], engine):
        self.writer, self.interval, self.store, self.engine = writer, interval, store, engine

    def sample(self, state: State) -> None:
        self.writer.append(
            state.step,
            state.time,
            state.positions,
            velocity=state.velocities if "velocity" in self.store else None,
            force=self.engine.current_forces() if "force" in self.store else None,
            box=state.box,
        )


@dataclass(frozen=True)
class DPDSceneResult:
    out_dir: Path
    summary: dict[str, Any]


def run_dpd_scene(scene, out_dir: Path, *, progress: bool = True, log=print) -> DPDSceneResult:
    """Run the ``dpd`` workflow of ``scene`` into ``out_dir``."""
    model = build_model(scene)
    state = build_state(scene, model)
    provenance = {
        "scene": scene.source,
        "seed": scene.scene.seed,
        "config": {name: scene.slice(name) for name in scene.tables},
    }
    return run_cg(
        model,
        state,
        out_dir,
        kT=scene.system.kT,
        dpd=scene.dpd,
        seed=scene.scene.seed,
        table_points=scene.model.table_points,
        name=scene.scene.name,
        provenance=provenance,
        progress=progress,
        log=log,
    )


def run_cg(
    model,
    state: State,
    out_dir: Path,
    *,
    kT: float,
    dpd,
    seed: int,
    table_points: int = 2001,
    name: str = "",
    provenance: dict[str, Any] | None = None,
    progress: bool = True,
    log=print,
) -> DPDSceneResult:
    """Run ``model`` from ``state`` with the engine settings of a ``[dpd]`` table ``dpd``
    (:class:`mzdpd.config.DpdTable`) and write the outputs of the module doc to ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    obs = dpd.observables
    threads = dpd.threads or numba.config.NUMBA_NUM_THREADS
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    model.save(out_dir / "model.h5")
    engine = DPDEngine(
        model,
        integrator=dpd.integrator,
        dt=dpd.dt,
        kT=kT,
        seed=seed,
        lambda_=dpd.lambda_,
        table_points=table_points,
        max_temperature_ratio=dpd.max_temperature_ratio,
        conservative_substeps=dpd.conservative_substeps,
        sweep_at=dpd.sweep_at,
    )
    log(
        f"mzdpd {__version__}: {name}: {state.n_particles} beads, "
        f"box {' x '.join(f'{x:g}' for x in state.box)} nm, {dpd.integrator} dt = {dpd.dt:g} ps, "
        f"kT = {kT:g} kJ/mol, {numba.get_num_threads()} threads"
    )
    started = time.perf_counter()
    startup = engine_startup(engine, state)
    if dpd.equilibration_steps:
        equilibrated = engine.run(
            state,
            dpd.equilibration_steps,
            thermo_interval=dpd.thermo_interval,
            progress=progress,
            description="equilibrate",
        )
        state = equilibrated.state
        state.step, state.time = 0, 0.0
        state.forces = equilibrated.state.forces

    n_types = len(model.bead_types)
    samplers: list[Any] = []
    rdf = msd = vacf = None
    if obs.rdf:
        rdf = RadialDistribution(n_types, obs.rdf_r_max, obs.rdf_bins)
        samplers.append(RDFSampler(rdf, obs.rdf_interval))
    sample_dt = obs.correlation_interval * dpd.dt
    if obs.msd:
        msd = MeanSquaredDisplacement(
            state.n_particles,
            obs.correlation_lags,
            sample_dt,
            types=state.types,
            linear_lags=obs.correlation_linear_lags,
        )
    if obs.vacf:
        vacf = VelocityAutocorrelation(
            state.n_particles,
            obs.correlation_lags,
            sample_dt,
            types=state.types,
            linear_lags=obs.correlation_linear_lags,
        )
    if msd is not None or vacf is not None:
        samplers.append(CorrelationSampler(msd, vacf, obs.correlation_interval))

    provenance = provenance or {}
    production: RunResult
    if dpd.trajectory_interval:
        with H5MDWriter(
            out_dir / "trajectory.h5md",
            n_particles=state.n_particles,
            box=state.box,
            group=TRAJECTORY_GROUP,
            species=state.types,
            masses=np.asarray(model.masses)[state.types],
            species_names=list(model.bead_types),
            store=("position", *[s for s in dpd.trajectory_store if s != "position"]),
            provenance=provenance,
            connectivity={  # the bonds, so that the trajectory can start another run
                b.name: state.bonds[state.bond_types == i]
                for i, b in enumerate(model.bond_types)
                if np.any(state.bond_types == i)
            },
        ) as writer:
            trajectory = _TrajectorySampler(
                writer, dpd.trajectory_interval, tuple(dpd.trajectory_store), engine
            )
            trajectory.sample(state)
            production = engine.run(
                state,
                dpd.steps,
                thermo_interval=dpd.thermo_interval,
                samplers=[trajectory, *samplers],
                progress=progress,
                description="production",
            )
    else:
        production = engine.run(
            state,
            dpd.steps,
            thermo_interval=dpd.thermo_interval,
            samplers=samplers,
            progress=progress,
            description="production",
        )
    wall = time.perf_counter() - started

    summary = _summary(name, engine, production, rdf, msd, vacf, wall)
    summary["startup"] = startup
    summary["stepping"] = stepping_cost(production, engine.dt)
    summary["plain_stepping"] = repeated_plain_stepping_cost(engine, production.state)
    _write_observables(out_dir / "observables.h5", production, rdf, msd, vacf, provenance)
    atomic_write_json(out_dir / "summary.json", finite_or_none(summary))
    return DPDSceneResult(out_dir, summary)


def engine_startup(engine: DPDEngine, state: State) -> dict[str, Any]:
    """The engine's start-up, timed apart from the run: one step from a copy of ``state``
    (the run that follows is the same without it), which compiles the stepping loop or loads
    it from numba's cache. Returns its wall and CPU seconds and the state of numba's cache for
    the loop (numba's dispatcher statistics): ``"cold"`` (compiled now, then cached),
    ``"warm"`` (loaded from the cache) or ``"in process"`` (compiled earlier in this process).
    """
    from mzdpd.kernels import stepper

    loops = (stepper.advance_serial, stepper.advance_parallel)

    def counts() -> tuple[int, int]:
        hits = sum(sum(d.stats.cache_hits.values()) for d in loops)
        misses = sum(sum(d.stats.cache_misses.values()) for d in loops)
        return hits, misses

    hits, misses = counts()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    engine.run(state, 1, thermo_interval=1)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    hits_after, misses_after = counts()
    if misses_after > misses:
        cache = "cold"
    elif hits_after > hits:
        cache = "warm"
    else:
        cache = "in process"
    return {"wall_seconds": wall, "cpu_seconds": cpu, "numba_cache": cache}


def stepping_cost(production: RunResult, dt: float) -> dict[str, Any]:
    """The production's stepping cost alone (the engine's time less its samplers'; compilation
    happened in :func:`engine_startup`): seconds in total and per simulated ps (s/ps) and per
    particle and ps (s per bead-ps), wall and process CPU."""
    simulated = production.steps * dt
    n = production.state.n_particles
    out: dict[str, Any] = {
        "steps": int(production.steps),
        "simulated_ps": simulated,
        "n_particles": int(n),
        "wall_seconds": production.stepping_wall_time,
        "cpu_seconds": production.stepping_cpu_time,
        "threads": numba.get_num_threads(),
    }
    for kind in ("wall", "cpu"):
        seconds = out[f"{kind}_seconds"]
        per_ps = seconds / simulated if simulated > 0 else math.nan
        out[f"{kind}_seconds_per_ps"] = per_ps
        out[f"{kind}_seconds_per_bead_ps"] = per_ps / n if n else math.nan
    return out


#: :func:`plain_stepping_cost` runs for about this many CPU seconds, at most this many steps
PLAIN_STEPPING_SECONDS = 0.5
PLAIN_STEPPING_MAX_STEPS = 100_000


def plain_stepping_cost(
    engine: DPDEngine,
    state: State,
    *,
    min_seconds: float = PLAIN_STEPPING_SECONDS,
    max_steps: int = PLAIN_STEPPING_MAX_STEPS,
) -> dict[str, Any] | None:
    """The engine's stepping with no sampler (so the longest compiled calls), from a copy of
    ``state`` (the final state of the production, whose outputs it leaves as they are), the CG
    counterpart of the MD stage's plain block: runs of 200, then more steps (at least twice as
    many each time) until one takes ``min_seconds`` CPU seconds (or ten times that in wall
    time, or ``max_steps`` steps); the cost of that last run as :func:`stepping_cost`. None if
    it blows up."""
    from mzdpd.dpd.engine import SimulationBlowUp

    steps = 200
    try:
        while True:
            result = engine.run(state, steps, thermo_interval=steps)
            cpu = result.stepping_cpu_time
            if cpu >= min_seconds or steps >= max_steps or result.wall_time >= 10 * min_seconds:
                return stepping_cost(result, engine.dt)
            wanted = 1.2 * steps * min_seconds / cpu if cpu > 0 else 4 * steps
            steps = int(min(max_steps, max(2 * steps, wanted)))
    except SimulationBlowUp:
        return None


#: timings of :func:`repeated_plain_stepping_cost`: the speed-up's error needs a second one
PLAIN_STEPPING_REPEATS = 3


def repeated_plain_stepping_cost(
    engine: DPDEngine, state: State, repeats: int = PLAIN_STEPPING_REPEATS
) -> dict[str, Any] | None:
    """:func:`plain_stepping_cost` ``repeats`` times from the same ``state``: the last
    timing's entries, with ``cpu_seconds_per_ps`` and ``wall_seconds_per_ps`` the means over
    the repeats, ``*_sd`` their standard deviations (what a second timing on this machine
    sees) and ``cpu_seconds_per_ps_repeats`` each; None if it blows up."""
    timings = []
    for _ in range(max(1, int(repeats))):
        timing = plain_stepping_cost(engine, state)
        if timing is None:
            return None
        timings.append(timing)
    out = dict(timings[-1])
    out["repeats"] = len(timings)
    for kind in ("cpu", "wall"):
        values = np.array([t[f"{kind}_seconds_per_ps"] for t in timings])
        out[f"{kind}_seconds_per_ps"] = float(values.mean())
        out[f"{kind}_seconds_per_ps_sd"] = float(values.std(ddof=1)) if values.size > 1 else None
        out[f"{kind}_seconds_per_ps_repeats"] = values.tolist()
    return out


def diffusion_summary(msd) -> dict[str, Any]:
    """``summary.diffusion_msd`` of an :class:`~mzdpd.analysis.MSDResult`: the Einstein D over
    20–80 % of the lags, its error the larger of the time-block (the correlator's blocks,
    Student-t) and the particle-subset errors, as the validation states D_MD's
    (``error_method`` says which), both errors and the blocks' D."""
    fit, blocks = diffusion_with_time_blocks(msd)
    subsets = diffusion_coefficient(msd)
    return {
        "D": fit.D,
        "error": fit.D_error,
        "error_method": fit.error_method,
        "fit_range_ps": list(fit.fit_range),
        "subset_error": subsets.D_error,
        "time_blocks": {
            "n_blocks": blocks.n_blocks,
            "block_ps": blocks.block_ps,
            "D": blocks.D_blocks.tolist(),
            "error": blocks.error,
        },
    }


def thermo_average(series: np.ndarray, times: np.ndarray, block_ps: float | None) -> dict:
    """{"mean", "error", "error_method"} of a thermo series (samples at ``times``, ps): the error
    the larger of the 10-fixed-block error (:func:`~mzdpd.analysis.block_average`) and, given
    ``block_ps``, the scatter of the means of contiguous blocks of ``block_ps`` (at least 2)
    with the Student-t factor of their number, the time blocks of D_CG."""
    mean, err = block_average(series)
    method = "10 blocks"
    x = np.asarray(series, dtype=np.float64)
    if block_ps and x.size >= 2 and np.size(times) == x.size:
        spacing = float(times[1] - times[0]) if x.size > 1 else math.nan
        per_block = round(block_ps / spacing) if spacing > 0 else 0
        n_blocks = x.size // per_block if per_block >= 1 else 0
        if n_blocks >= 2:
            means = x[: n_blocks * per_block].reshape(n_blocks, per_block).mean(axis=1)
            t_err = float(means.std(ddof=1) / math.sqrt(n_blocks)) * student_t_factor(n_blocks)
            if not math.isfinite(err) or t_err > err:
                err = t_err
                method = f"time blocks ({n_blocks} of {per_block * spacing:.3g} ps, Student-t)"
    return {"mean": mean, "error": err, "error_method": method}


def _summary(name, engine, production, rdf, msd, vacf, wall) -> dict[str, Any]:
    th = production.thermo
    # drop the first record (the start of production): it is not a sample of the step average
    samples = slice(1, None) if th.step.size > 1 else slice(None)
    out: dict[str, Any] = {"scene": name, "integrator": engine.integrator}
    out["dt"] = engine.dt
    out["n_particles"] = int(production.state.n_particles)
    out["steps"] = int(production.steps)
    # the time blocks of the MSD (twice the D fit's largest lag) also bound the thermo errors:
    # the pressure of a small CG box stays correlated over tens of ps, beyond 10 fixed blocks
    # of a 400 ps run (benchmarks/error_bars.py --cg-seeds)
    block_ps = None
    if msd is not None and msd.n_frames:
        block_ps = msd.time_block_frames * msd.sample_dt
    times = np.asarray(th.time)[samples]
    for name in (
        "kT_kinetic",
        "kT_configurational",
        "pressure",
        "pressure_conservative",
        "potential_energy",
    ):
        out[name] = thermo_average(getattr(th, name)[samples], times, block_ps)
    out["kT_target"] = engine.kT
    out["momentum_max_abs"] = float(np.abs(th.momentum).max())
    if msd is not None and msd.n_frames >= 4:
        out["diffusion_msd"] = diffusion_summary(msd.result())
    if vacf is not None and vacf.n_frames >= 2:
        d = green_kubo_diffusion(vacf.result())
        out["diffusion_green_kubo"] = {"D": d.D, "error": d.D_error}
    if rdf is not None and rdf.n_frames:
        res = rdf.result()
        out["rdf_frames"] = int(res.n_frames)
    out["wall_time_s"] = wall
    out["production_steps_per_s"] = production.steps_per_second
    out["particle_steps_per_s"] = production.steps_per_second * production.state.n_particles
    out["units"] = {
        "kT": "kJ mol-1",
        "pressure": "kJ mol-1 nm-3",
        "energy": "kJ mol-1",
        "D": "nm2 ps-1",
        "dt": "ps",
    }
    return out


def _write_observables(path: Path, production: RunResult, rdf, msd, vacf, provenance) -> None:
    units = {
        "step": None,
        "time": "ps",
        "kT_kinetic": "kJ mol-1",
        "kT_configurational": "kJ mol-1",
        "pressure": "kJ mol-1 nm-3",
        "pressure_conservative": "kJ mol-1 nm-3",
        "pressure_tensor": "kJ mol-1 nm-3",
        "potential_energy": "kJ mol-1",
        "kinetic_energy": "kJ mol-1",
        "momentum": "amu nm ps-1",
    }
    with atomic_h5(path) as f:
        f.attrs["mzdpd_version"] = __version__
        f.attrs["provenance"] = json.dumps(provenance, default=str)
        g = f.create_group("thermo")
        for name, values in production.thermo.as_dict().items():
            ds = g.create_dataset(name, data=values)
            if units.get(name):
                ds.attrs["unit"] = units[name]
        if rdf is not None and rdf.n_frames:
            res = rdf.result()
            g = f.create_group("rdf")
            g.create_dataset("r", data=res.r).attrs["unit"] = "nm"
            g.create_dataset("g", data=res.g)
            g.create_dataset("g_error", data=res.g_error)
            g.attrs["n_frames"] = res.n_frames
        if msd is not None and msd.n_frames:
            res = msd.result()
            g = f.create_group("msd")
            g.create_dataset("lag_time", data=res.lag_time).attrs["unit"] = "ps"
            g.create_dataset("msd", data=res.msd).attrs["unit"] = "nm2"
            g.create_dataset("block_samples", data=res.block_samples)
            # the MSD of each contiguous time block (origins in it), the error of D_CG
            blocks = g.create_dataset("time_block_msd", data=res.time_block_msd)
            blocks.attrs["unit"] = "nm2"
            blocks.attrs["block_frames"] = res.time_block_frames
            g.create_dataset("time_block_n_origins", data=res.time_block_n_origins)
        if vacf is not None and vacf.n_frames:
            res = vacf.result()
            g = f.create_group("vacf")
            g.create_dataset("lag_time", data=res.lag_time).attrs["unit"] = "ps"
            g.create_dataset("vacf", data=res.vacf).attrs["unit"] = "nm2 ps-2"
            g.create_dataset("block_samples", data=res.block_samples)
            error = vacf_time_block_error(res)
            if error is not None:  # the CG side of the VACF error's uncertainty
                ds = g.create_dataset("vacf_error", data=error)
                ds.attrs["unit"] = "nm2 ps-2"
                ds.attrs["method"] = "time blocks, Student-t"


def vacf_time_block_error(vacf) -> np.ndarray | None:
    """Standard error per lag of a streamed VACF (nm²/ps²) from its complete time blocks,
    std/√n times the Student-t factor of n (the error of D_CG's kind); None with fewer than 2."""
    origins = np.asarray(vacf.time_block_n_origins)
    complete = origins[:, 0] >= vacf.time_block_frames
    n = int(complete.sum())
    if n < 2:
        return None
    blocks = np.asarray(vacf.time_block_vacf)[complete]
    return block_error(blocks) * student_t_factor(n)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def format_summary(summary: dict[str, Any]) -> str:
    """A few lines for the terminal."""

    def pm(entry: dict[str, float], digits: int = 4) -> str:
        mean, err = entry["mean"], entry["error"]
        if isinstance(err, float) and math.isfinite(err):
            return f"{mean:.{digits}f} ± {err:.{digits}f}"
        return f"{mean:.{digits}f}"

    lines = [
        f"{summary['scene']}: {summary['n_particles']} beads, {summary['steps']} steps of "
        f"{summary['dt']:g} ps ({summary['integrator']})",
        f"  k_BT kinetic        {pm(summary['kT_kinetic'])} kJ/mol "
        f"(target {summary['kT_target']:g})",
        f"  k_BT configurational {pm(summary['kT_configurational'])} kJ/mol",
        f"  pressure            {pm(summary['pressure'], 3)} kJ/mol/nm^3",
    ]
    if "pressure_conservative" in summary:
        lines.append(f"  pressure (conserv.) {pm(summary['pressure_conservative'], 3)} kJ/mol/nm^3")
    if "diffusion_msd" in summary:
        d = summary["diffusion_msd"]
        lines.append(
            f"  D (MSD)             {d['D']:.4g} ± {d['error']:.2g} nm^2/ps "
            f"({d.get('error_method', 'particle subsets')})"
        )
    if "diffusion_green_kubo" in summary:
        d = summary["diffusion_green_kubo"]
        lines.append(f"  D (Green-Kubo)      {d['D']:.4g} nm^2/ps")
    lines.append(
        f"  speed               {summary['particle_steps_per_s'] / 1e6:.3g} M particle-steps/s "
        f"({summary['wall_time_s']:.1f} s wall)"
    )
    return "\n".join(lines)
