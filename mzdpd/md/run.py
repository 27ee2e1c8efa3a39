"""The MD stage: minimise, equilibrate (Langevin), produce (momentum conserving), map on the fly.

Protocol (docs/design.md §3):

1. local energy minimisation of the built configuration;
2. Langevin equilibration (``LangevinMiddleIntegrator``) at the state point;
3. production with momentum-conserving dynamics: velocity Verlet (NVE) or a Nosé–Hoover
   chain; friction and velocity autocorrelations are meaningless under Langevin. Without
   constraints NVE runs OpenMM's native leapfrog ``VerletIntegrator`` (2× faster on the CPU
   platform than a velocity-Verlet ``CustomIntegrator``, measured: 1.55 against 3.1 ms per step
   for the 6100-bead melt), started from v(−Δt/2) = v(0) − (Δt/2) F(0)/m; the reporters put its
   half-step velocities back on step, v(t) = v(t − Δt/2) + (Δt/2) F(t)/m, which is velocity
   Verlet exactly (equal to round-off, tested). With constraints the ``CustomIntegrator``
   keeps velocities on step and constrained.

During production a :class:`~mzdpd.md.reporters.CGMappingReporter` maps every ``cg_interval``
steps (bead positions, velocities, forces and bead pair forces F_IJ) and an
:class:`~mzdpd.md.reporters.AtomTrajectoryReporter` stores the atoms every ``atom_interval``.

Checkpoints and resume: every ``checkpoint_interval`` production steps the open H5MD segments
are committed (each segment is a complete file), then an OpenMM checkpoint and a progress
record are written, each atomically. A killed run, rerun, loads the last checkpoint, drops any
segment written after it and continues; at the end the segments are joined into the final
files. After each checkpoint the uninterrupted run, too, continues in a re-created context (what
a resumed run starts from), so on a deterministic platform (CPU with a fixed thread count,
Reference) a killed and resumed run is bit-identical to an uninterrupted one of the same seed.

Outputs (in the MD stage folder): ``cg.h5md`` (CG trajectory and pair forces), ``atoms.h5md``
(sparse atomistic trajectory), ``md_thermo.h5`` and ``md_summary.json`` (energies, temperature,
pressure, the NVE energy drift, the measured k_BT and the NVE start's energy target, the
production's CPU and wall seconds, and ``plain_stepping``: the cost of the production dynamics
alone, timed after the production by :func:`time_plain_stepping`, for the CG speed-up).

The NVE production starts at the canonical mean energy of the state point: the equilibration
records ⟨U⟩ over its second half, and the final velocities (centre-of-mass momentum removed)
are scaled so that U + K = ⟨U⟩ + (f/2) k_BT (:func:`canonical_energy_target`); without this the
production keeps whatever energy the Langevin run ended with, and T_NVE wandered by ±1 %.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import h5py
import numba
import numpy as np
import openmm
from openmm import app, unit

from mzdpd import __version__
from mzdpd.io.atomic import atomic_output, atomic_write_json, finite_or_none
from mzdpd.io.h5md import H5MDWriter, read_h5md, read_pair_forces
from mzdpd.md.errors import MDError
from mzdpd.md.reporters import (
    AtomTrajectoryReporter,
    CGMappingReporter,
    ThermoReporter,
    idle_priority_available,
)
from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

log = logging.getLogger("mzdpd.md")

PRODUCTION_KINDS = ("nve", "nose_hoover")


#: Relative constraint tolerance of every integrator (``md.constraint_tolerance``): OpenMM's
#: default 1e-5 made TraPPE neopentane's constrained NVE drift by 0.015 k_BT per atom per ns;
#: 1e-7 removes that drift (0.0007 ± 0.0006) at ~10 % more time per step
#: (``benchmarks/neopentane_drift.py``).
CONSTRAINT_TOLERANCE = 1e-7


@dataclass(frozen=True)
class MDSettings:
    """How to run the MD stage. Times in ps, friction and collision frequency in ps⁻¹."""

    dt: float
    equilibration_steps: int
    production_steps: int
    friction: float = 1.0  # ps⁻¹: Langevin collision rate (not a friction in amu/ps)
    production: str = "nve"
    collision_frequency: float = 1.0
    minimize: bool = True
    minimize_tolerance: float = 10.0  # kJ mol⁻¹ nm⁻¹
    cg_interval: int = 10
    atom_interval: int = 1000
    thermo_interval: int = 100
    checkpoint_interval: int = 10000
    platform: str = "CPU"
    threads: int = 0
    precision: str = "mixed"
    seed: int = 0
    drift_warning: float = 0.01  # k_BT per atom per ns
    constraint_tolerance: float = CONSTRAINT_TOLERANCE

    def __post_init__(self) -> None:
        if self.production not in PRODUCTION_KINDS:
            raise MDError(f"production {self.production!r}: must be one of {PRODUCTION_KINDS}")
        if not 0.0 < self.constraint_tolerance < 1.0:
            raise MDError(
                f"md.constraint_tolerance = {self.constraint_tolerance!r}: must be in (0, 1)"
            )


# --------------------------------------------------------------------------------------------
# OpenMM plumbing


def velocity_verlet_integrator(
    dt: float, constraint_tolerance: float = CONSTRAINT_TOLERANCE
) -> openmm.CustomIntegrator:
    """Velocity Verlet with constraints (OpenMM user guide): on-step velocities, NVE."""
    integrator = openmm.CustomIntegrator(dt)
    integrator.setConstraintTolerance(constraint_tolerance)
    integrator.addPerDofVariable("x1", 0.0)
    integrator.addUpdateContextState()
    integrator.addComputePerDof("v", "v + 0.5*dt*f/m")
    integrator.addComputePerDof("x", "x + dt*v")
    integrator.addComputePerDof("x1", "x")
    integrator.addConstrainPositions()
    integrator.addComputePerDof("v", "v + 0.5*dt*f/m + (x - x1)/dt")
    integrator.addConstrainVelocities()
    return integrator


def production_integrator(
    system: openmm.System, settings: MDSettings, temperature: float
) -> tuple[openmm.Integrator, bool]:
    """The production integrator and whether its State velocities lag half a step
    (leapfrog). NVE without constraints: OpenMM's ``VerletIntegrator`` (leapfrog); NVE with
    constraints: :func:`velocity_verlet_integrator`; else a Nosé–Hoover chain."""
    if settings.production == "nve":
        if system.getNumConstraints() == 0:
            return openmm.VerletIntegrator(settings.dt), True
        return velocity_verlet_integrator(settings.dt, settings.constraint_tolerance), False
    integrator = openmm.NoseHooverIntegrator(
        temperature * unit.kelvin, settings.collision_frequency / unit.picosecond, settings.dt
    )
    integrator.setConstraintTolerance(settings.constraint_tolerance)
    return integrator, False


def half_kick(system: openmm.System, dt: float) -> np.ndarray:
    """Δt / (2 m_i) per atom, (N, 1) in ps amu⁻¹ (0 for massless particles): the factor that
    turns a leapfrog velocity v(t − Δt/2) and the force F(t) into v(t)."""
    m = np.array(
        [
            system.getParticleMass(i).value_in_unit(unit.dalton)
            for i in range(system.getNumParticles())
        ]
    )
    with np.errstate(divide="ignore"):
        return np.where(m > 0, 0.5 * dt / m, 0.0)[:, None]


def make_platform(name: str, threads: int, precision: str) -> tuple[openmm.Platform, dict]:
    try:
        platform = openmm.Platform.getPlatformByName(name)
    except Exception:
        available = [
            openmm.Platform.getPlatform(i).getName()
            for i in range(openmm.Platform.getNumPlatforms())
        ]
        raise MDError(
            f"md.platform = {name!r}: not available here; available: {', '.join(available)}"
        ) from None
    properties: dict[str, str] = {}
    if name == "CPU" and threads:
        properties["Threads"] = str(threads)
    if name in ("CUDA", "OpenCL", "HIP"):
        properties["Precision"] = precision
    return platform, properties


def map_in_background(context: openmm.Context) -> bool:
    """Whether the CG mapper should run in a worker thread beside OpenMM's stepping.

    When the worker can have a core of its own (a GPU platform, or more usable cores than
    OpenMM's CPU threads), or can run at idle priority (Linux ``SCHED_IDLE``, see
    :func:`mzdpd.md.reporters.lower_to_idle_priority`), so that it only takes cycles OpenMM
    leaves idle. Otherwise a worker competes with OpenMM's threads and costs more than mapping
    in the reporter call.
    """
    platform = context.getPlatform()
    if platform.getName() != "CPU" or idle_priority_available():
        return True
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    threads = int(platform.getPropertyValue(context, "Threads"))
    return (cores or 1) > threads


def degrees_of_freedom(system: openmm.System) -> int:
    """3N − constraints − 3 (the centre of mass is fixed by momentum-conserving dynamics)."""
    n_virtual = sum(system.isVirtualSite(i) for i in range(system.getNumParticles()))
    return 3 * (system.getNumParticles() - n_virtual) - system.getNumConstraints() - 3


# --------------------------------------------------------------------------------------------
# segments: committed pieces of the output between checkpoints


class _Segments:
    """H5MD segment writers opened lazily per checkpoint block of production steps."""

    def __init__(self, folder: Path, prefix: str, make_writer, block: int):
        self.folder, self.prefix, self.make_writer, self.block = folder, prefix, make_writer, block
        self.current: tuple[int, H5MDWriter] | None = None

    def path(self, index: int) -> Path:
        return self.folder / f"{self.prefix}.{index:05d}.h5md"

    def writer_for_step(self, step: int) -> H5MDWriter:
        # step s > 0 of production goes to block (s − 1) // block; step 0 to block 0
        index = max(step - 1, 0) // self.block
        if self.current is not None and self.current[0] != index:
            self.commit()
        if self.current is None:
            self.current = (index, self.make_writer(self.path(index)))
        return self.current[1]

    def commit(self) -> None:
        if self.current is not None:
            self.current[1].close()
            self.current = None

    def abort(self) -> None:
        if self.current is not None:
            self.current[1].abort()
            self.current = None

    def existing(self) -> list[Path]:
        return sorted(self.folder.glob(f"{self.prefix}.*.h5md"))


#: Frames read from a segment at a time when joining (a frame of neopentane's 9000 bead pairs
#: is 0.4 MB: reading whole segments held 2.7 GB).
_JOIN_BLOCK_FRAMES = 256


def _segment_frames(segment: Path) -> int:
    with h5py.File(segment, "r") as f:
        return int(f["particles/trajectory/position/value"].shape[0])


def _join_segments(segments: list[Path], out_path: Path, make_writer, with_pairs: bool) -> int:
    """Concatenate segment files (in order) into one H5MD file, reading a block of frames at a
    time; returns the frame count (0, and no file, when no segment was written: e.g. an
    interval longer than the run)."""
    frames = 0
    if not segments:
        return 0
    writer = make_writer(out_path)
    try:
        for segment in segments:
            n_frames = _segment_frames(segment)
            for first in range(0, n_frames, _JOIN_BLOCK_FRAMES):
                block = slice(first, min(first + _JOIN_BLOCK_FRAMES, n_frames))
                traj = read_h5md(segment, group="trajectory", frames=block)
                pairs = read_pair_forces(segment, frames=block) if with_pairs else None
                for k in range(traj.n_frames):
                    writer.append(
                        int(traj.step[k]),
                        float(traj.time[k]),
                        traj.position[k],
                        velocity=None if traj.velocity is None else traj.velocity[k],
                        force=None if traj.force is None else traj.force[k],
                        box=traj.box[k],
                    )
                    if pairs is not None:
                        frame = pairs.frame(k)
                        writer.append_pair_forces(
                            frame.step, frame.time, frame.pairs, frame.values, frame.distances
                        )
                    frames += 1
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return frames


# --------------------------------------------------------------------------------------------
# the stage


@dataclass(frozen=True)
class MDRunResult:
    out_dir: Path
    summary: dict[str, Any]


def run_md(
    md_system,
    settings: MDSettings,
    mapper,
    out_dir: Path,
    *,
    progress: bool = False,
    pressure=None,
    energy_shift=None,
) -> MDRunResult:
    """Run the MD protocol of ``md_system`` (an :class:`mzdpd.md.systems.MDSystem`) into
    ``out_dir``, mapping on the fly with ``mapper`` (a :class:`mzdpd.mapping.Mapper`).

    ``pressure(context, kinetic_energy)`` (default: the finite-difference virial pressure of
    :class:`mzdpd.md.pressure.VirialPressure`) and ``energy_shift(positions, box)`` (default:
    the cut-and-shift correction of a shifted LJ) feed the thermo log. Resumes from the last
    checkpoint in ``out_dir``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    work = out_dir / "work"
    work.mkdir(exist_ok=True)
    progress_file = work / "progress.json"
    checkpoint_file = work / "production.chk"
    equilibrated_file = work / "equilibrated.xml"
    settings_record = asdict(settings)

    temperature = md_system.kT / BOLTZMANN_KJ_PER_MOL_K
    platform, properties = make_platform(settings.platform, settings.threads, settings.precision)
    state_record: dict[str, Any] = {}
    if progress_file.exists():
        state_record = json.loads(progress_file.read_text())
        if state_record.get("settings") != settings_record:
            raise MDError(
                f"{out_dir}: holds a run with other MD settings; use another output folder "
                "or remove it to start again"
            )

    if energy_shift is None and md_system.nonbonded.shifted:
        # OpenMM's NonbondedForce energy lacks the shift of a cut-and-shifted LJ (WCA: +ε per
        # pair inside the cutoff); without it the NVE energy jumps whenever a pair crosses r_c
        from mzdpd.md.systems import lj_shift_energy

        def energy_shift(positions, box):
            return lj_shift_energy(positions, box, md_system.nonbonded)

    dof = degrees_of_freedom(md_system.system)
    energy_target_file = work / "nve_energy_target.json"

    # ---- minimise and equilibrate (done once; the equilibrated state is kept) ------------
    if not equilibrated_file.exists():
        integrator = openmm.LangevinMiddleIntegrator(
            temperature * unit.kelvin, settings.friction / unit.picosecond, settings.dt
        )
        integrator.setRandomNumberSeed(_openmm_seed(settings.seed, 1))
        integrator.setConstraintTolerance(settings.constraint_tolerance)
        context = openmm.Context(md_system.system, integrator, platform, properties)
        context.setPositions(md_system.positions)
        if settings.minimize:
            openmm.LocalEnergyMinimizer.minimize(context, settings.minimize_tolerance)
        context.setVelocitiesToTemperature(temperature, _openmm_seed(settings.seed, 2))
        potentials = _equilibrate(context, integrator, settings, energy_shift, progress)
        # the record first: an equilibrated state on disk always has its energy target
        atomic_write_json(
            energy_target_file,
            finite_or_none(canonical_energy_target(potentials, dof, md_system.kT)),
        )
        state = context.getState(getPositions=True, getVelocities=True)
        with atomic_output(equilibrated_file) as tmp:
            tmp.write_text(openmm.XmlSerializer.serialize(state))
        del context, integrator

    # ---- production ----------------------------------------------------------------------
    integrator, leapfrog = production_integrator(md_system.system, settings, temperature)
    kick = half_kick(md_system.system, settings.dt) if leapfrog else None
    if state_record and state_record.get("integrator") != type(integrator).__name__:
        raise MDError(
            f"{out_dir}: its checkpoint is of a {state_record.get('integrator')} run, this "
            f"mzdpd runs {type(integrator).__name__}; use another output folder or remove it"
        )
    simulation = app.Simulation(
        md_system.topology, md_system.system, integrator, platform, properties
    )
    done_steps = int(state_record.get("production_step", 0))
    nve_start = state_record.get("nve_start")
    if done_steps and checkpoint_file.exists():
        simulation.loadCheckpoint(str(checkpoint_file))
        if simulation.currentStep != done_steps:
            raise MDError(
                f"{checkpoint_file}: holds step {simulation.currentStep}, expected {done_steps}"
            )
    else:
        done_steps = 0
        equilibrated = openmm.XmlSerializer.deserialize(equilibrated_file.read_text())
        simulation.context.setState(equilibrated)
        simulation.currentStep = 0
        simulation.context.setTime(0.0)
        # Langevin leaves the centre of mass drifting; the production conserves whatever
        # momentum it starts with, so start it at zero (else MSD and VACF see the drift)
        v = equilibrated.getVelocities(asNumpy=True).value_in_unit(unit.nanometer / unit.picosecond)
        m = np.asarray(md_system.masses)[:, None]
        v = np.asarray(v) - (m * v).sum(axis=0) / m.sum()
        simulation.context.setVelocities(v)
        if md_system.system.getNumConstraints():
            simulation.context.applyVelocityConstraints(1e-6)
        if settings.production == "nve":
            start = (
                json.loads(energy_target_file.read_text())
                if energy_target_file.is_file()
                else {"energy": None}  # equilibrated by an mzdpd that kept no target
            )
            v, start = _start_at_energy(simulation.context, md_system, start, energy_shift)
            nve_start = start
        if kick is not None:  # leapfrog starts from v(−Δt/2), so that its v(0) is this one
            f = simulation.context.getState(getForces=True).getForces(asNumpy=True)
            f = np.asarray(f.value_in_unit(unit.kilojoule_per_mole / unit.nanometer))
            simulation.context.setVelocities(v - kick * f)

    block = max(settings.checkpoint_interval, 1)
    n_beads = mapper.scheme.n_beads
    bead_masses = np.asarray(mapper.scheme.bead_masses)
    provenance = {
        "stage": "md",
        "mzdpd_version": __version__,
        "system": md_system.description,
        "settings": settings_record,
    }

    def cg_writer(path: Path) -> H5MDWriter:
        return H5MDWriter(
            path,
            n_particles=n_beads,
            box=md_system.box,
            group="trajectory",
            species=np.asarray(mapper.scheme.bead_type),
            masses=bead_masses,
            species_names=list(mapper.scheme.bead_type_names),
            provenance=provenance,
        )

    def atom_writer(path: Path) -> H5MDWriter:
        return H5MDWriter(
            path,
            n_particles=md_system.positions.shape[0],
            box=md_system.box,
            group="trajectory",
            masses=np.asarray(md_system.masses),
            provenance=provenance,
        )

    cg_segments = _Segments(work, "cg", cg_writer, block)
    atom_segments = _Segments(work, "atoms", atom_writer, block)
    # drop segments past the checkpoint (written by a run killed before its next checkpoint)
    kept = done_steps // block
    for seg in (cg_segments, atom_segments):
        for path in seg.existing():
            if int(path.stem.split(".")[-1]) >= kept:
                path.unlink()

    if pressure is None:
        from mzdpd.md.pressure import VirialPressure

        estimator = VirialPressure.for_system(md_system)

        def pressure(context, kinetic_energy):
            return estimator.from_context(context)

    thermo = ThermoReporter(settings.thermo_interval, dof, pressure, energy_shift)
    thermo.rows = [
        tuple(math.nan if x is None else x for x in row) for row in state_record.get("thermo", [])
    ]
    cg_reporter = CGMappingReporter(
        mapper,
        settings.cg_interval,
        cg_segments.writer_for_step,
        settings.dt,
        kick,
        background=map_in_background(simulation.context),
    )
    simulation.reporters.append(cg_reporter)
    simulation.reporters.append(
        AtomTrajectoryReporter(
            settings.atom_interval, atom_segments.writer_for_step, settings.dt, kick
        )
    )
    simulation.reporters.append(thermo)

    # The mapper's numba kernels run one thread while OpenMM steps: with two, the OpenMP
    # workers and OpenMM's own threads fight over the two cores and a frame with pair forces
    # took 36 ms instead of 2.8 ms (6100-bead melt, measured in situ).
    numba_threads = numba.get_num_threads()
    numba.set_num_threads(1)
    # production CPU and wall seconds, summed over resumed runs (for the CG speed-up)
    cpu_seconds = float(state_record.get("production_cpu_seconds", 0.0))
    wall_seconds = float(state_record.get("production_wall_seconds", 0.0))
    try:
        while done_steps < settings.production_steps:
            chunk = min(block - done_steps % block, settings.production_steps - done_steps)
            cpu0, wall0 = time.process_time(), time.perf_counter()
            _simulate_with_bar(simulation, chunk, progress, done_steps, settings.production_steps)
            cpu_seconds += time.process_time() - cpu0
            wall_seconds += time.perf_counter() - wall0
            done_steps += chunk
            # a block is complete: commit its segments, then the checkpoint, then the record
            cg_reporter.flush()
            cg_segments.commit()
            atom_segments.commit()
            with atomic_output(checkpoint_file) as tmp:
                simulation.saveCheckpoint(str(tmp))
            atomic_write_json(
                progress_file,
                {
                    "settings": settings_record,
                    "integrator": type(integrator).__name__,
                    "production_step": done_steps,
                    "production_cpu_seconds": cpu_seconds,
                    "production_wall_seconds": wall_seconds,
                    "nve_start": nve_start,
                    # JSON has no NaN: a missing value (no pressure estimator) is null
                    "thermo": [
                        [x if math.isfinite(x) else None for x in row] for row in thermo.rows
                    ],
                },
            )
            if done_steps < settings.production_steps:
                # continue as a run resumed from this checkpoint does, in a new context: the
                # CPU platform's neighbour lists and summation order depend on the context's
                # history, so without this a resumed run leaves the uninterrupted one at
                # round-off, and the chaotic dynamics amplify it to a different trajectory
                simulation.context.reinitialize(preserveState=True)
    except BaseException:
        cg_reporter.discard_open_frame()
        try:
            cg_reporter.close()
        except Exception:  # the error that stopped the run is the one to report
            log.exception("mapping worker failed while the run was being stopped")
        cg_segments.abort()
        atom_segments.abort()
        raise
    finally:
        cg_reporter.close()
        numba.set_num_threads(numba_threads)
        if cg_reporter.worker_raised:
            log.warning(
                "the idle-priority mapping worker got no CPU (other processes keep every core "
                "busy) and was raised to normal priority; the MD ran slower than on an idle machine"
            )

    # the cost of the production dynamics alone, after the production: its outputs are complete
    plain = time_plain_stepping(simulation.context, integrator, settings.dt)

    # ---- join segments and summarise -------------------------------------------------------
    cg_frames = _join_segments(cg_segments.existing(), out_dir / "cg.h5md", cg_writer, True)
    atom_frames = _join_segments(
        atom_segments.existing(), out_dir / "atoms.h5md", atom_writer, False
    )
    series = thermo.as_arrays()
    summary = _md_summary(md_system, settings, series, cg_frames, atom_frames)
    summary["production_cpu_seconds"] = cpu_seconds
    summary["production_wall_seconds"] = wall_seconds
    summary["plain_stepping"] = plain
    if nve_start is not None:
        summary["nve_start"] = nve_start
    with atomic_output(out_dir / "md_thermo.h5") as tmp:
        import h5py

        with h5py.File(tmp, "w") as f:
            units = {
                "kinetic_energy": "kJ mol-1",
                "potential_energy": "kJ mol-1",
                "total_energy": "kJ mol-1",
                "temperature": "K",
                "pressure": "kJ mol-1 nm-3",
            }
            for name, values in series.items():
                ds = f.create_dataset(name, data=values)
                if name in units:
                    ds.attrs["unit"] = units[name]
    atomic_write_json(out_dir / "md_summary.json", finite_or_none(summary))
    # the progress record first: a work folder half removed by a kill then holds no record of a
    # finished production (whose checkpoint a rerun would take, joining the segments left), so
    # the rerun starts the production again
    progress_file.unlink(missing_ok=True)
    shutil.rmtree(work, ignore_errors=True)
    return MDRunResult(out_dir, summary)


#: the plain-stepping timing of :func:`time_plain_stepping`: at least this many CPU seconds
#: (on a shared machine the wall time runs ahead of the CPU time), in blocks of this many
#: steps, at most this many steps or 10 times this many wall seconds
PLAIN_TIMING_SECONDS = 1.0
PLAIN_TIMING_BLOCK = 100
PLAIN_TIMING_MAX_STEPS = 20000


def time_plain_stepping(
    context: openmm.Context,
    integrator: openmm.Integrator,
    dt: float,
    *,
    min_seconds: float = PLAIN_TIMING_SECONDS,
    block: int = PLAIN_TIMING_BLOCK,
    max_steps: int = PLAIN_TIMING_MAX_STEPS,
) -> dict[str, Any]:
    """The cost of the production dynamics alone: ``integrator.step`` on ``context`` with no
    reporter (no mapping, pressure evaluation or H5MD writing), in blocks of ``block`` steps
    until ``min_seconds`` of process CPU time (or ``max_steps`` steps, or ten times
    ``min_seconds`` of wall time), after 10 untimed steps.

    Run after the production, from its final state (so the production and its outputs are
    those of a run without it; the context is left advanced). Returns the steps, the process
    CPU seconds (every OpenMM thread) and wall seconds, each also per simulated ps (s/ps),
    the platform and its thread count.
    """
    integrator.step(10)  # neighbour lists and caches of the context, untimed
    steps = 0
    cpu0, wall0 = time.process_time(), time.perf_counter()
    while True:
        integrator.step(block)
        steps += block
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        if cpu >= min_seconds or steps >= max_steps or wall >= 10.0 * min_seconds:
            break
    platform = context.getPlatform()
    threads = None
    if platform.getName() == "CPU":
        threads = int(platform.getPropertyValue(context, "Threads"))
    simulated = steps * dt
    return {
        "steps": steps,
        "simulated_ps": simulated,
        "cpu_seconds": cpu,
        "wall_seconds": wall,
        "cpu_seconds_per_ps": cpu / simulated,
        "wall_seconds_per_ps": wall / simulated,
        "platform": platform.getName(),
        "threads": threads,
        "integrator": type(integrator).__name__,
        "when": "after the production, from its final state; no reporters",
    }


def _md_summary(md_system, settings, series, cg_frames, atom_frames) -> dict[str, Any]:
    from mzdpd.analysis import blocking_average

    n_atoms = md_system.positions.shape[0]
    t_ps = series["step"] * settings.dt
    out: dict[str, Any] = {
        "n_atoms": int(n_atoms),
        "production_steps": settings.production_steps,
        "dt_ps": settings.dt,
        "cg_frames": cg_frames,
        "atom_frames": atom_frames,
    }
    for name in ("temperature", "pressure", "potential_energy"):
        # the block size from the blocking plateau (longer than the series' correlation
        # time), not 10 fixed blocks: two same-seed star_melt_small runs gave pressures 1.8 of
        # the fixed-block errors apart
        b = blocking_average(series[name])
        out[name] = {
            "mean": b.mean,
            "error": b.error,
            "error_method": "blocking (Flyvbjerg-Petersen, Jonsson's test, Student-t)",
            "block_samples": b.block_size,
            "n_blocks": b.n_blocks,
            "plateau": b.plateau,
        }
    # the state point the MD actually sampled: k_B ⟨T_kin⟩ of the production (kJ/mol), and
    # the k_BT it was set up for
    out["kT_target"] = float(md_system.kT)
    out["kT_measured"] = {
        "mean": out["temperature"]["mean"] * BOLTZMANN_KJ_PER_MOL_K,
        "error": out["temperature"]["error"] * BOLTZMANN_KJ_PER_MOL_K,
    }
    if settings.production == "nve" and t_ps.size >= 4:
        # least-squares slope of E(t) and its standard error, in k_BT per atom per ns
        coef, cov = np.polyfit(t_ps, series["total_energy"], 1, cov=True)
        scale = 1000.0 / n_atoms / md_system.kT
        drift, drift_error = float(coef[0]) * scale, float(np.sqrt(cov[0, 0])) * scale
        out["energy_drift_kT_per_atom_per_ns"] = drift
        out["energy_drift_error"] = drift_error
        significant = abs(drift) > 3.0 * drift_error
        if math.isfinite(drift) and abs(drift) > settings.drift_warning and significant:
            fix = f"reduce md.dt (now {settings.dt:g} ps)"
            if md_system.system.getNumConstraints():
                fix += f" or md.constraint_tolerance (now {settings.constraint_tolerance:g})"
            message = (
                f"NVE energy drift {drift:.3g} k_BT per atom per ns exceeds md.drift_warning = "
                f"{settings.drift_warning:g}: {fix}"
            )
            log.warning(message)
            out["warnings"] = [message]
    return out


def _potential_energy(context: openmm.Context, energy_shift) -> float:
    """The potential energy of the context's state (kJ/mol) as the thermo log counts it (with
    the cut-and-shift correction ``energy_shift`` where the force field lacks it)."""
    state = context.getState(
        getEnergy=True,
        getPositions=energy_shift is not None,
        enforcePeriodicBox=energy_shift is not None,
    )
    u = state.getPotentialEnergy().value_in_unit(unit.kilojoule_per_mole)
    if energy_shift is not None:
        from mzdpd.md.reporters import state_arrays

        positions, _, _, box = state_arrays(state)
        u += float(energy_shift(positions, box))
    return float(u)


def _equilibrate(context, integrator, settings: MDSettings, energy_shift, progress: bool):
    """Run the Langevin equilibration; returns the potential energies (kJ/mol) sampled every
    ``thermo_interval`` steps over its second half (the first half relaxes the minimised
    start), for the canonical mean energy the NVE production starts at."""
    from tqdm.auto import tqdm

    n = settings.equilibration_steps
    first = n // 2
    _step_with_bar(integrator, first, progress, "MD equilibrate")
    interval = max(1, settings.thermo_interval)
    potentials = []
    with tqdm(
        total=n,
        initial=first,
        disable=not progress,
        desc="MD equilibrate",
        unit="step",
        leave=False,
    ) as bar:
        done = first
        while done < n:
            k = min(interval, n - done)
            integrator.step(k)
            done += k
            bar.update(k)
            potentials.append(_potential_energy(context, energy_shift))
    return np.asarray(potentials)


def canonical_energy_target(potentials: np.ndarray, dof: int, kT: float) -> dict[str, Any]:
    """The canonical mean energy the NVE production starts at (kJ/mol)::

        E* = ⟨U⟩ + (f/2) k_BT,   δE* = δ⟨U⟩

    ⟨U⟩ is the mean potential energy over the second half of the Langevin equilibration and δ⟨U⟩
    its block-average standard error (10 contiguous blocks); the kinetic part is the exact
    canonical mean of the f = 3N − constraints − 3 degrees of freedom the production keeps (its
    centre of mass is at rest), so it adds no noise. With fewer than 2 samples (a too short
    equilibration) the target is None and the production keeps the equilibrated energy.
    """
    from mzdpd.analysis import block_average

    u = np.asarray(potentials, dtype=np.float64)
    record: dict[str, Any] = {"estimator": "<U>_eq2 + (f/2) kT", "samples": int(u.size)}
    if u.size < 2:
        record.update(energy=None, error=None)
        return record
    mean, err = block_average(u, n_blocks=min(10, u.size))
    record.update(
        energy=mean + 0.5 * dof * kT,
        error=err,
        potential_mean=mean,
        kinetic_canonical=0.5 * dof * kT,
        dof=int(dof),
        kT=float(kT),
    )
    return record


def _start_at_energy(context, md_system, target: dict[str, Any], energy_shift):
    """Rescale the context's (on-step, centre-of-mass-free) velocities by one factor λ so that
    U(x) + λ² K = E*, the canonical mean energy of :func:`canonical_energy_target`: the NVE
    production then runs at the state point's mean energy, not at the energy the Langevin
    equilibration happened to end with (whose spread, ~√(k_B T² C_V), moved T_NVE by ±1 %
    between runs of star_melt). A uniform scale keeps the momentum at zero and the velocity
    constraints satisfied. Returns the velocities (nm/ps, (N, 3)) and the record of the start."""
    v = context.getState(getVelocities=True).getVelocities(asNumpy=True)
    v = np.asarray(v.value_in_unit(unit.nanometer / unit.picosecond))
    m = np.asarray(md_system.masses, dtype=np.float64)[:, None]
    kinetic = 0.5 * float((m * v * v).sum())
    potential = _potential_energy(context, energy_shift)
    record = dict(target, potential_start=potential, kinetic_before=kinetic)
    energy = target.get("energy")
    if energy is None:
        record.update(velocity_scale=1.0, note="no energy target: equilibrated energy kept")
        return v, record
    wanted = energy - potential
    if not wanted > 0.0 or kinetic <= 0.0:
        message = (
            f"the NVE start: the canonical mean energy {energy:.6g} kJ/mol lies below the "
            f"equilibrated state's potential energy {potential:.6g} kJ/mol; the equilibrated "
            "energy is kept (lengthen md.equilibration_steps)"
        )
        log.warning(message)
        record.update(velocity_scale=1.0, note=message)
        return v, record
    scale = math.sqrt(wanted / kinetic)
    v = scale * v
    context.setVelocities(v)
    record.update(velocity_scale=scale, kinetic_after=wanted, energy_start=energy)
    return v, record


def _openmm_seed(seed: int, stream: int) -> int:
    """A positive 31-bit seed per random stream (OpenMM treats 0 as 'pick one at random')."""
    rng = np.random.default_rng([int(seed), stream])
    return int(rng.integers(1, 2**31 - 1))


def _step_with_bar(integrator, steps: int, progress: bool, description: str) -> None:
    from tqdm.auto import tqdm

    chunk = max(1, min(1000, steps // 100 or 1))
    with tqdm(total=steps, disable=not progress, desc=description, unit="step", leave=False) as bar:
        done = 0
        while done < steps:
            n = min(chunk, steps - done)
            integrator.step(n)
            done += n
            bar.update(n)


def _simulate_with_bar(simulation, steps: int, progress: bool, start: int, total: int) -> None:
    from tqdm.auto import tqdm

    chunk = max(1, min(1000, total // 100 or 1))
    with tqdm(
        total=total,
        initial=start,
        disable=not progress,
        desc="MD production",
        unit="step",
        leave=False,
    ) as bar:
        done = 0
        while done < steps:
            n = min(chunk, steps - done)
            simulation.step(n)
            done += n
            bar.update(n)
