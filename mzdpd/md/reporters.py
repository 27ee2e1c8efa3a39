"""OpenMM reporters that map on the fly and store trajectories as H5MD (DESIGN §3, §4).

Each follows OpenMM's reporter protocol (``describeNextReport(simulation)`` and
``report(simulation, state)``), so it can be added to any ``openmm.app.Simulation``. Reports
fall on multiples of the interval in the simulation's step counter (``simulation.currentStep``),
so a resumed run reports on the same steps as an uninterrupted one.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
from openmm import unit

from mzdpd.io.h5md import H5MDWriter

_NM = unit.nanometer
_VEL = unit.nanometer / unit.picosecond
_FORCE = unit.kilojoule_per_mole / unit.nanometer


def _one_numba_thread() -> None:
    """numba's thread count is per calling thread: the mapper worker maps on one (two fight
    OpenMM's own threads for the two cores)."""
    import numba

    numba.set_num_threads(1)


def _steps_to_next(simulation, interval: int) -> int:
    return interval - simulation.currentStep % interval


def state_arrays(state) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray]:
    """Positions (nm), velocities (nm/ps), forces (kJ mol⁻¹ nm⁻¹) and box edges (nm) of an
    OpenMM State as float64 numpy arrays (None for what the state does not hold)."""
    positions = np.asarray(state.getPositions(asNumpy=True).value_in_unit(_NM), dtype=np.float64)
    try:
        velocities = np.asarray(state.getVelocities(asNumpy=True).value_in_unit(_VEL))
    except Exception:  # the state was made without velocities
        velocities = None
    try:
        forces = np.asarray(state.getForces(asNumpy=True).value_in_unit(_FORCE))
    except Exception:
        forces = None
    vectors = state.getPeriodicBoxVectors(asNumpy=True).value_in_unit(_NM)
    box = np.array([vectors[0][0], vectors[1][1], vectors[2][2]], dtype=np.float64)
    return positions, velocities, forces, box


def on_step_arrays(state, half_kick: np.ndarray | None):
    """:func:`state_arrays`, with a leapfrog State's velocities put on step:
    v(t) = v(t − Δt/2) + half_kick · F(t) (``half_kick`` = Δt/2m, None: velocities as they are).
    """
    positions, velocities, forces, box = state_arrays(state)
    if half_kick is not None and velocities is not None:
        velocities = velocities + half_kick * forces
    return positions, velocities, forces, box


class CGMappingReporter:
    """Maps every ``interval`` steps with a :class:`mzdpd.mapping.Mapper` and appends the CG
    frame (bead positions, velocities, forces) and the bead pair forces F_IJ to an H5MD writer.

    ``writer_for_step(step)`` returns the writer the frame at ``step`` goes to, so that a run
    can close one segment at a checkpoint and go on in the next. ``half_kick`` (Δt/2m per
    atom, (N, 1), see :func:`mzdpd.md.run.half_kick`) is given for a leapfrog integrator:
    its velocities v(t − Δt/2) are put on step as v + half_kick · F(t).
    """

    def __init__(
        self,
        mapper,
        interval: int,
        writer_for_step: Callable[[int], H5MDWriter],
        dt,
        half_kick: np.ndarray | None = None,
        background: bool = False,
        max_pending: int = 8,
    ):
        self.mapper = mapper
        self.interval = int(interval)
        self.writer_for_step = writer_for_step
        self.dt = float(dt)
        self.half_kick = half_kick
        # OpenMM releases the GIL while it steps: a worker thread maps and writes the frames
        # meanwhile, in order, so the files are those of the serial reporter
        self._pool = None
        self._pending: deque[Future] = deque()
        self._max_pending = int(max_pending)
        if background:
            self._pool = ThreadPoolExecutor(
                max_workers=1,
                thread_name_prefix="mzdpd-mapper",
                initializer=_one_numba_thread,
            )

    def describeNextReport(self, simulation):
        return (_steps_to_next(simulation, self.interval), True, True, True, False, True)

    def report(self, simulation, state) -> None:
        step = int(simulation.currentStep)
        arrays = on_step_arrays(state, self.half_kick)
        if self._pool is None:
            self._map_and_write(step, *arrays)
            return
        while len(self._pending) >= self._max_pending:
            self._pending.popleft().result()
        self._pending.append(self._pool.submit(self._map_and_write, step, *arrays))

    def flush(self) -> None:
        """Wait until every frame reported so far is written (re-raising a worker's error)."""
        while self._pending:
            self._pending.popleft().result()

    def close(self) -> None:
        """Flush, then stop the worker thread."""
        try:
            self.flush()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True, cancel_futures=True)
                self._pool = None

    def _map_and_write(self, step, positions, velocities, forces, box) -> None:
        frame = self.mapper.map_frame(positions, box, velocities=velocities, forces=forces)
        writer = self.writer_for_step(step)
        time = step * self.dt
        writer.append(
            step,
            time,
            frame.positions,
            velocity=frame.velocities,
            force=frame.forces,
            box=box,
        )
        if frame.pair_force is not None:
            writer.append_pair_forces(
                step, time, frame.pair_index, frame.pair_force, frame.pair_distance
            )


class AtomTrajectoryReporter:
    """Appends the atomistic positions, velocities and forces every ``interval`` steps
    (velocities put on step with ``half_kick`` as in :class:`CGMappingReporter`)."""

    def __init__(
        self,
        interval: int,
        writer_for_step: Callable[[int], H5MDWriter],
        dt,
        half_kick: np.ndarray | None = None,
    ):
        self.interval = int(interval)
        self.writer_for_step = writer_for_step
        self.dt = float(dt)
        self.half_kick = half_kick

    def describeNextReport(self, simulation):
        return (_steps_to_next(simulation, self.interval), True, True, True, False, False)

    def report(self, simulation, state) -> None:
        step = int(simulation.currentStep)
        positions, velocities, forces, box = on_step_arrays(state, self.half_kick)
        self.writer_for_step(step).append(
            step, step * self.dt, positions, velocity=velocities, force=forces, box=box
        )


class ThermoReporter:
    """Records step, kinetic, potential and total energy (kJ/mol), temperature (K) and the
    virial pressure (kJ mol⁻¹ nm⁻³) every ``interval`` steps.

    ``pressure(context, kinetic_energy)`` computes the pressure; ``energy_shift`` adds what the
    force field's reported energy lacks (the +ε per WCA pair inside the cutoff, DESIGN §3).
    """

    def __init__(
        self,
        interval: int,
        dof: int,
        pressure: Callable | None = None,
        energy_shift: Callable | None = None,
    ):
        self.interval = int(interval)
        self.dof = int(dof)
        self.pressure = pressure
        self.energy_shift = energy_shift
        self.rows: list[tuple[int, float, float, float, float, float]] = []

    def describeNextReport(self, simulation):
        wrap = self.energy_shift is not None
        return (_steps_to_next(simulation, self.interval), wrap, False, False, True, False)

    def report(self, simulation, state) -> None:
        from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

        kinetic = state.getKineticEnergy().value_in_unit(unit.kilojoule_per_mole)
        potential = state.getPotentialEnergy().value_in_unit(unit.kilojoule_per_mole)
        if self.energy_shift is not None:
            positions, _, _, box = state_arrays(state)
            potential += float(self.energy_shift(positions, box))
        temperature = 2.0 * kinetic / (self.dof * BOLTZMANN_KJ_PER_MOL_K)
        pressure = np.nan
        if self.pressure is not None:
            pressure = float(self.pressure(simulation.context, kinetic))
        self.rows.append(
            (
                int(simulation.currentStep),
                kinetic,
                potential,
                kinetic + potential,
                temperature,
                pressure,
            )
        )

    def as_arrays(self) -> dict[str, np.ndarray]:
        cols = list(zip(*self.rows, strict=True)) if self.rows else [[]] * 6
        names = ("step", "kinetic_energy", "potential_energy", "total_energy", "temperature")
        out = {name: np.asarray(col) for name, col in zip(names, cols[:5], strict=True)}
        out["pressure"] = np.asarray(cols[5])
        return out
