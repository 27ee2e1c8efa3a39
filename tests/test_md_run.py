"""The MD stage end to end on a tiny star melt: outputs, on-the-fly vs offline mapping, and a
killed run that resumes to the same files as an uninterrupted one."""

from __future__ import annotations

import os
import threading

import h5py
import numpy as np
import pytest

from mzdpd.io.h5md import open_universe, read_h5md, read_pair_forces
from mzdpd.mapping import Mapper, MappingScheme, map_trajectory
from mzdpd.md import run as md_run
from mzdpd.md.run import MDSettings, run_md
from mzdpd.md.systems import build_star_melt


@pytest.fixture(scope="module")
def melt():
    return build_star_melt(n_stars=4, arms=3, beads_per_arm=3, density=0.85, seed=11)


def settings(**kw) -> MDSettings:
    base = dict(
        dt=0.005,
        equilibration_steps=200,
        production_steps=300,
        cg_interval=10,
        atom_interval=50,
        thermo_interval=50,
        checkpoint_interval=100,
        platform="CPU",
        threads=1,
        seed=3,
    )
    base.update(kw)
    return MDSettings(**base)


def mapper_for(melt) -> Mapper:
    scheme = MappingScheme.per_molecule(melt.molecule_of_atom, melt.masses)
    return Mapper(scheme, melt.nonbonded, 1.7)


def test_md_stage_writes_cg_and_atom_trajectories(melt, tmp_path):
    result = run_md(melt, settings(), mapper_for(melt), tmp_path / "md")
    cg = read_h5md(tmp_path / "md" / "cg.h5md", group="trajectory")
    assert cg.n_frames == 30 and cg.position.shape == (30, 4, 3)
    assert cg.velocity is not None and cg.force is not None
    np.testing.assert_array_equal(cg.step, np.arange(10, 301, 10))
    # momentum-conserving production: total bead momentum stays at its (zero) start value
    momentum = (cg.velocity * cg.masses[None, :, None]).sum(axis=1)
    assert np.abs(momentum).max() < 1e-3
    atoms = read_h5md(tmp_path / "md" / "atoms.h5md", group="trajectory")
    assert atoms.n_frames == 6
    for name, n in (("cg.h5md", 4), ("atoms.h5md", melt.n_atoms)):
        u = open_universe(tmp_path / "md" / name, convert_units=False)
        ts = u.trajectory[-1]
        assert u.atoms.n_atoms == n and ts.has_velocities and ts.has_forces
    summary = result.summary
    assert np.isfinite(summary["temperature"]["mean"]) and np.isfinite(summary["pressure"]["mean"])
    assert "energy_drift_kT_per_atom_per_ns" in summary
    assert not (tmp_path / "md" / "work").exists()


def test_on_the_fly_and_offline_mapping_agree(melt, tmp_path):
    mapper = mapper_for(melt)
    run_md(melt, settings(), mapper, tmp_path / "md")
    offline = tmp_path / "offline.h5md"
    map_trajectory(
        tmp_path / "md" / "atoms.h5md",
        None,
        mapper.scheme,
        offline,
        nonbonded=melt.nonbonded,
        cg_cutoff=1.7,
    )
    live = read_h5md(tmp_path / "md" / "cg.h5md", group="trajectory")
    off = read_h5md(offline, group="trajectory")
    for k, step in enumerate(off.step):
        j = int(np.flatnonzero(live.step == step)[0])
        np.testing.assert_allclose(off.position[k], live.position[j], atol=1e-5)
        np.testing.assert_allclose(off.velocity[k], live.velocity[j], atol=1e-5)
        np.testing.assert_allclose(off.force[k], live.force[j], rtol=1e-4, atol=1e-3)
    live_pairs = read_pair_forces(tmp_path / "md" / "cg.h5md")
    off_pairs = read_pair_forces(offline)
    j = int(np.flatnonzero(live.step == off.step[-1])[0])
    np.testing.assert_array_equal(
        off_pairs.frame(off.n_frames - 1).pairs, live_pairs.frame(j).pairs
    )


def _kill_after_first_checkpoint(monkeypatch):
    calls = {"n": 0}
    original = md_run._simulate_with_bar

    def interrupted(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:  # after the first checkpoint, half way through the second block
            original(args[0], 50, *args[2:], **kwargs)
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(md_run, "_simulate_with_bar", interrupted)
    return original


@pytest.mark.parametrize("platform", ["Reference", "CPU"])
def test_killed_run_resumes_to_the_same_files(melt, tmp_path, monkeypatch, platform):
    """Bit-identical on both platforms. The CPU platform reorders its work when a context is
    made (atoms sorted for the neighbour list), so a resumed run would leave the uninterrupted
    one at round-off and then diverge (chaos); the MD stage re-creates its context after each
    checkpoint, so both runs continue from the same freshly made context."""
    run_md(melt, settings(platform=platform), mapper_for(melt), tmp_path / "whole")
    original = _kill_after_first_checkpoint(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        run_md(melt, settings(platform=platform), mapper_for(melt), tmp_path / "resumed")
    assert not (tmp_path / "resumed" / "cg.h5md").exists()
    assert (tmp_path / "resumed" / "work" / "production.chk").exists()
    monkeypatch.setattr(md_run, "_simulate_with_bar", original)
    run_md(melt, settings(platform=platform), mapper_for(melt), tmp_path / "resumed")
    for name in ("cg.h5md", "atoms.h5md"):
        with h5py.File(tmp_path / "whole" / name) as a, h5py.File(tmp_path / "resumed" / name) as b:
            for element in ("position", "velocity", "force"):
                path = f"particles/trajectory/{element}/value"
                assert a[path].shape == b[path].shape
                np.testing.assert_array_equal(a[path][()], b[path][()])


def test_leapfrog_production_is_velocity_verlet(melt):
    """The NVE production of an unconstrained system runs OpenMM's leapfrog VerletIntegrator,
    started at v(−Δt/2) and read back on step with the half kick: the same trajectory and
    on-step velocities as a velocity-Verlet CustomIntegrator from the same (x, v), to round-off.
    """
    import openmm

    from mzdpd.md.reporters import on_step_arrays, state_arrays

    integrator, leapfrog = md_run.production_integrator(melt.system, settings(), 120.0)
    assert leapfrog and isinstance(integrator, openmm.VerletIntegrator)
    kick = md_run.half_kick(melt.system, 0.005)
    platform, properties = md_run.make_platform("Reference", 0, "double")
    start = openmm.Context(melt.system, openmm.VerletIntegrator(0.005), platform, properties)
    start.setPositions(melt.positions)
    openmm.LocalEnergyMinimizer.minimize(start, 10.0)
    start.setVelocitiesToTemperature(120.0, 5)
    x0, v0, f0, _ = state_arrays(
        start.getState(getPositions=True, getVelocities=True, getForces=True)
    )
    ends = []
    for integ, v_start in (
        (md_run.velocity_verlet_integrator(0.005), v0),
        (integrator, v0 - kick * f0),
    ):
        context = openmm.Context(melt.system, integ, platform, properties)
        context.setPositions(x0)
        context.setVelocities(v_start)
        integ.step(200)
        state = context.getState(getPositions=True, getVelocities=True, getForces=True)
        ends.append(on_step_arrays(state, kick if integ is integrator else None))
    (x_vv, v_vv, _, _), (x_lf, v_lf, _, _) = ends
    np.testing.assert_allclose(x_lf, x_vv, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v_lf, v_vv, rtol=0, atol=1e-8)
    # without the half kick the leapfrog velocities are measurably off step
    assert np.abs(state_arrays(state)[1] - v_vv).max() > 1e-4


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's")
def test_background_mapper_runs_at_idle_priority(melt):
    """The mapper worker takes only the cycles OpenMM's threads leave idle: Linux SCHED_IDLE,
    one numba thread; the thread that drives OpenMM keeps its normal priority."""
    import numba

    from mzdpd.md.reporters import CGMappingReporter, idle_priority_available

    assert idle_priority_available()
    scheme = MappingScheme.per_molecule(melt.molecule_of_atom, melt.masses)
    reporter = CGMappingReporter(
        Mapper(scheme, None, 2.0), 10, lambda _s: None, 0.005, background=True
    )
    try:
        policy, threads = reporter._pool.submit(
            lambda: (os.sched_getscheduler(0), numba.get_num_threads())
        ).result()
    finally:
        reporter.close()
    assert policy == os.SCHED_IDLE
    assert threads == 1
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_integrators_use_the_constraint_tolerance():
    """OpenMM's default constraint tolerance (1e-5) made constrained NVE drift 0.015 k_BT per
    atom per ns (TraPPE neopentane); every MD integrator takes md.constraint_tolerance."""
    import openmm

    system = openmm.System()
    for _ in range(2):
        system.addParticle(15.0)
    system.addConstraint(0, 1, 0.154)
    for production in ("nve", "nose_hoover"):
        settings = MDSettings(
            dt=0.002,
            equilibration_steps=0,
            production_steps=1,
            production=production,
            constraint_tolerance=3e-8,
        )
        integrator, _ = md_run.production_integrator(system, settings, 260.0)
        assert integrator.getConstraintTolerance() == pytest.approx(3e-8)
    default = MDSettings(dt=0.002, equilibration_steps=0, production_steps=1)
    assert default.constraint_tolerance == 1e-7
    with pytest.raises(md_run.MDError, match="constraint_tolerance"):
        MDSettings(dt=0.002, equilibration_steps=0, production_steps=1, constraint_tolerance=0.0)


def test_segments_join_block_by_block(tmp_path, monkeypatch):
    """The MD stage joins its checkpoint segments a few frames at a time (whole segments of
    neopentane's pair forces held 2.7 GB): the joined file holds every frame, in order."""
    from mzdpd.io.h5md import H5MDWriter

    monkeypatch.setattr(md_run, "_JOIN_BLOCK_FRAMES", 3)
    rng = np.random.default_rng(4)

    def make_writer(path):
        return H5MDWriter(path, n_particles=4, box=[3.0, 3.0, 3.0], group="trajectory")

    segments, step = [], 0
    for s, n_frames in enumerate((7, 5)):
        with make_writer(tmp_path / f"cg.{s:05d}.h5md") as writer:
            for _ in range(n_frames):
                x, v, f = rng.random((3, 4, 3))
                writer.append(step, 0.01 * step, x, velocity=v, force=f)
                pairs = np.array([[0, 1], [1, 3], [2, 3]])[: step % 4]
                writer.append_pair_forces(
                    step, 0.01 * step, pairs, rng.random((len(pairs), 3)), rng.random(len(pairs))
                )
                step += 10
        segments.append(tmp_path / f"cg.{s:05d}.h5md")
    joined = tmp_path / "cg.h5md"
    assert md_run._join_segments(segments, joined, make_writer, with_pairs=True) == 12
    out, out_pairs = read_h5md(joined, group="trajectory"), read_pair_forces(joined)
    parts = [read_h5md(p, group="trajectory") for p in segments]
    np.testing.assert_array_equal(out.step, np.arange(12) * 10)
    np.testing.assert_array_equal(out.force, np.concatenate([p.force for p in parts]))
    np.testing.assert_array_equal(out.velocity, np.concatenate([p.velocity for p in parts]))
    frames = [fr for p in segments for fr in read_pair_forces(p)]
    assert out_pairs.n_frames == 12
    for k, frame in enumerate(frames):
        np.testing.assert_array_equal(out_pairs.frame(k).pairs, frame.pairs)
        np.testing.assert_array_equal(out_pairs.frame(k).values, frame.values)


def test_a_starved_idle_priority_mapper_is_raised_to_normal_priority(melt):
    """An idle-priority worker gets no cycles on a machine whose cores are all busy, and OpenMM,
    waiting for a free queue slot, would stall with it: when the oldest frame waits longer than
    ``starved_after_s`` the worker goes back to SCHED_OTHER, and every frame is still written, in
    order. The segment selector below holds the worker on its first frame until the driving
    thread has given up waiting, as a starved worker would be held."""
    from mzdpd.md.reporters import CGMappingReporter, idle_priority_available

    assert idle_priority_available()
    scheme = MappingScheme.per_molecule(melt.molecule_of_atom, melt.masses)
    release = threading.Event()
    written: list[int] = []

    class Segment:
        def append(self, step, *args, **kwargs):
            written.append(step)

    def writer_for_step(step):
        release.wait(timeout=30.0)
        return Segment()

    reporter = CGMappingReporter(
        Mapper(scheme, None, 1.0),
        10,
        writer_for_step,
        0.005,
        background=True,
        max_pending=1,
        starved_after_s=0.2,
    )
    x = melt.positions
    box = np.asarray(melt.box, dtype=float)
    v = np.zeros_like(x)
    try:
        assert reporter._pool.submit(lambda: os.sched_getscheduler(0)).result() == os.SCHED_IDLE
        reporter._submit(0, x, v, np.zeros_like(x), box)
        timer = threading.Timer(1.0, release.set)
        timer.start()
        reporter._submit(10, x, v, np.zeros_like(x), box)  # waits > 0.2 s: raises the worker
        policy = reporter._pool.submit(lambda: os.sched_getscheduler(0)).result()
    finally:
        release.set()
        reporter.close()
    assert reporter.worker_raised
    assert policy == os.SCHED_OTHER
    assert written == [0, 10]


def test_plain_stepping_is_timed_after_the_production_and_changes_no_output(
    melt, tmp_path, monkeypatch
):
    """The MD cost of the speed-up: the production dynamics alone, timed after the production
    from its final state, so the trajectories equal those of a run without the timing block."""
    timed = run_md(melt, settings(), mapper_for(melt), tmp_path / "timed").summary
    plain = timed["plain_stepping"]
    assert plain["steps"] % md_run.PLAIN_TIMING_BLOCK == 0
    assert (
        plain["cpu_seconds"] >= md_run.PLAIN_TIMING_SECONDS
        or plain["steps"] == md_run.PLAIN_TIMING_MAX_STEPS
        or plain["wall_seconds"] >= 10 * md_run.PLAIN_TIMING_SECONDS
    )
    assert plain["simulated_ps"] == pytest.approx(plain["steps"] * 0.005)
    per_ps = plain["cpu_seconds"] / plain["simulated_ps"]
    assert plain["cpu_seconds_per_ps"] == pytest.approx(per_ps)
    assert plain["cpu_seconds"] > 0 and plain["threads"] == 1
    monkeypatch.setattr(md_run, "time_plain_stepping", lambda *args, **kw: None)
    untimed = run_md(melt, settings(), mapper_for(melt), tmp_path / "untimed").summary
    assert untimed["plain_stepping"] is None
    for name in ("cg.h5md", "atoms.h5md"):
        with h5py.File(tmp_path / "timed" / name) as a, h5py.File(tmp_path / "untimed" / name) as b:
            for element in ("position", "velocity", "force"):
                path = f"particles/trajectory/{element}/value"
                np.testing.assert_array_equal(a[path][()], b[path][()])
    assert timed["temperature"] == untimed["temperature"]


def test_nve_production_starts_at_the_canonical_mean_energy(melt, tmp_path):
    """The NVE production runs at E* = ⟨U⟩ + (f/2) k_BT of the equilibration's second half, not
    at the energy the Langevin run ended with (which differs from E* by a thermal fluctuation,
    √(k_BT² C_V) ~ several k_BT here): the production's total energy stays at E*, to the
    integrator's energy fluctuation, and the summary records the target and the measured k_BT."""
    import h5py as h5

    s = settings(equilibration_steps=600, thermo_interval=10)
    summary = run_md(melt, s, mapper_for(melt), tmp_path / "md").summary
    start = summary["nve_start"]
    dof = md_run.degrees_of_freedom(melt.system)
    assert start["samples"] == 30 and start["dof"] == dof
    assert start["energy"] == pytest.approx(start["potential_mean"] + 0.5 * dof * melt.kT)
    assert start["error"] > 0 and start["velocity_scale"] != 1.0
    with h5.File(tmp_path / "md" / "md_thermo.h5") as f:
        energy = f["total_energy"][()]
    # the equilibrated state's own energy: U at the start plus its kinetic energy before scaling
    equilibrated = start["potential_start"] + start["kinetic_before"]
    assert abs(equilibrated - start["energy"]) > 0.5 * melt.kT  # the fluctuation removed
    # velocity Verlet's energy fluctuates by ~0.05 k_BT here (dt = 0.005 ps); the Langevin end
    # state was 5.5 k_BT off E*
    np.testing.assert_allclose(energy, start["energy"], rtol=0, atol=0.3 * melt.kT)
    assert summary["kT_target"] == melt.kT
    kT = summary["kT_measured"]
    assert kT["mean"] == pytest.approx(summary["temperature"]["mean"] * 0.0083144626, rel=1e-6)
