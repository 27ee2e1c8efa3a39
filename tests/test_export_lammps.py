"""LAMMPS export (mzdpd.export.lammps, ``mzdpd export --to lammps``): files parsed back, and a short
run of the exported deck with the lammps wheel against the built-in engine."""

import math
import re

import numpy as np
import pytest

from mzdpd.cli import main
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.export.lammps import (
    LAMMPS_UNITS,
    ExportError,
    export_lammps,
    read_lammps_dump,
    read_lammps_thermo,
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

KT = 1.0


def gw_fluid(gamma=4.5):
    return CGModel(
        ("W",),
        (1.0,),
        (PairInteraction("W", "W", 1.0, GrootWarrenForce(25.0), WeightFriction(gamma, 2.0)),),
    )


def two_type(friction=True, bb_bond="table"):
    """Two bead types, three different cutoffs, γ⊥ and non-GW exponents, a tabulated force and
    friction, and a harmonic plus a tabulated (or FENE) bond type."""
    r = np.linspace(0.0, 0.8, 81)
    rb = np.linspace(0.0, 1.2, 61)
    fr = friction
    return CGModel(
        ("A", "B"),
        (1.0, 2.0),
        (
            PairInteraction(
                "A", "A", 1.0, GrootWarrenForce(25.0), WeightFriction(4.5, 2.0) if fr else None
            ),
            PairInteraction(
                "A",
                "B",
                0.9,
                GrootWarrenForce(30.0),
                WeightFriction(3.0, 1.0) if fr else None,
                WeightFriction(2.0, 1.5) if fr else None,
            ),
            PairInteraction(
                "B",
                "B",
                0.8,
                TabulatedForce(r, 40.0 * (1.0 - r / 0.8) ** 1.5),
                TabulatedFriction(r, 5.0 * (1.0 - r / 0.8) ** 2) if fr else None,
            ),
        ),
        (
            BondType("AB", "harmonic", k=200.0, r0=0.5),
            BondType("BB", "table", r=rb, force_values=-150.0 * (rb - 0.45))
            if bb_bond == "table"
            else BondType("BB", "fene", k=30.0, r0=1.5),
        ),
    )


def trimers(n_mol, box, seed):
    """A-B-B molecules, bonds at their rest lengths in random directions, velocities at KT."""
    rng = np.random.default_rng(seed)
    pos, types, bonds, bond_types = [], [], [], []
    for m in range(n_mol):
        x0 = rng.random(3) * box
        d1, d2 = rng.normal(size=(2, 3))
        d1 /= np.linalg.norm(d1)
        d2 /= np.linalg.norm(d2)
        pos += [x0, x0 + 0.5 * d1, x0 + 0.5 * d1 + 0.45 * d2]
        types += [0, 1, 1]
        bonds += [(3 * m, 3 * m + 1), (3 * m + 1, 3 * m + 2)]
        bond_types += [0, 1]
    pos, types = np.array(pos), np.array(types)
    masses = np.array([1.0, 2.0])[types]
    vel = rng.normal(size=pos.shape) * np.sqrt(KT / masses)[:, None]
    vel -= (masses[:, None] * vel).sum(0) / masses.sum()
    return State(pos, vel, np.full(3, box), types, np.array(bonds), np.array(bond_types))


# ---- parsers of what was written ----------------------------------------------------------


def parse_pair_tables(path):
    lines = path.read_text().splitlines()
    out, i = {}, 0
    while i < len(lines):
        line = lines[i].strip()
        if not line or line.startswith("#"):
            i += 1
            continue
        keyword = line
        head = lines[i + 1].split()
        n = int(head[1])
        rows = np.array([lines[i + 3 + k].split() for k in range(n)], dtype=float)
        out[keyword] = (head, rows)
        i += 3 + n
    return out


def parse_script(path):
    text = path.read_text()
    coeffs = [line.split() for line in text.splitlines() if line.startswith("pair_coeff")]
    bonds = [line.split("#")[0].split() for line in text.splitlines() if line.startswith("bond_")]
    return text, coeffs, bonds


def parse_data(path):
    lines = path.read_text().splitlines()
    sections, name = {}, None
    for line in lines[1:]:
        body = line.split("#")[0].strip()
        if body in ("Masses", "Atoms", "Velocities", "Bonds"):
            name = body
            sections[name] = []
        elif body and name is not None:
            sections[name].append(body.split())
        elif body and name is None:
            sections.setdefault("header", []).append(body.split())
    return {k: v if k == "header" else np.array(v, dtype=float) for k, v in sections.items()}


# ---- files --------------------------------------------------------------------------------


@pytest.mark.parametrize("units", ["lj", "real"])
def test_pair_tables_are_the_engine_tables_and_consistent(tmp_path, units):
    model = two_type()
    state = trimers(30, 4.0, 1)
    u = LAMMPS_UNITS[units]
    ex = export_lammps(
        model,
        tmp_path,
        state=state,
        kT=KT,
        dt=0.01,
        steps=10,
        seed=3,
        units=units,
        lammps_table_points=1001,
    )
    tables = parse_pair_tables(ex.pair_table_file)
    engine = model.tabulate(2001)
    for row, p in enumerate(model.pairs):
        pe = ex.pairs[row]
        head, t = tables[pe.table_keyword]
        assert head[0] == "N" and head[2] == "RSQ" and int(head[1]) == 1001
        r_in, rc = float(head[3]), float(head[4])
        assert rc == pytest.approx(p.cutoff * u.length, rel=1e-14)
        assert 0.0 < r_in < 0.01 * rc  # a soft core: the floor of the inner cutoff
        # the r column is the grid LAMMPS recomputes: uniform in r^2 from r_in to r_c
        assert np.allclose(t[:, 1] ** 2, np.linspace(r_in**2, rc**2, 1001), rtol=1e-12)
        # forces: the engine's linear table at those radii, in LAMMPS units
        r_nm = np.minimum(t[:, 1] / u.length, np.nextafter(p.cutoff, 0))
        grid = np.linspace(0.0, p.cutoff, 2001)
        f_engine = np.interp(r_nm, grid, engine.force[row, :2001])
        assert np.allclose(t[1:, 3] / u.force, f_engine[1:], rtol=1e-12, atol=1e-12)
        # but the first: LAMMPS interpolates f/r in r², so f(r_1) r_in/r_1 makes f ∝ r there
        assert t[0, 3] == pytest.approx(t[1, 3] * t[0, 1] / t[1, 1], rel=1e-12)
        # energies: U(r_c) = 0 and U = ∫ f (trapezoid on the written grid)
        assert t[-1, 2] == 0.0
        e_int = np.concatenate(
            [np.cumsum((0.5 * np.diff(t[:, 1]) * (t[1:, 3] + t[:-1, 3]))[::-1])[::-1], [0.0]]
        )
        scale = np.abs(t[:, 2]).max()
        assert np.abs(e_int[1:] - t[1:, 2]).max() < 2e-4 * scale  # beyond the first interval
        # the engine's own energy table at its grid points, where both are exact
        u_engine = np.interp(r_nm, grid, engine.energy[row, :2001])
        assert np.abs(t[:, 2] / u.energy - u_engine).max() < 1e-3 * scale / u.energy
        assert pe.table_interpolation_error < 2e-4  # r²-weighted; 1001 points here (5001: 8e-6)
        assert pe.table_interpolation_max_error < 0.5  # the linear core on [r_in, r_1] only


def test_inner_cutoff_from_the_repulsive_barrier(tmp_path):
    # a steep core U = 1000 (0.5 - r)^2 inside 0.5 nm: pairs never reach β U >= 40
    r = np.linspace(0.0, 1.0, 201)
    f = np.where(r < 0.5, 2000.0 * (0.5 - r), 0.0)
    model = CGModel(("X",), (10.0,), (PairInteraction("X", "X", 1.0, TabulatedForce(r, f)),))
    ex = export_lammps(model, tmp_path, kT=KT, dt=0.005, steps=0, seed=1, n_beads=20, density=0.1)
    r_in = ex.pairs[0].table_inner_cutoff
    barrier = 1000.0 * (0.5 - r_in) ** 2
    assert barrier == pytest.approx(40.0 * KT, rel=0.02)
    assert "pair_style table linear 5001" in ex.input_script.read_text()
    assert ex.friction_style is None


@pytest.mark.parametrize("units", ["lj", "real"])
def test_friction_fit_parameters_in_the_script(tmp_path, units):
    model = two_type()
    state = trimers(30, 4.0, 1)
    u = LAMMPS_UNITS[units]
    ex = export_lammps(model, tmp_path, state=state, kT=KT, dt=0.01, steps=10, seed=3, units=units)
    assert ex.friction_style == "dpd/ext/tstat"  # γ⊥ and exponents ≠ 2
    text, coeffs, _ = parse_script(ex.input_script)
    style = re.search(
        r"^pair_style hybrid/overlay table linear 5001 dpd/ext/tstat (\S+) (\S+) (\S+) (\d+)$",
        text,
        re.M,
    )
    assert style is not None
    T = float(style.group(1))
    assert T * u.boltzmann / u.energy == pytest.approx(KT, rel=1e-12)
    assert float(style.group(3)) == pytest.approx(1.0 * u.length)
    dpd = {
        (int(c[1]), int(c[2])): [float(x) for x in c[4:]] for c in coeffs if c[3] == "dpd/ext/tstat"
    }
    # pair (types), γ∥ amu/ps, γ⊥ amu/ps, x∥, x⊥ (mzdpd exponents), r_c nm
    expected = {
        (1, 1): (4.5, 0.0, 2.0, None, 1.0),
        (1, 2): (3.0, 2.0, 1.0, 1.5, 0.9),
        (2, 2): (5.0, 0.0, 2.0, None, 0.8),
    }
    for key, (g, gp, x, xp, rc) in expected.items():
        gamma, gamma_perp, s, s_perp, cut = dpd[key]
        assert gamma / u.friction == pytest.approx(g, rel=1e-4)  # B-B: fit of a table
        assert gamma_perp / u.friction == pytest.approx(gp, rel=1e-9, abs=1e-12)
        assert s == pytest.approx(x / 2, rel=1e-4)  # LAMMPS: γ w^(2s)
        if xp is not None:
            assert s_perp == pytest.approx(xp / 2, rel=1e-9)
        assert cut == pytest.approx(rc * u.length, rel=1e-14)
    errors = ex.fit_errors()
    assert errors["A-B"]["perpendicular"]["relative_error"] < 1e-9
    assert 0.0 < errors["B-B"]["parallel"]["relative_error"] < 1e-3  # a table, not a weight form
    assert "B-B friction fit" in text


def test_dpd_tstat_plain_table_and_errors(tmp_path):
    ex = export_lammps(
        gw_fluid(), tmp_path / "a", kT=KT, dt=0.02, steps=10, seed=1, n_beads=300, density=3.0
    )
    assert ex.friction_style == "dpd/tstat"
    _, coeffs, _ = parse_script(ex.input_script)
    assert ["pair_coeff", "1", "1", "dpd/tstat", "4.5", "1"] in coeffs
    # fixed exponent 2: a γ⊥-free model always goes to dpd/tstat
    ab = two_type()
    no_perp = CGModel(
        ab.bead_types,
        ab.masses,
        tuple(
            PairInteraction(p.type_a, p.type_b, p.cutoff, p.conservative, p.friction_parallel)
            for p in ab.pairs
        ),
        ab.bond_types,
    )
    ex2 = export_lammps(
        no_perp,
        tmp_path / "b",
        state=trimers(20, 4.0, 2),
        kT=KT,
        dt=0.01,
        steps=10,
        seed=1,
        exponent_parallel=2.0,
    )
    assert ex2.friction_style == "dpd/tstat"
    assert ex2.fit_errors()["A-B"]["parallel"]["relative_error"] > 0.1  # x = 1 forced to 2
    with pytest.raises(ExportError, match="bond types"):
        export_lammps(
            two_type(), tmp_path / "c", kT=KT, dt=0.01, steps=1, seed=1, n_beads=30, density=3.0
        )
    with pytest.raises(ExportError, match="units"):
        export_lammps(
            gw_fluid(),
            tmp_path / "d",
            kT=KT,
            dt=0.01,
            steps=1,
            seed=1,
            n_beads=30,
            density=3.0,
            units="metal",
        )
    with pytest.raises(ExportError, match="temperature"):
        export_lammps(
            gw_fluid(), tmp_path / "e", kT=0.0, dt=0.01, steps=1, seed=1, n_beads=30, density=3.0
        )
    with pytest.raises(ExportError, match="half the smallest box"):
        export_lammps(
            gw_fluid(), tmp_path / "f", kT=KT, dt=0.01, steps=1, seed=1, n_beads=10, density=3.0
        )


@pytest.mark.parametrize("units", ["lj", "real"])
def test_two_type_bonded_model_round_trips(tmp_path, units):
    model = two_type()
    state = trimers(40, 4.5, 4)
    state.positions[:7] += np.array([4.5, -9.0, 13.5])  # other periodic images
    u = LAMMPS_UNITS[units]
    ex = export_lammps(model, tmp_path, state=state, kT=KT, dt=0.01, steps=10, seed=3, units=units)
    data = parse_data(ex.data_file)
    header = {" ".join(h[1:]): h[0] for h in data["header"]}
    assert int(header["atoms"]) == 120 and int(header["bonds"]) == 80
    assert int(header["atom types"]) == 2 and int(header["bond types"]) == 2
    assert np.allclose(data["Masses"][:, 1] / u.mass, [1.0, 2.0])
    atoms = data["Atoms"]  # id mol type x y z ix iy iz
    assert np.array_equal(atoms[:, 0], np.arange(1, 121))
    assert np.array_equal(atoms[:, 1], np.repeat(np.arange(1, 41), 3))  # molecule ids
    assert np.array_equal(atoms[:, 2] - 1, state.types)
    edge = 4.5 * u.length
    assert np.all((atoms[:, 3:6] >= 0.0) & (atoms[:, 3:6] < edge))
    unwrapped = (atoms[:, 3:6] + atoms[:, 6:9] * edge) / u.length
    assert np.allclose(unwrapped, state.positions, rtol=1e-13, atol=1e-12)
    assert np.allclose(data["Velocities"][:, 1:] / u.velocity, state.velocities, rtol=1e-13)
    bonds = data["Bonds"]
    assert np.array_equal(bonds[:, 1] - 1, state.bond_types)
    assert np.array_equal(bonds[:, 2:] - 1, state.bonds)
    _, _, bond_lines = parse_script(ex.input_script)
    assert bond_lines[0] == ["bond_style", "hybrid", "harmonic", "table", "linear", "2001"]
    harmonic = next(b for b in bond_lines if b[:3] == ["bond_coeff", "1", "harmonic"])
    assert float(harmonic[3]) / u.bond_stiffness == pytest.approx(100.0)  # K = k/2
    assert float(harmonic[4]) / u.length == pytest.approx(0.5)
    assert "special_bonds lj/coul 1.0 1.0 1.0" in ex.input_script.read_text()
    _, table = parse_pair_tables(ex.bond_table_file)["BOND_BB"]
    bt = model.tabulate_bonds(2001)
    assert np.allclose(table[:, 1] / u.length, np.linspace(0.0, 1.2, 2001))
    assert np.allclose(table[:, 3] / u.force, bt.force[0, :2001], atol=1e-12)
    assert np.allclose(table[:, 2] / u.energy, bt.energy[0, :2001], atol=1e-12)


def test_state_from_an_h5md_frame(tmp_path):
    from mzdpd.io.h5md import H5MDWriter

    model = two_type()
    no_bonds = CGModel(model.bead_types, model.masses, model.pairs)
    rng = np.random.default_rng(3)
    n, box = 200, np.full(3, 4.0)
    species = np.repeat([1, 0], 100)  # named: index 0 is "B", 1 is "A"
    with H5MDWriter(
        tmp_path / "cg.h5",
        n_particles=n,
        box=box,
        species=species,
        species_names=["B", "A"],
        masses=np.ones(n),
        store=("position", "velocity"),
    ) as w:
        for step in (0, 10):
            w.append(step, 0.1 * step, rng.random((n, 3)) * 4.0 + step, rng.normal(size=(n, 3)))
    ex = export_lammps(
        no_bonds, tmp_path / "deck", state=tmp_path / "cg.h5", kT=KT, dt=0.01, steps=1, seed=1
    )
    assert "last frame" in ex.state_source
    atoms = parse_data(ex.data_file)["Atoms"]  # atomic: id type x y z ix iy iz
    # species 1 = "A" (model type 0, LAMMPS type 1), species 0 = "B" (LAMMPS type 2)
    assert np.array_equal(atoms[:, 1], np.repeat([1, 2], 100))
    assert np.all(atoms[:, 5:8] >= 2)  # the last frame, shifted by 10 nm: image flags
    with pytest.raises(ExportError, match="no bonds"):
        export_lammps(
            model, tmp_path / "deck2", state=tmp_path / "cg.h5", kT=KT, dt=0.01, steps=1, seed=1
        )


def test_cli_export(tmp_path, capsys):
    path = tmp_path / "gw.h5"
    gw_fluid().save(path)
    code = main(
        [
            "export",
            str(path),
            "--to",
            "lammps",
            str(tmp_path / "deck"),
            "--kT",
            "1",
            "--dt",
            "0.02",
            "--steps",
            "50",
            "--n-beads",
            "300",
            "--density",
            "3",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "dpd/tstat" in out and "relative error" in out
    assert (tmp_path / "deck" / "in.mzdpd").is_file()
    assert (
        main(
            [
                "export",
                str(path),
                "--to",
                "lammps",
                str(tmp_path / "x"),
                "--kT",
                "1",
                "--dt",
                "0.02",
            ]
        )
        == 2
    )  # no state, no random-start size
    assert "--n-beads" in capsys.readouterr().err


# ---- LAMMPS runs (the lammps wheel) -------------------------------------------------------


def lammps_library():
    """The LAMMPS library of the test extra's wheel; an install without it (or without its
    MPI library: pip install 'lammps[mpi]') fails here rather than skipping."""
    from mzdpd.export.lammps import open_lammps_library

    return open_lammps_library()


def run_deck(lmp, ex, monkeypatch, *, steps=None):
    """Run an export's script in the in-process LAMMPS, ``run`` replaced by ``run steps``."""
    monkeypatch.chdir(ex.directory)
    lines = ex.input_script.read_text().splitlines()
    for line in lines:
        if line.startswith("run ") and steps is not None:
            line = f"run {steps}"
        lmp.command(line)


def lammps_forces(lmp, ex, monkeypatch):
    """Forces (N, 3), potential energy and pressure of the exported state (run 0), in mzdpd
    units, from the in-process LAMMPS."""
    run_deck(lmp, ex, monkeypatch)
    u = ex.units
    n = lmp.get_natoms()  # one rank: the local atoms come first, then ghosts
    ids = np.asarray(lmp.numpy.extract_atom("id"))[:n].copy()
    f = np.asarray(lmp.numpy.extract_atom("f"))[:n][np.argsort(ids)] / u.force
    pe = lmp.get_thermo("pe") / u.energy
    press = lmp.get_thermo("press") / u.pressure
    lmp.command("clear")
    return f, pe, press


@pytest.mark.parametrize("units", ["lj", "real"])
def test_lammps_forces_equal_the_engine_forces(tmp_path, monkeypatch, units):
    """No friction: LAMMPS (run 0) and the engine give the same conservative + bond forces,
    energy and pressure on a two-type system with asymmetric cutoffs, a tabulated pair force and
    harmonic + FENE bonds; what is left is the r² interpolation of the pair tables (measured:
    2e-7 of the largest force with 5001 points)."""
    lmp = lammps_library()
    model = two_type(friction=False, bb_bond="fene")
    engine = DPDEngine(model, integrator="nve", dt=0.005, kT=KT, seed=1)
    state = engine.run(trimers(60, 4.5, 7), 200).state  # relax the random start
    ex = export_lammps(model, tmp_path, state=state, kT=KT, dt=0.005, steps=0, seed=1, units=units)
    f, pe, press = lammps_forces(lmp, ex, monkeypatch)
    lmp.close()
    expected = engine.forces(state)
    assert np.abs(f - expected).max() < 2e-6 * np.abs(expected).max()
    th = engine.run(state, 0).thermo
    assert pe == pytest.approx(th.potential_energy[0], rel=1e-6)
    assert press == pytest.approx(th.pressure[0], rel=1e-6)


def test_lammps_table_bond_forces_equal_the_engine(tmp_path, monkeypatch):
    lmp = lammps_library()
    rb = np.linspace(0.0, 1.2, 61)
    model = CGModel(
        ("B",),
        (2.0,),
        (PairInteraction("B", "B", 0.8),),
        (BondType("BB", "table", r=rb, force_values=-150.0 * (rb - 0.45)),),
    )
    r = np.array([0.3, 0.45, 0.6])
    pos = np.zeros((6, 3)) + 1.0
    pos[1::2, 0] += r
    pos[::2, 1] += np.arange(3)
    pos[1::2, 1] += np.arange(3)
    bonds = np.array([[0, 1], [2, 3], [4, 5]])
    state = State(pos, np.zeros((6, 3)), np.full(3, 5.0), np.zeros(6, int), bonds, np.zeros(3))
    engine = DPDEngine(model, integrator="nve", dt=0.005, kT=KT, seed=1)
    ex = export_lammps(model, tmp_path, state=state, kT=KT, dt=0.005, steps=0, seed=1)
    f, _, _ = lammps_forces(lmp, ex, monkeypatch)
    lmp.close()
    assert np.allclose(f[1::2, 0], -150.0 * (r - 0.45), atol=1e-9)  # LAMMPS: the model's f
    assert np.allclose(engine.forces(state), f, atol=1e-6)


def block_mean(x, n_blocks=5):
    blocks = np.array_split(np.asarray(x), n_blocks)
    means = np.array([b.mean() for b in blocks])
    return float(np.asarray(x).mean()), float(means.std(ddof=1) / math.sqrt(n_blocks))


def test_lammps_run_matches_engine_temperature_and_pressure(tmp_path, monkeypatch):
    """The exported two-type bonded model with γ⊥ runs in LAMMPS at the model's temperature and
    pressure: 450 beads, 1500 steps of 0.01 ps after a common equilibration."""
    lmp = lammps_library()
    model = two_type()
    engine = DPDEngine(model, integrator="vv", dt=0.01, kT=KT, seed=11)
    state = engine.run(trimers(150, 5.5, 5), 400).state
    ex = export_lammps(
        model,
        tmp_path,
        state=state,
        kT=KT,
        dt=0.01,
        steps=1500,
        seed=3,
        thermo_interval=5,
        sample_interval=100,
    )
    run_deck(lmp, ex, monkeypatch)
    lmp.close()
    th = read_lammps_thermo(ex.thermo_file)
    ours = engine.run(state, 1500, thermo_interval=5).thermo
    kT_l, dkT_l = block_mean(th.kT[40:])
    kT_m, dkT_m = block_mean(ours.kT_kinetic[40:])
    p_l, dp_l = block_mean(th.pressure[40:])
    p_m, dp_m = block_mean(ours.pressure[40:])
    assert abs(kT_l - KT) < 0.03 and abs(kT_m - KT) < 0.03
    assert abs(kT_l - kT_m) < 4.0 * math.hypot(dkT_l, dkT_m) + 0.005
    assert abs(p_l - p_m) < 4.0 * math.hypot(dp_l, dp_m) + 0.01 * abs(p_m)
    dump = read_lammps_dump(ex.dump_file)
    assert dump.positions.shape == (16, 450, 3)
    assert np.allclose(dump.positions[0], state.positions, atol=1e-8)
    assert np.array_equal(dump.types, state.types)


def test_lammps_reads_a_wiggly_force_table_without_a_dE_dr_warning(tmp_path, monkeypatch):
    """LAMMPS flags a table point whose force lies outside both neighbouring secant slopes of
    the energy; the exact integral U = ∫f fails that wherever the force has a local extremum (a
    force-matched or noisy table has many: 278 of 5001 for star_melt_small's model). The export
    writes the engine's force and the energy closest to ∫f that passes the check: LAMMPS reads
    it without the warning, U moves by far less than k_BT, and LAMMPS's energy and forces of a
    state stay the engine's."""
    from mzdpd.export.lammps.tables import lammps_inconsistent_forces

    rc = 1.0
    r = np.linspace(0.0, rc, 401)
    wiggle = 40.0 * (1.0 - r / rc) ** 1.5 + 3.0 * np.sin(60.0 * r) * (1.0 - r / rc)
    model = CGModel(("W",), (1.0,), (PairInteraction("W", "W", rc, TabulatedForce(r, wiggle)),))
    engine = DPDEngine(model, integrator="nve", dt=0.005, kT=KT, seed=1)
    rng = np.random.default_rng(4)
    n, box = 200, 4.0
    state = State(
        rng.uniform(0.0, box, (n, 3)),
        rng.normal(0.0, 1.0, (n, 3)),
        np.full(3, box),
        np.zeros(n, dtype=np.int64),
    )
    state = engine.run(state, 100).state
    ex = export_lammps(model, tmp_path, state=state, kT=KT, dt=0.005, steps=0, seed=1, units="lj")
    pe_export = ex.pairs[0]
    # the exact integral would have been flagged at the force's extrema (16 here); U moved by
    # 1.6e-4 k_BT at most (measured)
    assert pe_export.table_energy_adjusted_points >= 10
    assert 0.0 < pe_export.table_energy_max_adjustment < 1e-3 * KT
    _, t = parse_pair_tables(ex.pair_table_file)[pe_export.table_keyword]
    assert lammps_inconsistent_forces(t[:, 1], t[:, 2], t[:, 3]).size == 0
    log = tmp_path / "log.lammps"
    lmp = open_lammps_library_with_log(log)
    run_deck(lmp, ex, monkeypatch)
    u = ex.units
    m = lmp.get_natoms()
    ids = np.asarray(lmp.numpy.extract_atom("id"))[:m].copy()
    f = np.asarray(lmp.numpy.extract_atom("f"))[:m][np.argsort(ids)] / u.force
    pe = lmp.get_thermo("pe") / u.energy
    lmp.close()
    text = log.read_text()
    assert "PAIR_W_W" in text and "inconsistent with -dE/dr" not in text
    expected = engine.forces(state)
    assert np.abs(f - expected).max() < 1e-4 * np.abs(expected).max()
    assert pe == pytest.approx(engine.run(state, 0).thermo.potential_energy[0], rel=1e-6)


def open_lammps_library_with_log(log):
    from mzdpd.export.lammps import open_lammps_library

    return open_lammps_library(("-log", str(log), "-screen", "none"))


def test_volume_term_is_added_to_the_scripts_pressure(tmp_path, monkeypatch):
    """A model with a volume term U0(V): LAMMPS runs the pair model (no force from U0) and the
    script's v_p_model is LAMMPS's press plus Pi0, in LAMMPS units; the notes say so. Without
    the term the script is unchanged."""
    import dataclasses

    plain = export_lammps(
        gw_fluid(), tmp_path / "plain", kT=KT, dt=0.01, steps=0, n_beads=375, density=3.0, seed=2
    )
    assert "p_model" not in plain.input_script.read_text()
    assert not any("volume term" in n for n in plain.notes)
    model = dataclasses.replace(gw_fluid(), volume_pressure=3.5)
    ex = export_lammps(
        model, tmp_path / "vol", kT=KT, dt=0.01, steps=0, n_beads=375, density=3.0, seed=2
    )
    assert any("volume term" in n and "3.5" in n for n in ex.notes)
    lmp = lammps_library()
    run_deck(lmp, ex, monkeypatch)
    press = lmp.get_thermo("press") / ex.units.pressure
    p_model = lmp.extract_variable("p_model") / ex.units.pressure
    lmp.close()
    assert p_model - press == pytest.approx(3.5, rel=1e-9)
    # the pairs' pressure alone: ~26.6 for GW beads placed at random (g = 1), 23.7 at equilibrium
    assert 20.0 < press < 32.0
