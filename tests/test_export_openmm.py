"""Export of a CGModel to OpenMM (mzdpd.export.openmm, issue #7).

The round trip is tested where it can fail: two bead types of different masses, three pairs
with asymmetric cutoffs (0.7, 1.0, 1.1 nm), a tabulated force that is not a spline of its own
nodes, harmonic, FENE and tabulated bonds. OpenMM's forces (Reference platform) must equal the
built-in engine's conservative + bonded forces to the spline accuracy the export reports, and
its virial pressure the engine's. The friction mapping is checked on OpenMM's own pair update.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import openmm
import pytest

from mzdpd.analysis import MeanSquaredDisplacement
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.export.openmm import (
    OpenMMExportError,
    OpenMMExportWarning,
    export_openmm,
)
from mzdpd.model import (
    BondType,
    CGModel,
    GrootWarrenForce,
    PairInteraction,
    TabulatedForce,
    TabulatedFriction,
    WeightFriction,
)
from mzdpd.model.friction_fit import fit_weight_form

SER = openmm.XmlSerializer
R_AB = np.linspace(0.0, 1.1, 60)


def two_type_model(perpendicular: bool = False) -> CGModel:
    """A (1 amu) and B (2.5 amu); cutoffs AA 1.0, AB 1.1, BB 0.7 nm; three bond kinds."""
    f_ab = 40.0 * (1.0 - R_AB / 1.1) ** 2 + 5.0 * np.cos(6.0 * R_AB)  # f(r_c) != 0: a jump
    r_bond = np.linspace(0.0, 1.2, 40)
    return CGModel(
        ("A", "B"),
        (1.0, 2.5),
        (
            PairInteraction("A", "A", 1.0, GrootWarrenForce(25.0), WeightFriction(4.5)),
            PairInteraction(
                "A",
                "B",
                1.1,
                TabulatedForce(R_AB, f_ab),
                TabulatedFriction(R_AB, 3.0 * np.clip(1.0 - R_AB / 1.1, 0, None) ** 1.5),
                WeightFriction(1.0) if perpendicular else None,
            ),
            PairInteraction("B", "B", 0.7, GrootWarrenForce(40.0), WeightFriction(2.0)),
        ),
        (
            BondType("h", "harmonic", k=200.0, r0=0.5),
            BondType("f", "fene", k=30.0, r0=1.5),
            BondType("t", "table", r=r_bond, force_values=-150.0 * (r_bond - 0.6)),
        ),
    )


def bonded_state(seed: int, n: int = 240, table_bonds: bool = False) -> State:
    """Random beads with 31 bonds (one across the periodic boundary): harmonic and FENE, and
    with ``table_bonds`` every third bond tabulated."""
    rng = np.random.default_rng(seed)
    box = (n / 3.0) ** (1.0 / 3.0) * np.array([1.0, 1.05, 0.95])
    pos = rng.random((n, 3)) * box
    types = np.repeat([0, 1], [n // 2, n - n // 2])
    bonds = np.array([[i, i + 1] for i in range(0, 60, 2)] + [[0, n - 1]])
    pos[bonds[:30, 1]] = pos[bonds[:30, 0]] + rng.normal(size=(30, 3)) * 0.3
    pos[n - 1] = pos[0] + np.array([box[0] - 0.4, 0.2, 0.1])  # a bond across the boundary
    bond_types = np.arange(bonds.shape[0]) % (3 if table_bonds else 2)
    return State(pos, rng.normal(size=(n, 3)), box, types, bonds, bond_types)


def without_friction(model: CGModel) -> CGModel:
    pairs = tuple(
        dataclasses.replace(p, friction_parallel=None, friction_perpendicular=None)
        for p in model.pairs
    )
    return CGModel(model.bead_types, model.masses, pairs, model.bond_types)


def reference_context(system_xml, state_xml=None):
    system = SER.deserialize(open(system_xml).read())
    ctx = openmm.Context(
        system, openmm.VerletIntegrator(0.001), openmm.Platform.getPlatformByName("Reference")
    )
    if state_xml is not None:
        ctx.setState(SER.deserialize(open(state_xml).read()))
    return ctx


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_forces_energy_pressure_match_engine(tmp_path, seed):
    model = two_type_model()
    state = bonded_state(seed)
    out = export_openmm(model, tmp_path / "m.xml", kT=1.0, dt=0.01, seed=seed, state=state)
    assert out.n_bonds == 31 and out.n_particles == 240
    # the export's own spline check: the linear GW forces are reproduced to round-off, the
    # tabulated one to the spline accuracy
    assert out.force_table_error["A-A"] < 1e-8 and out.force_table_error["B-B"] < 1e-8
    assert out.force_table_error["A-B"] < 1e-3

    engine = DPDEngine(without_friction(model), integrator="nve", dt=0.01, kT=0.0, seed=0)
    f_engine = engine.forces(state)
    ctx = reference_context(out.system, out.state)
    s = ctx.getState(getForces=True, getEnergy=True)
    f_openmm = s.getForces(asNumpy=True)._value
    tol = 2.0 * max(out.force_table_error.values()) + 1e-8
    assert np.abs(f_openmm - f_engine).max() <= tol, np.abs(f_openmm - f_engine).max()
    assert np.abs(f_engine).max() > 50.0  # the configuration probes the steep parts

    thermo = engine.run(state, 0).thermo
    u_openmm = s.getPotentialEnergy()._value
    assert u_openmm == pytest.approx(thermo.potential_energy[0], rel=1e-7)

    vctx = reference_context(out.virial_system, out.state)
    w = vctx.getState(getEnergy=True).getPotentialEnergy()._value
    m = np.asarray(model.masses)[state.types]
    mv2 = float((m[:, None] * state.velocities**2).sum())
    p_openmm = (mv2 + w) / (3.0 * state.volume)
    assert p_openmm == pytest.approx(thermo.pressure[0], rel=1e-6)


def test_cpu_platform_forces(tmp_path):
    """The CPU platform (single-precision nonbonded kernels) gives the same forces to ~1e-5."""
    model = two_type_model()
    state = bonded_state(4)
    out = export_openmm(model, tmp_path / "m.xml", kT=1.0, dt=0.01, state=state)
    f_engine = DPDEngine(without_friction(model), integrator="nve", dt=0.01, kT=0.0, seed=0).forces(
        state
    )
    system = SER.deserialize(open(out.system).read())
    cpu = openmm.Platform.getPlatformByName("CPU")
    ctx = openmm.Context(system, openmm.VerletIntegrator(0.001), cpu, {"Threads": "1"})
    ctx.setState(SER.deserialize(open(out.state).read()))
    f_cpu = ctx.getState(getForces=True).getForces(asNumpy=True)._value
    assert np.abs(f_cpu - f_engine).max() < 1e-4 * np.abs(f_engine).max() + 1e-3


def test_table_bond_is_the_models_table(tmp_path):
    """A tabulated bond's OpenMM force is −dU/dr of the model's force table (np.interp)."""
    model = two_type_model()
    bt = model.bond_types[2]
    pairs = tuple(PairInteraction(p.type_a, p.type_b, p.cutoff) for p in model.pairs)
    bonds_only = CGModel(model.bead_types, model.masses, pairs, model.bond_types)
    r = np.array([0.05, 0.3, 0.6, 0.777, 1.1, 1.19])
    n = r.size
    pos = np.zeros((2 * n, 3))
    pos[1::2, 0] = r
    pos[:, 1] = 0.5 * (np.arange(2 * n) // 2)
    state = State(
        pos,
        np.zeros_like(pos),
        np.full(3, 8.0),
        np.zeros(2 * n, dtype=np.int64),
        np.arange(2 * n).reshape(n, 2),
        np.full(n, 2),
    )
    out = export_openmm(bonds_only, tmp_path / "t.xml", kT=1.0, dt=0.01, state=state)
    ctx = reference_context(out.system, out.state)
    f = ctx.getState(getForces=True).getForces(asNumpy=True)._value
    assert f[1::2, 0] == pytest.approx(np.interp(r, bt.r, bt.force_values), abs=1e-6)


def test_table_bond_forces_match_engine(tmp_path):
    model = two_type_model()
    state = bonded_state(1, table_bonds=True)
    out = export_openmm(model, tmp_path / "m.xml", kT=1.0, dt=0.01, state=state)
    f_engine = DPDEngine(without_friction(model), integrator="nve", dt=0.01, kT=0.0, seed=0).forces(
        state
    )
    f_openmm = reference_context(out.system, out.state).getState(getForces=True)
    diff = np.abs(f_openmm.getForces(asNumpy=True)._value - f_engine).max()
    assert diff <= 2.0 * max(out.force_table_error.values()) + 1e-8


def test_pair_cutoffs_are_exact(tmp_path):
    """Two particles scanned across every pair's cutoff: zero force at and beyond r_c."""
    model = without_friction(two_type_model())
    model = CGModel(model.bead_types, model.masses, model.pairs)  # no bonds
    engine = DPDEngine(model, integrator="nve", dt=0.01, kT=0.0, seed=0)
    for types, rc in (([0, 0], 1.0), ([0, 1], 1.1), ([1, 1], 0.7)):
        # type parameters live in the System: rebuild with these two types
        st = State(np.zeros((2, 3)), np.zeros((2, 3)), np.full(3, 4.0), np.array(types))
        o = export_openmm(model, tmp_path / f"p{types[0]}{types[1]}.xml", kT=1.0, dt=0.01, state=st)
        ctx = reference_context(o.system)
        for r in (0.05, 0.5 * rc, rc - 1e-3, rc + 1e-4, rc + 0.05):
            pos = np.array([[1.0, 1.0, 1.0], [1.0 + r, 1.0, 1.0]])
            ctx.setPositions(pos)
            f = ctx.getState(getForces=True).getForces(asNumpy=True)._value
            st.positions[:] = pos
            fe = engine.forces(st)
            assert f[1, 0] == pytest.approx(fe[1, 0], abs=1e-3), (types, r)
            if r >= rc:
                assert f[1, 0] == 0.0


def test_friction_fit_reported_and_in_integrator(tmp_path):
    model = two_type_model()
    out = export_openmm(model, tmp_path / "m.xml", kT=1.0, dt=0.01, seed=3, state=bonded_state(1))
    by_pair = {f.pair: f for f in out.friction}
    # weight forms with s = 2 are exact; OpenMM's f = gamma0 / (2 mu)
    assert by_pair["A-A"].relative_error < 1e-12 and by_pair["A-A"].openmm_friction == 4.5
    assert by_pair["B-B"].openmm_friction == pytest.approx(2.0 / (2.0 * 1.25))
    # the (1 - r/rc)^1.5 friction is not of OpenMM's form: fitted with s = 2, error reported
    ab = by_pair["A-B"]
    r = np.linspace(0.0, 1.1, 2001)
    g = model.tabulate(2001).friction_parallel[1, :2001]
    ref = fit_weight_form(r, g, 1.1, exponent=2.0)
    assert ab.gamma0 == pytest.approx(ref.gamma) and ab.relative_error == ref.relative_error
    assert 0.05 < ab.relative_error < 0.3
    assert ab.openmm_friction == pytest.approx(ab.gamma0 / (2.0 * (2.5 / 3.5)))
    integ = SER.deserialize(open(out.integrator).read())
    pairs = {}
    for k in range(integ.getNumTypePairs()):
        a, b, fr, rc = integ.getTypePairParameters(k)
        pairs[(min(a, b), max(a, b))] = (fr, rc)
    assert pairs[(0, 1)] == pytest.approx((ab.openmm_friction, 1.1))
    assert pairs[(1, 1)] == pytest.approx((0.8, 0.7))
    assert integ.getTemperature()._value == pytest.approx(1.0 / 0.00831446261815324)
    meta = json.loads(open(out.metadata).read())
    assert meta["export"]["friction"][1]["relative_error"] == ab.relative_error
    with pytest.raises(OpenMMExportError, match="A-B"):
        export_openmm(
            model,
            tmp_path / "x.xml",
            kT=1.0,
            dt=0.01,
            state=bonded_state(1),
            max_friction_error=0.05,
        )


def test_perpendicular_friction_warned_not_dropped(tmp_path):
    model = two_type_model(perpendicular=True)
    with pytest.warns(OpenMMExportWarning, match="A-B.*NOT exported|NOT exported.*A-B"):
        out = export_openmm(model, tmp_path / "m.xml", kT=1.0, dt=0.01, state=bonded_state(1))
    (lost,) = out.unexported_perpendicular
    assert lost.pair == "A-B" and lost.gamma0 == pytest.approx(1.0) and lost.exponent == 2.0
    with pytest.raises(OpenMMExportError, match="friction_perpendicular"):
        export_openmm(
            model, tmp_path / "s.xml", kT=1.0, dt=0.01, state=bonded_state(1), strict=True
        )


def test_openmm_pair_friction_is_the_engines(tmp_path):
    """One DPDIntegrator step of an A-B pair at (almost) zero temperature and no conservative
    force: the relative velocity along e decays by exp(−γ∥(r) Δt / μ), the engine's exact pair
    update, with the unequal masses 1 and 2.5 amu."""
    gamma0, rc, dt = 6.0, 1.1, 0.02
    model = CGModel(
        ("A", "B"),
        (1.0, 2.5),
        (
            PairInteraction("A", "A", 1.0),
            PairInteraction("A", "B", rc, friction_parallel=WeightFriction(gamma0)),
            PairInteraction("B", "B", 1.0),
        ),
    )
    mu = 2.5 / 3.5
    x = np.array([[1.0, 1.0, 1.0], [1.4, 1.0, 1.0]])
    v = np.array([[1.0, 0.3, 0.0], [-0.5, 0.0, 0.2]])
    state = State(x, v, np.full(3, 5.0), np.array([0, 1]))
    out = export_openmm(model, tmp_path / "f.xml", kT=1e-12, dt=dt, state=state)
    system = SER.deserialize(open(out.system).read())
    integ = SER.deserialize(open(out.integrator).read())
    ctx = openmm.Context(system, integ, openmm.Platform.getPlatformByName("Reference"))
    ctx.setState(SER.deserialize(open(out.state).read()))
    integ.step(1)
    v1 = ctx.getState(getVelocities=True).getVelocities(asNumpy=True)._value
    half = x + 0.5 * dt * v  # OpenMM applies the pair update after a half drift
    d = half[0] - half[1]
    r_half = float(np.linalg.norm(d))
    e = d / r_half
    decay = np.exp(-gamma0 * (1.0 - r_half / rc) ** 2 * dt / mu)
    du = (decay - 1.0) * float((v[0] - v[1]) @ e)  # change of the relative velocity along e
    expected = v + np.array([[mu / 1.0], [-mu / 2.5]]) * du * e
    assert v1 == pytest.approx(expected, rel=1e-6, abs=1e-7)  # noise at kT = 1e-12
    # no transverse friction in OpenMM: the relative velocity normal to e is unchanged
    w0 = (v[0] - v[1]) - ((v[0] - v[1]) @ e) * e
    w1 = (v1[0] - v1[1]) - ((v1[0] - v1[1]) @ e) * e
    assert w1 == pytest.approx(w0, abs=1e-7)
    p0 = (np.array([1.0, 2.5])[:, None] * v).sum(0)
    assert (np.array([1.0, 2.5])[:, None] * v1).sum(0) == pytest.approx(p0)


def test_run_script_holds_kT(tmp_path):
    """The generated run_openmm.py runs a small GW fluid on the CPU platform and holds kT; its
    pressure is the model's, with the volume term Π₀ = 50 kJ mol⁻¹ nm⁻³ added."""
    model = CGModel(
        ("A",),
        (1.0,),
        (PairInteraction("A", "A", 1.0, GrootWarrenForce(25.0), WeightFriction(4.5)),),
        volume_pressure=50.0,
    )
    out = export_openmm(
        model, tmp_path / "gw.xml", kT=1.0, dt=0.04, seed=11, n_beads=192, density=3.0
    )
    env = dict(os.environ, OPENMM_CPU_THREADS="1")
    proc = subprocess.run(
        [
            sys.executable,
            str(out.script),
            "--steps",
            "400",
            "--equilibration",
            "100",
            "--interval",
            "4",
            "--threads",
            "1",
            "--rdf-interval",
            "25",
            "--n-lags",
            "50",
            "--save-positions",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["kT"] == pytest.approx(1.0, rel=0.1)
    data = np.load(tmp_path / "gw.run.npz")
    assert data["positions"].shape == (100, 192, 3)
    # GW fluid, rho = 3, a = 25: about 23.7 from the pairs, plus Pi0
    assert data["pressure"].mean() - 50.0 == pytest.approx(23.0, rel=0.2)
    assert any("volume term" in n for n in out.notes)
    msd = data["msd"]
    assert msd.shape == (50,) and msd[0] == 0.0 and np.all(np.diff(msd) > 0)
    # the script streams the MSD at every lag, as mzdpd does with linear_lags = None
    ref = MeanSquaredDisplacement(192, 50, 4 * 0.04, linear_lags=None)
    for x in data["positions"]:
        ref.accumulate(x)
    assert msd == pytest.approx(ref.result().msd, rel=1e-10)
    g = data["rdf_g"][0, 0]
    assert g[-20:].mean() == pytest.approx(1.0, abs=0.1)


def test_state_from_h5md_frame(tmp_path):
    """``state`` may be a CG H5MD file (the CLI's --state): its last frame is the start."""
    from mzdpd.io.h5md import H5MDWriter

    model = without_friction(two_type_model())
    model = CGModel(model.bead_types, model.masses, model.pairs)
    st = bonded_state(2)
    with H5MDWriter(
        tmp_path / "cg.h5md",
        n_particles=st.n_particles,
        box=st.box,
        species=st.types,
        species_names=list(model.bead_types),
        store=("position", "velocity"),
    ) as w:
        w.append(0, 0.0, st.positions + 0.1, st.velocities)
        w.append(10, 0.1, st.positions, st.velocities)
    out = export_openmm(model, tmp_path / "h.xml", kT=1.0, dt=0.01, state=tmp_path / "cg.h5md")
    omm_state = SER.deserialize(open(out.state).read())
    assert omm_state.getPositions(asNumpy=True)._value == pytest.approx(st.positions)
    meta = json.loads(open(out.metadata).read())
    assert meta["counts"] == [120, 120] and meta["minimize"] is False


def test_errors_name_the_problem(tmp_path):
    model = two_type_model()
    with pytest.raises(OpenMMExportError, match="bond types"):
        export_openmm(model, tmp_path / "a.xml", kT=1.0, dt=0.01, n_beads=300, density=3.0)
    with pytest.raises(OpenMMExportError, match="half the smallest box edge"):
        small = State(
            np.random.default_rng(0).random((20, 3)) * 2.0,
            np.zeros((20, 3)),
            np.full(3, 2.0),
            np.zeros(20, dtype=np.int64),
            [[0, 1]],
            [0],
        )
        export_openmm(model, tmp_path / "b.xml", kT=1.0, dt=0.01, state=small)
    st = bonded_state(1)
    st.positions[1] = st.positions[0] + np.array([1.6, 0.0, 0.0])  # bond 0-1 is FENE? type 0
    st.bond_types[0] = 1
    with pytest.raises(OpenMMExportError, match="maximum extension"):
        export_openmm(model, tmp_path / "c.xml", kT=1.0, dt=0.01, state=st)
    with pytest.raises(OpenMMExportError, match=r"\.xml"):
        export_openmm(model, tmp_path / "d.txt", kT=1.0, dt=0.01, state=bonded_state(1))
    with pytest.raises(OpenMMExportError, match="initial state"):
        export_openmm(model, tmp_path / "e.xml", kT=1.0, dt=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        export_openmm(model, tmp_path / "ok.xml", kT=1.0, dt=0.01, state=bonded_state(1))
