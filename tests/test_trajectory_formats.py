"""Trajectories from other engines (issue 18): a LAMMPS ``units lj`` dump run by the ``lammps``
wheel, the same frames as a GROMACS TRR with its GRO and as an H5MD of MDAnalysis's writer,
mapped with the right lengths, times and pair forces; and the scenes that cannot run refused by
``mzdpd check`` with one line.

The LAMMPS system: 60 bead-spring trimers (types 1-2-1, masses 1, 2, 1 m; harmonic bonds
K = 100 ε/σ², r0 = 0.97 σ), WCA between all non-bonded pairs (``special_bonds lj 0 1 1``), in a
cube of 7 σ; the last 40 steps run NVE (no thermostat force in f) and are dumped every 10 steps
with ``id mol type xu yu zu vx vy vz fx fy fz`` at 12 digits. It is mapped with σ = 0.3 nm,
ε = 2 kJ/mol, m = 12 amu, so that every scale that could be forgotten shows.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import json
import math
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mzdpd.cli import main
from mzdpd.io.h5md import read_h5md, read_pair_forces
from mzdpd.mapping import (
    MappingError,
    MappingScheme,
    MappingWarning,
    PairPotential,
    map_trajectory,
    nonbonded_from_pair_potential,
    trajectory_units,
)
from mzdpd.mapping.pair_potential import bonded_exclusions, read_lammps_pair_coeffs

SIGMA, EPSILON, MASS = 0.3, 2.0, 12.0  # nm, kJ/mol, amu of the lj units
TAU = SIGMA * math.sqrt(MASS / EPSILON)  # ps
DT_LJ, DUMP_EVERY, N_MOL, EDGE = 0.002, 10, 60, 7.0
FRAME_TAU = DT_LJ * DUMP_EVERY  # tau between frames
BOND_K, BOND_R0 = 100.0, 0.97
UNITS = trajectory_units("lj", sigma=SIGMA, epsilon=EPSILON, mass=MASS)
WCA = PairPotential(style="wca", exclude="1-2")  # coefficients from the data file


def _lammps():
    """``lammps.lammps`` of the wheel; its liblammps links the mpich wheel's libmpi.so.12,
    which is not on the loader path, so it is loaded first (from the mpich distribution)."""
    try:
        files = importlib.metadata.files("mpich") or []
    except importlib.metadata.PackageNotFoundError:
        files = []
    for f in files:
        if f.name == "libmpi.so.12":
            ctypes.CDLL(str(f.locate()), mode=ctypes.RTLD_GLOBAL)
            break
    from lammps import lammps  # the test extra lammps[mpi]: a broken install fails here

    return lammps(cmdargs=["-log", "none", "-screen", "none"])


#: Per unit style: the file's numbers for σ, ε and m of the one physical model (σ = 0.3 nm,
#: ε = 2 kJ/mol, m = 12 amu), its time unit in ps and kJ/mol per its energy unit, written with
#: the test's own constants (not those of mzdpd.mapping.trajectory_units).
STYLES = {
    "lj": {"length": 1.0, "energy": 1.0, "mass": 1.0, "ps": TAU, "kj": EPSILON},
    "real": {"length": 3.0, "energy": 2.0 / 4.184, "mass": 12.0, "ps": 1e-3, "kj": 4.184},
    "metal": {
        "length": 3.0,
        "energy": 2.0 / 96.48533212,
        "mass": 12.0,
        "ps": 1.0,
        "kj": 96.48533212,
    },
}
KB = 0.0083144626  # kJ/(mol K)


def _data_file(path: Path, style: str) -> None:
    sc = STYLES[style]
    ell = sc["length"]
    rng = np.random.default_rng(1)
    atoms, bonds = [], []
    for m in range(N_MOL):
        c = rng.uniform(0, EDGE, 3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        for a in range(3):
            x = (c + (a - 1) * BOND_R0 * d) % EDGE * ell
            xyz = " ".join(f"{v:.10f}" for v in x)
            atoms.append(f"{len(atoms) + 1} {m + 1} {2 if a == 1 else 1} {xyz}")
        i = 3 * m + 1
        bonds += [f"{2 * m + 1} 1 {i} {i + 1}", f"{2 * m + 2} 1 {i + 1} {i + 2}"]
    eps = f"{sc['energy']!r} {ell!r}"
    head = [
        "LAMMPS data file of bead-spring trimers",
        "",
        f"{len(atoms)} atoms",
        f"{len(bonds)} bonds",
        "2 atom types",
        "1 bond types",
        "",
        *(f"0 {EDGE * ell!r} {a}lo {a}hi" for a in "xyz"),
        "",
        "Masses",
        "",
        f"1 {sc['mass']!r}",
        f"2 {2 * sc['mass']!r}",
        "",
        "Pair Coeffs # lj/cut",
        "",
        f"1 {eps}",
        f"2 {eps}",
        "",
        "Atoms # molecular",
        "",
    ]
    path.write_text("\n".join([*head, *atoms, "", "Bonds", "", *bonds]) + "\n")


def _run_lammps(
    folder: Path, style: str, table: Path | None = None, n_dumps: int = 4
) -> tuple[Path, Path, list[float]]:
    """(data file, dump, kinetic energy of each dumped frame in the style's energy unit) of the
    LAMMPS run described in the module docstring, in unit style ``style``; with ``table`` (lj
    only), the pair style is then switched to ``pair_style table`` of that file (sections WCA
    for the like pairs, SF for 1-2) and 100 more thermostatted steps run before the dump;
    ``n_dumps`` + 1 frames are dumped."""
    sc = STYLES[style]
    ell, tau_file = sc["length"], TAU / sc["ps"]  # σ and τ in the file's units
    temperature = 1.0 if style == "lj" else EPSILON / KB  # k_B T = ε
    _data_file(folder / "in.data", style)
    lmp = _lammps()
    script = f"""
        units {style}
        atom_style molecular
        pair_style lj/cut {2 ** (1 / 6) * ell!r}
        bond_style harmonic
        read_data {folder / "in.data"}
        pair_modify shift yes
        bond_coeff 1 {BOND_K * sc["energy"] / ell**2!r} {BOND_R0 * ell!r}
        special_bonds lj 0.0 1.0 1.0
        minimize 1e-6 1e-8 1000 10000
        reset_timestep 0
        velocity all create {temperature!r} 5 mom yes
        fix heat all langevin {temperature!r} {temperature!r} {tau_file!r} 7
        fix move all nve
        timestep {DT_LJ * tau_file!r}
        run 300
        {_switch_to_table(table)}
        write_data {folder / "topo.data"}
        unfix heat
        compute kinetic all ke
        dump d all custom {DUMP_EVERY} {folder / "traj.dump"} id mol type xu yu zu vx vy vz fx fy fz
        dump_modify d sort id format float %.12g
        run 0
    """
    for line in script.strip().splitlines():
        if line.strip():
            lmp.command(line.strip())
    kinetic = [lmp.extract_compute("kinetic", 0, 0)]
    for _ in range(n_dumps):
        lmp.command(f"run {DUMP_EVERY}")
        kinetic.append(lmp.extract_compute("kinetic", 0, 0))
    lmp.close()
    return folder / "topo.data", folder / "traj.dump", kinetic


#: The tables of the table run, in lj units: WCA (ε = σ = 1) and, for the unlike pair, LJ with
#: σ = 1.1, ε = 0.8, cut at 1.8 with shifted force (F(r_c) = 0), attractive beyond its minimum.
TABLE_POINTS, TABLE_R0 = 5000, 0.5


def _lj_force(r: np.ndarray, eps: float, sig: float) -> tuple[np.ndarray, np.ndarray]:
    x6 = (sig / r) ** 6
    return 4 * eps * (x6 * x6 - x6), 24 * eps * (2 * x6 * x6 - x6) / r


def _table_sections() -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """{keyword: (r, U, F)} of the table run."""
    out = {}
    rc = 2 ** (1 / 6)
    r = np.linspace(TABLE_R0, rc, TABLE_POINTS)
    u, f = _lj_force(r, 1.0, 1.0)
    out["WCA"] = (r, u + 1.0, f)
    rc = 1.8
    r = np.linspace(TABLE_R0, rc, TABLE_POINTS)
    u, f = _lj_force(r, 0.8, 1.1)
    uc, fc = _lj_force(np.array(rc), 0.8, 1.1)
    out["SF"] = (r, u - uc + (r - rc) * fc, f - fc)
    return out


def _write_table(path: Path, sections: dict) -> Path:
    lines = ["# pair_style table sections of the mzdpd test (units lj)", ""]
    for key, (r, u, f) in sections.items():
        lines += [key, f"N {len(r)} R {float(r[0])!r} {float(r[-1])!r}", ""]
        lines += [
            f"{i + 1} {a:.15g} {b:.15g} {c:.15g}"
            for i, (a, b, c) in enumerate(zip(r, u, f, strict=True))
        ]
        lines.append("")
    path.write_text("\n".join(lines))
    return path


def _switch_to_table(table: Path | None) -> str:
    if table is None:
        return ""
    return "\n".join([
        f"pair_style table linear {TABLE_POINTS}",
        f"pair_coeff 1 1 {table} WCA",
        f"pair_coeff 2 2 {table} WCA",
        f"pair_coeff 1 2 {table} SF",
        "run 100",
    ])  # fmt: skip


@pytest.fixture(scope="module")
def lammps_run(tmp_path_factory) -> tuple[Path, Path]:
    """(data file, dump) of the LAMMPS lj run described in the module docstring."""
    data, dump, _ = _run_lammps(tmp_path_factory.mktemp("lammps"), "lj")
    return data, dump


def _read_dump(path: Path) -> list[dict]:
    """The frames of a LAMMPS dump, parsed here (not by MDAnalysis): step, box, columns."""
    lines = path.read_text().splitlines()
    frames, k = [], 0
    while k < len(lines):
        step = int(lines[k + 1])
        n = int(lines[k + 3])
        lo_hi = np.array([lines[k + 5 + a].split() for a in range(3)], dtype=float)
        names = lines[k + 8].split()[2:]
        rows = np.array([r.split() for r in lines[k + 9 : k + 9 + n]], dtype=float)
        frames.append({"step": step, "box": lo_hi[:, 1] - lo_hi[:, 0],
                       **{c: rows[:, i] for i, c in enumerate(names)}})  # fmt: skip
        k += 9 + n
    return frames


def _xyz(frame: dict, prefix: str) -> np.ndarray:
    suffix = "u" if prefix == "x" else ""
    return np.stack([frame[f"{a}{suffix}" if prefix == "x" else f"{prefix}{a}"] for a in "xyz"], 1)


def _min_image(d: np.ndarray) -> np.ndarray:
    return d - EDGE * np.round(d / EDGE)


def _sum_pairs(n: int, pairs: np.ndarray, values: np.ndarray) -> np.ndarray:
    out = np.zeros((n, 3))
    np.add.at(out, pairs[:, 0], values)
    np.add.at(out, pairs[:, 1], -values)
    return out


def test_lammps_lj_dump_maps_in_nm_ps_kj(lammps_run, tmp_path) -> None:
    """Box, centres, velocities, forces, masses and times of the mapped dump are the dump's
    numbers times σ, σ/τ, ε/σ, m and τ."""
    data, dump = lammps_run
    out = tmp_path / "cg.h5md"
    with pytest.warns(MappingWarning, match="no pair forces"):
        result = map_trajectory(
            dump, data, "molecule", out, units=UNITS, frame_interval=FRAME_TAU, cg_cutoff=0.9
        )
    assert result.n_frames == 5 and result.has_velocities and result.has_forces
    cg = read_h5md(out, group="trajectory")
    frames = _read_dump(dump)
    np.testing.assert_allclose(cg.box[0], EDGE * SIGMA, rtol=1e-12)
    np.testing.assert_allclose(cg.time, np.arange(5) * FRAME_TAU * TAU, rtol=1e-12)
    assert cg.step.tolist() == [f["step"] for f in frames]
    m = np.where(frames[0]["type"] == 2, 2.0, 1.0)
    np.testing.assert_allclose(cg.masses, 4.0 * MASS)
    for t, f in enumerate(frames):
        x = _xyz(f, "x").reshape(N_MOL, 3, 3)
        # the start had no image flags, so "unwrapped" molecules may straddle the box edge
        x = x[:, 1:2] + _min_image(x - x[:, 1:2])
        com = (x * m.reshape(N_MOL, 3, 1)).sum(1) / 4.0
        shift = np.round((cg.position[t] - com * SIGMA) / (EDGE * SIGMA))  # a wrapped image
        np.testing.assert_allclose(cg.position[t], (com + shift * EDGE) * SIGMA, atol=1e-5)
        v = (_xyz(f, "v").reshape(N_MOL, 3, 3) * m.reshape(N_MOL, 3, 1)).sum(1) / 4.0
        np.testing.assert_allclose(cg.velocity[t], v * SIGMA / TAU, rtol=1e-5, atol=1e-6)
        force = _xyz(f, "f").reshape(N_MOL, 3, 3).sum(1) * EPSILON / SIGMA
        np.testing.assert_allclose(cg.force[t], force, atol=1e-5 * np.abs(force).max())


@pytest.mark.parametrize("beads", ["atom", "molecule"])
def test_lammps_pair_forces_plus_bonded_forces_are_the_total_force(
    lammps_run, tmp_path, beads
) -> None:
    """WCA pair forces from the data file's Pair Coeffs (no OpenMM System): with one bead per
    atom, Σ_J F_IJ plus the harmonic bond forces is each atom's LAMMPS force; with one bead per
    trimer (bonded and intramolecular forces cancel), Σ_J F_IJ is the bead force."""
    data, dump = lammps_run
    frames = _read_dump(dump)
    n = len(frames[0]["id"])
    masses = np.where(frames[0]["type"] == 2, 2.0, 1.0) * MASS
    if beads == "atom":
        scheme, cutoff = MappingScheme.from_groups([[i] for i in range(n)], masses), 0.5
    else:
        scheme, cutoff = "molecule", 0.96  # 3.2 σ: all trimer pairs with an atom pair < 2^(1/6) σ
    out = tmp_path / "cg.h5md"
    map_trajectory(
        dump,
        data,
        scheme,
        out,
        units=UNITS,
        frame_interval=FRAME_TAU,
        pair_potential=WCA,
        cg_cutoff=cutoff,
    )
    cg = read_h5md(out, group="trajectory")
    pf = read_pair_forces(out)
    bonds = np.array([(3 * k + a, 3 * k + a + 1) for k in range(N_MOL) for a in (0, 1)])
    for t, f in enumerate(frames):
        total = _xyz(f, "f") * EPSILON / SIGMA
        pair_sum = _sum_pairs(cg.position.shape[1], pf[t].pairs, pf[t].values)
        if beads == "atom":
            x = _xyz(f, "x")
            d = _min_image(x[bonds[:, 1]] - x[bonds[:, 0]])
            r = np.linalg.norm(d, axis=1, keepdims=True)
            on_first = 2 * BOND_K * (r - BOND_R0) * d / r * EPSILON / SIGMA  # -dU/dx_i, U = K dr²
            bonded = np.zeros_like(total)
            np.add.at(bonded, bonds[:, 0], on_first)
            np.add.at(bonded, bonds[:, 1], -on_first)
            expected = total
            got = pair_sum + bonded
        else:
            expected, got = cg.force[t], pair_sum
        scale = np.abs(expected).max()
        np.testing.assert_allclose(got, expected, atol=2e-5 * scale)


@pytest.mark.parametrize("style", ["lj", "real", "metal"])
def test_lammps_unit_styles_give_nm_ps_kj(tmp_path, style) -> None:
    """The one physical model run in LAMMPS units lj, real and metal, mapped one bead per
    atom: box 2.1 nm; frame times in ps; WCA pair forces (from the Pair Coeffs in the file's
    units) plus the bond forces (K = 100 ε/σ² in kJ/mol/nm², written here) are the dumped
    forces; Σ ½ m v² of the mapped atoms is LAMMPS's kinetic energy in kJ/mol."""
    data, dump, kinetic = _run_lammps(tmp_path, style)
    units = UNITS if style == "lj" else trajectory_units(style)
    interval = FRAME_TAU if style == "lj" else FRAME_TAU * TAU  # tau for lj, else ps
    frames = _read_dump(dump)
    n = len(frames[0]["id"])
    masses = np.where(frames[0]["type"] == 2, 2.0, 1.0) * MASS
    out = tmp_path / "cg.h5md"
    scheme = MappingScheme.from_groups([[i] for i in range(n)], masses)
    map_trajectory(
        dump,
        data,
        scheme,
        out,
        units=units,
        frame_interval=interval,
        pair_potential=WCA,
        cg_cutoff=0.5,
    )
    cg = read_h5md(out, group="trajectory")
    pf = read_pair_forces(out)
    np.testing.assert_allclose(cg.box[0], EDGE * SIGMA, rtol=1e-12)
    np.testing.assert_allclose(cg.time, np.arange(5) * FRAME_TAU * TAU, rtol=1e-9)
    bonds = np.array([(3 * k + a, 3 * k + a + 1) for k in range(N_MOL) for a in (0, 1)])
    k_bond = BOND_K * EPSILON / SIGMA**2  # kJ/(mol nm²)
    for t in range(cg.n_frames):
        x = cg.position[t]
        d = x[bonds[:, 1]] - x[bonds[:, 0]]
        d -= EDGE * SIGMA * np.round(d / (EDGE * SIGMA))
        r = np.linalg.norm(d, axis=1, keepdims=True)
        on_first = 2 * k_bond * (r - BOND_R0 * SIGMA) * d / r
        bonded = np.zeros((n, 3))
        np.add.at(bonded, bonds[:, 0], on_first)
        np.add.at(bonded, bonds[:, 1], -on_first)
        got = _sum_pairs(n, pf[t].pairs, pf[t].values) + bonded
        np.testing.assert_allclose(got, cg.force[t], atol=1e-4 * np.abs(cg.force[t]).max())
        ke = 0.5 * np.sum(masses[:, None] * cg.velocity[t] ** 2)  # amu nm²/ps² = kJ/mol
        assert math.isclose(ke, kinetic[t] * STYLES[style]["kj"], rel_tol=1e-5), (ke, kinetic)


@pytest.fixture(scope="module")
def lammps_table_run(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(data file, dump, table file) of the lj run switched to pair_style table."""
    folder = tmp_path_factory.mktemp("lammps_table")
    table = _write_table(folder / "pair.table", _table_sections())
    data, dump, _ = _run_lammps(folder, "lj", table=table)
    return data, dump, table


def _table_potential(table: Path, **sections: str) -> PairPotential:
    keys = {"1-1": "WCA", "2-2": "WCA", "1-2": "SF", **sections}
    return PairPotential(
        style="table",
        tables={tuple(k.split("-")): (table, v) for k, v in keys.items()},
        exclude="1-2",
    )


def _one_table(table: Path, keyword: str | None) -> PairPotential:
    """The same table for every pair of the types 1, 2."""
    pairs = [("1", "1"), ("1", "2"), ("2", "2")]
    return PairPotential(style="table", tables=dict.fromkeys(pairs, (table, keyword)))


def test_lammps_table_pair_forces_plus_bonded_forces_are_the_total_force(
    lammps_table_run, tmp_path
) -> None:
    """pair_style table (WCA for the like pairs, an attractive shifted-force LJ to 1.8 σ for
    1-2): mapped one bead per atom, the F_IJ from the same table file plus the bond forces are
    each atom's LAMMPS force, to the interpolation error: LAMMPS interpolates F/r linearly in
    r² between splined points, mzdpd F linearly in r; both O(Δr² F'') ~ 1e-6 of the largest
    force at Δr = 1.2e-4 σ."""
    data, dump, table = lammps_table_run
    frames = _read_dump(dump)
    n = len(frames[0]["id"])
    masses = np.where(frames[0]["type"] == 2, 2.0, 1.0) * MASS
    scheme = MappingScheme.from_groups([[i] for i in range(n)], masses)
    out = tmp_path / "cg.h5md"
    map_trajectory(
        dump,
        data,
        scheme,
        out,
        units=UNITS,
        frame_interval=FRAME_TAU,
        pair_potential=_table_potential(table),
        cg_cutoff=0.6,  # 2 σ, beyond the 1.8 σ of the longest table
    )
    cg = read_h5md(out, group="trajectory")
    pf = read_pair_forces(out)
    bonds = np.array([(3 * k + a, 3 * k + a + 1) for k in range(N_MOL) for a in (0, 1)])
    worst = 0.0
    for t, f in enumerate(frames):
        total = _xyz(f, "f") * EPSILON / SIGMA
        pair_sum = _sum_pairs(cg.position.shape[1], pf[t].pairs, pf[t].values)
        x = _xyz(f, "x")
        d = _min_image(x[bonds[:, 1]] - x[bonds[:, 0]])
        r = np.linalg.norm(d, axis=1, keepdims=True)
        on_first = 2 * BOND_K * (r - BOND_R0) * d / r * EPSILON / SIGMA
        bonded = np.zeros_like(total)
        np.add.at(bonded, bonds[:, 0], on_first)
        np.add.at(bonded, bonds[:, 1], -on_first)
        expected, got = total, pair_sum + bonded
        scale = np.abs(expected).max()
        worst = max(worst, np.abs(got - expected).max() / scale)
        np.testing.assert_allclose(got, expected, atol=2e-5 * scale)
    print(f"largest |F_mzdpd - F_LAMMPS| / max |F|: {worst:.2e}")
    assert worst > 0.0  # a real interpolation difference, not the same numbers twice


def test_wca_table_gives_the_wca_pair_forces(lammps_run, dump_mapped, tmp_path) -> None:
    """The table evaluator of the same traversal, fed WCA on 5000 points, gives the analytic
    WCA evaluator's F_IJ of the lj dump to the linear interpolation error."""
    data, dump = lammps_run
    table = _write_table(tmp_path / "wca.table", {"WCA": _table_sections()["WCA"]})
    out = tmp_path / "cg.h5md"
    pp = _one_table(table, "WCA")
    map_trajectory(
        dump,
        data,
        "molecule",
        out,
        units=UNITS,
        frame_interval=FRAME_TAU,
        pair_potential=pp,
        cg_cutoff=0.96,
    )
    pa, pb = read_pair_forces(dump_mapped), read_pair_forces(out)
    for t in range(len(pa)):
        np.testing.assert_array_equal(pb[t].pairs, pa[t].pairs)
        scale = np.abs(pa[t].values).max()
        np.testing.assert_allclose(pb[t].values, pa[t].values, atol=1e-5 * scale)


def test_pair_tables_refuse_what_the_kernel_cannot_interpolate(lammps_run, tmp_path) -> None:
    """A table starting above the closest pair met names the pair and the distance; an RSQ
    table, a missing section, a missing type pair and a non-uniform grid are one-line errors
    naming the file."""
    data, dump = lammps_run
    r, u, f = _table_sections()["WCA"]
    late = _write_table(tmp_path / "late.table", {"WCA": (r[r > 0.95], u[r > 0.95], f[r > 0.95])})
    pp = _one_table(late, "WCA")
    kw = {"units": UNITS, "frame_interval": FRAME_TAU, "cg_cutoff": 0.96}
    out = tmp_path / "cg.h5md"
    with pytest.raises(
        MappingError, match=r'table "\d-\d" .*late\.table WCA.* starts at 0\.28'
    ) as e:
        map_trajectory(dump, data, "molecule", out, pair_potential=pp, **kw)
    assert "\n" not in str(e.value)
    closest = float(str(e.value).split("are ")[1].split(" nm")[0])
    assert 0.2 < closest < 0.95 * SIGMA
    rsq = tmp_path / "rsq.table"
    rsq.write_text("WCA\nN 3 RSQ 0.8 1.1\n\n1 0.8 1 1\n2 0.9 1 1\n3 1.1 0 0\n")
    plain = tmp_path / "plain.table"
    plain.write_text("# r U F\n0.8 1 1\n0.9 1 1\n1.05 0 0\n")
    cases = [
        (_table_potential(rsq), r"rsq\.table \(keyword WCA\).*RSQ"),
        (_table_potential(late, **{"1-2": "SF"}), r"late\.table \(keyword SF\): no section"),
        (
            PairPotential(style="table", tables={("1", "1"): (late, "WCA")}),
            r'pairs has no "1-2" table',
        ),
        (
            _one_table(plain, None),
            r"plain\.table: the r grid is not uniform",
        ),
    ]
    for potential, message in cases:
        with pytest.raises(MappingError, match=message) as e:
            map_trajectory(dump, data, "molecule", out, pair_potential=potential, **kw)
        assert "\n" not in str(e.value)


def test_pair_potential_table_builds_the_parameters_an_openmm_system_would(lammps_run) -> None:
    data, _ = lammps_run
    assert read_lammps_pair_coeffs(data) == {("1", "1"): (1.0, 1.0), ("2", "2"): (1.0, 1.0)}
    types = np.array(["1", "2", "1"] * 2)
    bonds = np.array([[0, 1], [1, 2], [3, 4], [4, 5]])
    nbp = nonbonded_from_pair_potential(replace(WCA, data_file=data), types, bonds, UNITS)
    assert nbp.kind == "wca" and nbp.shifted
    np.testing.assert_allclose(nbp.sigma, SIGMA)
    np.testing.assert_allclose(nbp.epsilon, EPSILON)
    assert math.isclose(nbp.cutoff, 2 ** (1 / 6) * SIGMA)
    assert nbp.exclusions.tolist() == [[0, 1], [1, 2], [3, 4], [4, 5]]
    assert bonded_exclusions(6, bonds, "1-3").tolist() == [
        [0, 1], [0, 2], [1, 2], [3, 4], [3, 5], [4, 5]
    ]  # fmt: skip
    lj = PairPotential(
        style="lj",
        cutoff=2.5,
        coefficients={("A", "A"): (1.0, 1.0), ("B", "B"): (0.5, 2.0)},
        mixing="arithmetic",
    )
    nbp = nonbonded_from_pair_potential(lj, np.array(["A", "B"]), None, UNITS)
    assert nbp.kind == "lj" and math.isclose(nbp.cutoff, 2.5 * SIGMA)
    np.testing.assert_allclose(nbp.epsilon, [EPSILON, 0.5 * EPSILON])
    # LAMMPS's default geometric mixing of unequal sigmas is not what the kernel computes
    with pytest.raises(MappingError, match=r'pairs\."A-B".*Lorentz-Berthelot'):
        nonbonded_from_pair_potential(
            PairPotential(style="lj", cutoff=2.5, coefficients=lj.coefficients),
            np.array(["A", "B"]),
            None,
            UNITS,
        )
    with pytest.raises(MappingError, match=r'pairs has no "C-C"'):
        nonbonded_from_pair_potential(lj, np.array(["A", "C"]), None, UNITS)


def test_lammps_dump_needs_its_units_and_frame_interval(lammps_run, tmp_path) -> None:
    data, dump = lammps_run
    out = tmp_path / "cg.h5md"
    with pytest.raises(MappingError, match=r"does not say its units; set trajectory\.units"):
        map_trajectory(dump, data, "molecule", out, cg_cutoff=0.9)
    with pytest.raises(MappingError, match=r"set trajectory\.frame_interval") as err:
        map_trajectory(dump, data, "molecule", out, units=UNITS, cg_cutoff=0.9)
    assert "\n" not in str(err.value) and not out.exists()


def _nm_universe(data: Path, dump: Path, to_file: float = 10.0):
    """The dump as an MDAnalysis universe in its base units (Å, ps, kJ/(mol Å); with
    ``to_file = 1``: nm, ps, kJ/(mol nm)), with names, residues and times, for MDAnalysis's
    writers."""
    import MDAnalysis as mda
    from MDAnalysis.coordinates.memory import MemoryReader

    frames = _read_dump(dump)
    u = mda.Universe(str(data))
    u.add_TopologyAttr("names", np.where(frames[0]["type"] == 2, "B", "A"))
    u.add_TopologyAttr("resnames", ["TRI"] * len(u.residues))
    u.load_new(
        np.array([_xyz(f, "x") for f in frames]) * SIGMA * to_file,
        format=MemoryReader,
        velocities=np.array([_xyz(f, "v") for f in frames]) * SIGMA / TAU * to_file,
        forces=np.array([_xyz(f, "f") for f in frames]) * EPSILON / SIGMA / to_file,
        dimensions=np.r_[np.full(3, EDGE * SIGMA * to_file), 90, 90, 90],
        dt=FRAME_TAU * TAU,
    )
    return u


def _openmm_system(data: Path, path: Path) -> Path:
    """The LAMMPS model as an OpenMM System (WCA = LJ cut at 2^(1/6) σ, bonds excluded)."""
    import MDAnalysis as mda
    import openmm

    u = mda.Universe(str(data))
    system = openmm.System()
    nb = openmm.NonbondedForce()
    nb.setNonbondedMethod(openmm.NonbondedForce.CutoffPeriodic)
    nb.setCutoffDistance(2 ** (1 / 6) * SIGMA)
    nb.setUseDispersionCorrection(False)
    for mass in u.atoms.masses:
        system.addParticle(float(mass) * MASS)
        nb.addParticle(0.0, SIGMA, EPSILON)
    for i, j in u.atoms.bonds.indices:
        nb.addException(int(i), int(j), 0.0, SIGMA, 0.0)
    system.addForce(nb)
    box = EDGE * SIGMA
    system.setDefaultPeriodicBoxVectors((box, 0, 0), (0, box, 0), (0, 0, box))
    path.write_text(openmm.XmlSerializer.serialize(system))
    return path


@pytest.fixture(scope="module")
def dump_mapped(lammps_run, tmp_path_factory) -> Path:
    data, dump = lammps_run
    out = tmp_path_factory.mktemp("dump_mapped") / "cg.h5md"
    map_trajectory(
        dump,
        data,
        "molecule",
        out,
        units=UNITS,
        frame_interval=FRAME_TAU,
        pair_potential=WCA,
        cg_cutoff=0.96,
    )
    return out


def _same_cg(a: Path, b: Path) -> None:
    """Two CG files of the same frames agree to MDAnalysis's single-precision input."""
    ca, cb = read_h5md(a, group="trajectory"), read_h5md(b, group="trajectory")
    np.testing.assert_allclose(cb.box, ca.box, rtol=1e-6)
    np.testing.assert_allclose(cb.time, ca.time, rtol=1e-6)
    np.testing.assert_allclose(cb.masses, ca.masses, rtol=1e-6)
    np.testing.assert_allclose(cb.position, ca.position, atol=1e-5)
    np.testing.assert_allclose(cb.velocity, ca.velocity, atol=1e-5 * np.abs(ca.velocity).max())
    np.testing.assert_allclose(cb.force, ca.force, atol=1e-5 * np.abs(ca.force).max())
    pa, pb = read_pair_forces(a), read_pair_forces(b)
    for t in range(ca.n_frames):
        np.testing.assert_array_equal(pb[t].pairs, pa[t].pairs)
        scale = np.abs(pa[t].values).max()
        np.testing.assert_allclose(pb[t].values, pa[t].values, atol=2e-5 * scale)


def test_gromacs_trr_with_gro_maps_like_the_dump(lammps_run, dump_mapped, tmp_path) -> None:
    """The same frames written as TRR + GRO by MDAnalysis (nm, ps, times in the file) with the
    model as an OpenMM System XML: the same CG trajectory and pair forces as the lj dump with
    the pair-potential table."""
    import MDAnalysis as mda

    data, dump = lammps_run
    u = _nm_universe(data, dump)
    gro, trr = tmp_path / "conf.gro", tmp_path / "traj.trr"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u.atoms.write(str(gro))
        with mda.Writer(str(trr), u.atoms.n_atoms) as w:
            for ts in u.trajectory:
                ts.data["step"] = 300 + DUMP_EVERY * ts.frame
                w.write(u.atoms)
    xml = _openmm_system(data, tmp_path / "system.xml")
    out = tmp_path / "cg.h5md"
    map_trajectory(trr, gro, "molecule", out, system_xml=xml, cg_cutoff=0.96)
    _same_cg(dump_mapped, out)
    # the TRR's times are single precision (uneven by 1e-7 of an interval here, 3e-5 at 30 ps,
    # which the correlation estimators refuse): they come from the exact steps instead
    with mda.coordinates.TRR.TRRReader(str(trr)) as reader:
        stored = np.array([ts.time for ts in reader])
    assert np.ptp(np.diff(stored)) > 0
    dt = np.diff(read_h5md(out, group="trajectory").time)
    assert np.ptp(dt) <= 1e-12 * dt[0] and math.isclose(dt[0], FRAME_TAU * TAU, rel_tol=1e-6)
    # units = "nm" reads the file's numbers as they are (MDAnalysis' nm -> Å conversion off)
    map_trajectory(trr, gro, "molecule", out, units="nm", system_xml=xml, cg_cutoff=0.96)
    _same_cg(dump_mapped, out)
    # a TRR has its times: a frame interval that contradicts them is refused
    with pytest.raises(MappingError, match=r"frame_interval gives 1 ps"):
        map_trajectory(trr, gro, "molecule", out, system_xml=xml, cg_cutoff=0.96,
                       frame_interval=1.0)  # fmt: skip


def test_h5md_of_mdanalysis_writer_maps_like_the_dump(lammps_run, dump_mapped, tmp_path) -> None:
    """The same frames written by MDAnalysis's H5MDWriter (its own unit attributes and
    times), with the LAMMPS data file as topology and the pair-potential table."""
    import MDAnalysis as mda

    data, dump = lammps_run
    u = _nm_universe(data, dump)
    h5 = tmp_path / "traj.h5md"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        units = {"lengthunit": "nm", "velocityunit": "nm/ps", "forceunit": "kJ/(mol*nm)"}
        kw = {"velocities": True, "forces": True, "timeunit": "ps", **units}
        with mda.Writer(str(h5), u.atoms.n_atoms, **kw) as w:
            for ts in u.trajectory:
                ts.data["step"] = 300 + DUMP_EVERY * ts.frame
                w.write(u.atoms)
    out = tmp_path / "cg.h5md"
    # the file's numbers are nm, ps, kJ/mol: the table in the same units
    pp = PairPotential(style="wca", coefficients={("1", "1"): (EPSILON, SIGMA),
                                                  ("2", "2"): (EPSILON, SIGMA)})  # fmt: skip
    # the data file's masses are in m: the scheme gives them in amu
    scheme = MappingScheme.per_molecule(u.atoms.resindices, u.atoms.masses * MASS)
    map_trajectory(h5, data, scheme, out, pair_potential=pp, cg_cutoff=0.96)
    _same_cg(dump_mapped, out)
    # it declares its units: other units for it are refused
    with pytest.raises(MappingError, match=r"declares the units.*remove trajectory\.units"):
        map_trajectory(h5, data, "molecule", out, units="real", cg_cutoff=0.96)


def _h5md_without_units(path: Path, u) -> None:
    """A minimal H5MD 1.1 file by h5py (MDAnalysis's writer cannot omit the units of forces):
    positions, velocities, forces, box, steps and times, no ``unit`` attributes."""
    import h5py

    n_frames = len(u.trajectory)
    with h5py.File(path, "w") as f:
        h5 = f.create_group("h5md")
        h5.attrs["version"] = np.array([1, 1])
        h5.create_group("author").attrs["name"] = "test"
        h5.create_group("creator").attrs.update({"name": "h5py", "version": "1"})
        g = f.create_group("particles/trajectory")
        box = g.create_group("box")
        box.attrs["dimension"], box.attrs["boundary"] = 3, ["periodic"] * 3
        steps = 300 + DUMP_EVERY * np.arange(n_frames)
        times = np.arange(n_frames) * FRAME_TAU * TAU
        data = {"position": [], "velocity": [], "force": [], "box/edges": []}
        for ts in u.trajectory:
            data["position"].append(ts.positions.copy())
            data["velocity"].append(ts.velocities.copy())
            data["force"].append(ts.forces.copy())
            data["box/edges"].append(ts.dimensions[:3].copy())
        for name, values in data.items():
            e = g.create_group(name)
            e["value"] = np.array(values, dtype=np.float64)
            e["step"], e["time"] = steps, times


def test_h5md_without_units_needs_them(lammps_run, dump_mapped, tmp_path) -> None:
    """An H5MD without unit attributes (numbers in nm, ps, kJ/mol) is refused without
    trajectory.units and maps like the dump with units = "nm"."""
    data, dump = lammps_run
    u = _nm_universe(data, dump, to_file=1.0)
    h5 = tmp_path / "raw.h5md"
    _h5md_without_units(h5, u)
    out = tmp_path / "cg.h5md"
    with pytest.raises(MappingError, match=r"gives no units for its data; set trajectory\.units"):
        map_trajectory(h5, data, "molecule", out, cg_cutoff=0.96)
    pp = PairPotential(style="wca", coefficients={("1", "1"): (EPSILON, SIGMA),
                                                  ("2", "2"): (EPSILON, SIGMA)})  # fmt: skip
    scheme = MappingScheme.per_molecule(u.atoms.resindices, u.atoms.masses * MASS)
    map_trajectory(h5, data, scheme, out, units="nm", pair_potential=pp, cg_cutoff=0.96)
    _same_cg(dump_mapped, out)


# ---------------------------------------------------------------------------------------------
# mzdpd check / run refuse a from_trajectory scene that cannot finish


def _scene(tmp_path: Path, data: Path, dump: Path, **trajectory) -> Path:
    import tomli_w

    t = {"file": str(dump), "topology": str(data), "cg_cutoff": 0.96, "kT": EPSILON}
    t.update(trajectory)
    scene = {
        "scene": {
            "name": "lj",
            "workflow": "from_trajectory",
            "seed": 1,
            "output_dir": str(tmp_path / "run"),
        },
        "trajectory": {k: v for k, v in t.items() if v is not None},
        "estimate": {"friction": {"method": "green_kubo"}},
        "dpd": {"integrator": "vv", "dt": 0.01, "steps": 200},
    }
    path = tmp_path / "scene.toml"
    path.write_text(tomli_w.dumps(scene))
    return path


LJ_KEYS = {"units": "lj", "sigma": SIGMA, "epsilon": EPSILON, "mass": MASS}
WCA_TABLE = {"style": "wca", "exclude": "1-2"}


@pytest.mark.parametrize(
    ("keys", "words"),
    [
        ({}, ["trajectory.units", "does not say its units"]),
        (LJ_KEYS, ["trajectory.frame_interval", "does not store the time"]),
        (
            {**LJ_KEYS, "frame_interval": FRAME_TAU},
            ["green_kubo", "trajectory.pair_potential", "trajectory.system"],
        ),
        (
            {
                **LJ_KEYS,
                "frame_interval": FRAME_TAU,
                "pair_potential": WCA_TABLE,
                "cg_cutoff": 1.1,
            },
            ["trajectory.cg_cutoff", "half the smallest box edge"],
        ),
    ],
    ids=["no-units", "no-frame-interval", "no-pair-forces", "cutoff-over-half-box"],
)
def test_check_refuses_a_scene_that_cannot_finish(lammps_run, tmp_path, capsys, keys, words):
    data, dump = lammps_run
    scene = _scene(tmp_path, data, dump, **keys)
    code = main(["check", str(scene)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("mzdpd: error: "), err
    for word in words:
        assert word in err, (word, err)
    # `mzdpd run` refuses it the same way, before any stage has run
    assert main(["run", str(scene), "--quiet"]) == 2
    assert capsys.readouterr().err == err
    assert not (tmp_path / "run" / "map").exists()


def test_check_refuses_memory_friction_without_pair_forces(lammps_run, tmp_path, capsys):
    """method = "memory" needs the pair forces exactly as green_kubo does."""
    import tomllib

    import tomli_w

    data, dump = lammps_run
    scene = _scene(tmp_path, data, dump, **LJ_KEYS, frame_interval=FRAME_TAU)
    content = tomllib.loads(scene.read_text())
    content["estimate"]["friction"]["method"] = "memory"
    scene.write_text(tomli_w.dumps(content))
    assert main(["check", str(scene)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert 'estimate.friction.method = "memory" needs the bead pair forces' in err, err


def test_check_accepts_the_lj_scene_and_says_what_it_read(lammps_run, tmp_path, capsys):
    data, dump = lammps_run
    keys = {**LJ_KEYS, "frame_interval": FRAME_TAU, "pair_potential": WCA_TABLE}
    assert main(["check", str(_scene(tmp_path, data, dump, **keys))]) == 0
    out = capsys.readouterr().out
    assert ": ok (from_trajectory workflow; stages map," in out and "friction" in out
    read = out.splitlines()[1]
    assert f"5 frames, {FRAME_TAU * TAU:g} ps apart of 180 atoms (60 beads)" in read, read
    assert f"box {EDGE * SIGMA:g} x" in read and "pair forces atom cutoff" in read, read


def test_check_reads_the_pair_tables_of_a_scene(lammps_run, tmp_path, capsys):
    """``style = "table"`` through the scene: the table files resolve relative to the scene,
    their largest r is the pair-force cutoff; a table that does not exist, or a table key with
    style wca, is one line naming the key or the file."""
    data, dump = lammps_run
    _write_table(tmp_path / "wca.table", {"WCA": _table_sections()["WCA"]})
    pairs = {k: {"table": "wca.table", "keyword": "WCA"} for k in ("1-1", "1-2", "2-2")}
    keys = {**LJ_KEYS, "frame_interval": FRAME_TAU}
    table = {"style": "table", "pairs": pairs}
    assert main(["check", str(_scene(tmp_path, data, dump, **keys, pair_potential=table))]) == 0
    read = capsys.readouterr().out.splitlines()[1]
    assert f"pair forces atom cutoff {2 ** (1 / 6) * SIGMA:g} nm" in read, read
    missing = {**pairs, "1-2": {"table": "none.table", "keyword": "WCA"}}
    bad = [
        ({"style": "table", "pairs": missing}, "none.table: cannot read the pair table"),
        ({"style": "wca", "pairs": pairs}, 'pairs."1-1".table'),
    ]
    for pp, words in bad:
        assert main(["check", str(_scene(tmp_path, data, dump, **keys, pair_potential=pp))]) != 0
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1, err


def test_gromacs_trr_runs_to_a_report_with_green_kubo(tmp_path) -> None:
    """A TRR + GRO (401 frames, 5.9 ps of NVE) through ``mzdpd run`` of a from_trajectory scene:
    masses from a scheme JSON, pair forces from a WCA table in nm and kJ/mol, Green–Kubo
    friction, a small validation, a report. The CG diffusion with that friction is the MD's
    within a factor 2 (1.35 measured; the 10x of a length read as Å or a guessed 1 ps frame
    interval fails it), and the CG times are evenly spaced although the TRR's are single
    precision (stored as they are, the Green–Kubo stage refuses them)."""
    import MDAnalysis as mda
    import tomli_w

    data, dump, _ = _run_lammps(tmp_path, "lj", n_dumps=400)
    u = _nm_universe(data, dump)
    gro, trr = tmp_path / "conf.gro", tmp_path / "traj.trr"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u.atoms.write(str(gro))
        with mda.Writer(str(trr), u.atoms.n_atoms) as w:
            for ts in u.trajectory:
                ts.data["step"] = 300 + DUMP_EVERY * ts.frame
                w.write(u.atoms)
    masses = np.where(_read_dump(dump)[0]["type"] == 2, 2.0, 1.0) * MASS
    groups = [[3 * m, 3 * m + 1, 3 * m + 2] for m in range(N_MOL)]
    MappingScheme.from_groups(groups, masses).save(tmp_path / "trimers.json")
    r, e, f = _table_sections()["WCA"]
    _write_table(tmp_path / "wca.table", {"WCA": (r * SIGMA, e * EPSILON, f * EPSILON / SIGMA)})
    table = {"table": "wca.table", "keyword": "WCA"}
    scene = {
        "scene": {"name": "trr", "workflow": "from_trajectory", "seed": 1,
                  "output_dir": str(tmp_path / "run")},
        "trajectory": {"file": "traj.trr", "topology": "conf.gro", "scheme": "trimers.json",
                       "cg_cutoff": 0.96, "kT": EPSILON,
                       "pair_potential": {"style": "table", "exclude": "none",
                                          "pairs": dict.fromkeys(("A-A", "A-B", "B-B"), table)}},
        "estimate": {"friction": {"method": "green_kubo", "max_lag_ps": 1.0}},
        "dpd": {"integrator": "vv", "dt": 0.005, "steps": 1000},
        "validate": {"friction_variants": ["radial+transverse"], "sweep_integrators": ["vv"],
                     "sweep_dt": [0.005], "md_fractions": [1.0]},
    }  # fmt: skip
    path = tmp_path / "scene.toml"
    path.write_text(tomli_w.dumps(scene))
    assert main(["run", str(path), "--quiet"]) == 0
    report = tmp_path / "run" / "report"
    assert "Green–Kubo" in (report / "report.html").read_text()
    metrics = json.loads((report / "metrics.json").read_text())["metrics"]
    assert 0.5 < metrics["diffusion_cg"] / metrics["diffusion_md"] < 2.0, metrics
    dt = np.diff(read_h5md(tmp_path / "run" / "map" / "cg.h5md", group="trajectory").time)
    assert np.ptp(dt) <= 1e-12 * dt[0]


def test_map_command_takes_the_units_as_flags(lammps_run, tmp_path, capsys):
    data, dump = lammps_run
    out = tmp_path / "cg.h5md"
    args = ["map", str(dump), "--topology", str(data), "--cg-cutoff", "0.9", "--out", str(out)]
    assert main(args) == 2
    assert "--units" in capsys.readouterr().err
    lj = ["--units", "lj", "--sigma", str(SIGMA), "--epsilon", str(EPSILON), "--mass", str(MASS)]
    assert main([*args, *lj[:-2]]) == 2
    assert "--mass is required" in capsys.readouterr().err
    assert main([*args, *lj[2:]]) == 2
    assert "--sigma is a scale of --units lj" in capsys.readouterr().err
    assert main([*args, *lj, "--frame-interval", str(FRAME_TAU), "--quiet"]) == 0
    cg = read_h5md(out, group="trajectory")
    np.testing.assert_allclose(cg.box[0], EDGE * SIGMA)
    np.testing.assert_allclose(np.diff(cg.time), FRAME_TAU * TAU, rtol=1e-12)
