"""OpenMM reporters that map on the fly and store trajectories as H5MD (docs/design.md §3, §4).

Each follows OpenMM's reporter protocol (``describeNextReport(simulation)`` and
``report(simulation, state)``), so it can be added to any ``openmm.app.Simulation``. Reports
fall on multiples of the interval in the simulation's step counter (``simulation.currentStep``),
so a resumed run reports on the same steps as an uninterrupted one.
"""

from __future__ import annotations

import functools
import os
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import openmm
from openmm import unit

from mzdpd.io.h5md import H5MDWriter

_NM = unit.nanometer
_VEL = unit.nanometer / unit.picosecond
_FORCE = unit.kilojoule_per_mole / unit.nanometer


def lower_to_idle_priority() -> bool:
    """Put the calling thread in Linux's ``SCHED_IDLE`` class: it then runs only on a core no
    other thread wants, and gives way at once when one does. Returns whether it could (not on
    other systems, where priorities are per process and would slow OpenMM too)."""
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_IDLE"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # 0: this thread (Linux)
    except OSError:
        return False
    return True


@functools.cache
def idle_priority_available() -> bool:
    """Whether a thread here can lower itself to idle priority (tried once, on a thread made
    for the purpose)."""
    result: list[bool] = []
    probe = threading.Thread(target=lambda: result.append(lower_to_idle_priority()))
    probe.start()
    probe.join()
    return bool(result and result[0])


#: Seconds the thread driving OpenMM waits for the oldest queued frame before it decides the
#: idle-priority mapper is starved and raises it to normal priority.
STARVED_MAPPER_WAIT_S = 2.0


def _mapper_thread_setup(native_ids: list[int]) -> None:
    """The mapper worker maps on one numba thread (numba's thread count is per calling thread)
    at idle priority: it uses the cycles OpenMM's threads leave idle between their barriers
    and never delays them. At normal priority it preempted them mid-step, and with two
    OpenMM threads on two cores a frame with pair forces cost more than mapping inline.
    Its kernel thread id goes to ``native_ids`` so that a starved worker can be raised
    (:meth:`CGMappingReporter._wait_for_oldest`)."""
    import numba

    numba.set_num_threads(1)
    native_ids.append(threading.get_native_id())
    lower_to_idle_priority()


def raise_to_normal_priority(native_id: int) -> bool:
    """Move the thread ``native_id`` back to Linux's normal class (``SCHED_OTHER``). Returns
    whether it could."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(native_id, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        return False
    return True


def _steps_to_next(simulation, interval: int) -> int:
    return interval - simulation.currentStep % interval


def _values(quantity, unit_: unit.Unit) -> np.ndarray:
    """The float64 numbers of a numpy Quantity in ``unit_``. A State's arrays already come in
    OpenMM's units, and ``value_in_unit`` would deep-copy them (about 0.1 ms a frame for 6100
    atoms, in the MD loop): take the array itself then."""
    if quantity.unit == unit_:
        return np.asarray(quantity._value, dtype=np.float64)
    return np.asarray(quantity.value_in_unit(unit_), dtype=np.float64)


def state_arrays(state) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray]:
    """Positions (nm), velocities (nm/ps), forces (kJ mol⁻¹ nm⁻¹) and box edges (nm) of an
    OpenMM State as float64 numpy arrays (None for what the state does not hold)."""
    held = state.getDataTypes()  # a bit mask: no exception raised and caught per frame
    positions = _values(state.getPositions(asNumpy=True), _NM)
    velocities = None
    if held & openmm.State.Velocities:
        velocities = _values(state.getVelocities(asNumpy=True), _VEL)
    forces = None
    if held & openmm.State.Forces:
        forces = _values(state.getForces(asNumpy=True), _FORCE)
    vectors = _values(state.getPeriodicBoxVectors(asNumpy=True), _NM)
    box = np.array([vectors[0, 0], vectors[1, 1], vectors[2, 2]], dtype=np.float64)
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
    atom, (N, 1), see :func:`mzdpd.md.run.half_kick`) is given for a leapfrog integrator.

    A leapfrog State holds x(t) and v(t − Δt/2), and asking OpenMM for F(t) costs a full force
    evaluation (about 1.4 ms a frame for the 6100-bead melt, as much as the step itself). So a
    leapfrog frame is read in two halves, x(t) and v(t − Δt/2) at step t and v(t + Δt/2) at
    step t + 1, and the force the integrator already applied is taken from the kick:

        F(t) = m [v(t + Δt/2) − v(t − Δt/2)] / Δt,   v(t) = [v(t − Δt/2) + v(t + Δt/2)] / 2,

    exact for OpenMM's ``VerletIntegrator`` without constraints (the CPU platform keeps
    velocities in double precision: the recovered force equals ``getForces`` to 3e-13
    relative). A frame still open when the run stops at step t (a checkpoint, the end of the
    run) is completed by :meth:`flush` with F(t) from ``getForces``.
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
        starved_after_s: float = STARVED_MAPPER_WAIT_S,
    ):
        self.mapper = mapper
        self.interval = int(interval)
        self.writer_for_step = writer_for_step
        self.dt = float(dt)
        self.half_kick = half_kick
        # forces from the velocity change need every mass (a massless particle's kick is 0)
        self._forces_from_kick = half_kick is not None and bool(np.all(half_kick > 0.0))
        # m / Δt per atom: F(t) = m [v(t + Δt/2) − v(t − Δt/2)] / Δt = Δv / (2 half_kick)
        self._mass_per_dt = 0.5 / half_kick if self._forces_from_kick else None
        self._open_frame: tuple | None = None  # step, x(t), v(t − Δt/2), box, simulation
        # OpenMM releases the GIL while it steps: a worker thread maps and writes the frames
        # meanwhile, in order, so the files are those of the serial reporter
        self._pool = None
        self._pending: deque[Future] = deque()
        self._max_pending = int(max_pending)
        self._worker_ids: list[int] = []
        self.starved_after_s = float(starved_after_s)
        self.worker_raised = False  # whether a starved idle-priority worker was raised
        if background:
            self._pool = ThreadPoolExecutor(
                max_workers=1,
                thread_name_prefix="mzdpd-mapper",
                initializer=_mapper_thread_setup,
                initargs=(self._worker_ids,),
            )

    def describeNextReport(self, simulation):
        if self._open_frame is not None:  # the second half: v(t + Δt/2), one step on
            return (1, False, True, False, False, True)
        forces = not self._forces_from_kick
        return (_steps_to_next(simulation, self.interval), True, True, forces, False, True)

    def report(self, simulation, state) -> None:
        step = int(simulation.currentStep)
        if self._open_frame is not None:
            opened_at, positions, v_before, box, _ = self._open_frame
            if step != opened_at + 1:
                raise RuntimeError(
                    f"CG frame opened at step {opened_at} closed at step {step}: the leapfrog "
                    "force needs the very next step"
                )
            self._open_frame = None
            v_after = _values(state.getVelocities(asNumpy=True), _VEL)
            forces = np.subtract(v_after, v_before)
            forces *= self._mass_per_dt
            velocities = np.add(v_before, v_after)
            velocities *= 0.5
            self._submit(opened_at, positions, velocities, forces, box)
            return
        if self._forces_from_kick:
            positions, velocities, forces, box = state_arrays(state)
            if forces is None:  # another reporter did not ask for them on this step
                self._open_frame = (step, positions, velocities, box, simulation)
                return
            self._submit(step, positions, velocities + self.half_kick * forces, forces, box)
            return
        self._submit(step, *on_step_arrays(state, self.half_kick))

    def _submit(self, step, positions, velocities, forces, box) -> None:
        if self._pool is None:
            self._map_and_write(step, positions, velocities, forces, box)
            return
        while len(self._pending) >= self._max_pending:
            self._wait_for_oldest()
        self._pending.append(
            self._pool.submit(self._map_and_write, step, positions, velocities, forces, box)
        )

    def _close_open_frame(self) -> None:
        """Complete a frame whose second half will not come (the run stopped at its step)."""
        if self._open_frame is None:
            return
        step, positions, velocities, box, simulation = self._open_frame
        self._open_frame = None
        if int(simulation.currentStep) != step:
            raise RuntimeError(
                f"CG frame opened at step {step} cannot be completed at step "
                f"{simulation.currentStep}: the simulation moved on without reporting"
            )
        state = simulation.context.getState(getForces=True)
        forces = _values(state.getForces(asNumpy=True), _FORCE)
        self._submit(step, positions, velocities + self.half_kick * forces, forces, box)

    def discard_open_frame(self) -> None:
        """Forget a half-read frame (a run stopped by an error: its segment is thrown away)."""
        self._open_frame = None

    def flush(self) -> None:
        """Complete an open frame, then wait until every frame reported so far is written
        (re-raising a worker's error)."""
        self._close_open_frame()
        while self._pending:
            self._wait_for_oldest()

    def _wait_for_oldest(self) -> None:
        """Wait for the oldest queued frame (re-raising its error). An idle-priority worker
        runs only on a core nobody else wants: on a machine whose cores other processes keep
        busy it gets no cycles at all, and OpenMM, waiting here for a free queue slot, stalls
        with it (seen at a load of 12 on 2 cores: 11 CPU-s of MD in 20 minutes, and an
        interrupted run could not finish its last frames). After ``starved_after_s`` the
        worker is raised to normal priority for the rest of the run: then it competes with
        OpenMM as inline mapping would, which is slower on an idle machine but never stalls."""
        oldest = self._pending[0]
        if not self.worker_raised:
            try:
                oldest.result(timeout=self.starved_after_s)
            except TimeoutError:
                if not oldest.done():  # (done: the frame's own error, re-raised below)
                    self.worker_raised = any(raise_to_normal_priority(t) for t in self._worker_ids)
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
    force field's reported energy lacks (the +ε per WCA pair inside the cutoff, docs/design.md §3).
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
