"""A GROMACS TRR + GRO taken through ``mzdpd run`` (issue 18), end to end, Green–Kubo included.

The lammps wheel runs the 60 bead-spring trimers of ``benchmarks/lammps_lj_trajectory.py``
(types 1-2-1, masses 1, 2, 1 m; harmonic bonds K = 100 ε/σ², r0 = 0.97 σ; WCA between
non-bonded pairs) in a cube of 7 σ: Langevin equilibration, then NVE, dumped every ``--every``
steps with positions, velocities and forces. The frames are converted to OpenMM's units with
σ = 0.3 nm, ε = 2 kJ/mol, m = 12 amu and written by MDAnalysis's writers as a GROMACS TRR
(nm, ps, kJ/(mol nm), frame times in the file) and a GRO (atom names A, B; no masses, no
bonds), as a GROMACS user would have them. The scene gives what a GRO lacks:

* the masses, in a mapping-scheme JSON (one bead per trimer, 12 / 24 / 12 amu), and
* the pair potential, as ``[trajectory.pair_potential] style = "table"`` with one 3-column
  ``r U F`` table of WCA in nm and kJ/mol for the type pairs A-A, A-B, B-B (no exclusions: the
  bonded pairs lie within one bead, whose pairs the bead pair forces never include).

No units and no frame interval are given: the TRR has both. ``mzdpd check`` and then
``mzdpd run`` (map, RDF, BI, Green–Kubo friction, model, DPD, validation, report) run on it;
the headline metrics are printed as JSON. It takes 38 s wall on a quiet machine and 74 s beside
another run (mostly the validation stage's engine sweep and variants), over the 60 s of a test;
tests/test_trajectory_formats.py checks the TRR's mapping against the dump frame by frame.

Reproduce:
    python benchmarks/gromacs_trr_trajectory.py --out /tmp/gromacs_trr
(the report is then /tmp/gromacs_trr/run/report/report.html)
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.metadata
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np

SIGMA, EPSILON, MASS = 0.3, 2.0, 12.0  # nm, kJ/mol, amu
N_MOL, EDGE, DT = 60, 7.0, 0.005  # molecules, box edge in σ, time step in τ
TAU = SIGMA * np.sqrt(MASS / EPSILON)  # ps
ANGSTROM = 10.0  # Å per nm: MDAnalysis's writers take Å


def _lammps():
    for f in importlib.metadata.files("mpich") or []:  # liblammps links the wheel's libmpi
        if f.name == "libmpi.so.12":
            ctypes.CDLL(str(f.locate()), mode=ctypes.RTLD_GLOBAL)
            break
    from lammps import lammps

    return lammps(cmdargs=["-log", "none", "-screen", "none"])


def write_data(path: Path) -> None:
    """The LAMMPS data file of the trimers (random centres and orientations, seed 1)."""
    rng = np.random.default_rng(1)
    atoms, bonds = [], []
    for m in range(N_MOL):
        c = rng.uniform(0, EDGE, 3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        for a in range(3):
            x = (c + (a - 1) * 0.97 * d) % EDGE
            atoms.append(f"{3 * m + a + 1} {m + 1} {2 if a == 1 else 1} " + " ".join(map(str, x)))
        bonds += [
            f"{2 * m + 1} 1 {3 * m + 1} {3 * m + 2}",
            f"{2 * m + 2} 1 {3 * m + 2} {3 * m + 3}",
        ]
    head = ["trimers", "", f"{len(atoms)} atoms", f"{len(bonds)} bonds", "2 atom types",
            "1 bond types", "", *(f"0 {EDGE} {a}lo {a}hi" for a in "xyz"), "", "Masses", "",
            "1 1.0", "2 2.0", "", "Pair Coeffs # lj/cut", "", "1 1.0 1.0", "2 1.0 1.0", "",
            "Atoms # molecular", ""]  # fmt: skip
    path.write_text("\n".join([*head, *atoms, "", "Bonds", "", *bonds]) + "\n")


def read_dump(path: Path, n_atoms: int) -> dict[str, np.ndarray]:
    """Positions, velocities, forces (F, N, 3) and steps (F,) of a sorted ``dump custom id
    type xu yu zu vx vy vz fx fy fz``, in lj units."""
    lines = path.read_text().splitlines()
    per = 9 + n_atoms
    frames = [lines[k : k + per] for k in range(0, len(lines), per)]
    steps = np.array([int(f[1]) for f in frames])
    rows = np.array([[r.split() for r in f[9:]] for f in frames], dtype=np.float64)
    return {"step": steps, "x": rows[..., 2:5], "v": rows[..., 5:8], "f": rows[..., 8:11],
            "type": rows[0, :, 1].astype(int)}  # fmt: skip


def write_trr_gro(dump: dict, folder: Path, frame_ps: float) -> tuple[Path, Path]:
    """The dumped frames in nm, nm/ps, kJ/(mol nm) as ``traj.trr`` and ``conf.gro``."""
    import MDAnalysis as mda
    from MDAnalysis.coordinates.memory import MemoryReader

    n = dump["x"].shape[1]
    u = mda.Universe.empty(n, n_residues=N_MOL, atom_resindex=np.arange(n) // 3, trajectory=True)
    u.add_TopologyAttr("names", np.where(dump["type"] == 2, "B", "A"))
    u.add_TopologyAttr("resnames", ["TRI"] * N_MOL)
    u.add_TopologyAttr("resids", np.arange(1, N_MOL + 1))
    # MDAnalysis's base units are Å, ps, Å/ps, kJ/(mol Å); its TRR/GRO writers convert to nm
    u.load_new(
        dump["x"] * SIGMA * ANGSTROM,
        format=MemoryReader,
        velocities=dump["v"] * SIGMA / TAU * ANGSTROM,
        forces=dump["f"] * EPSILON / SIGMA / ANGSTROM,
        dimensions=np.r_[np.full(3, EDGE * SIGMA * ANGSTROM), 90, 90, 90],
        dt=frame_ps,
    )
    gro, trr = folder / "conf.gro", folder / "traj.trr"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # MDAnalysis: no elements, guessed types
        u.atoms.write(str(gro))
        with mda.Writer(str(trr), n) as w:
            for ts in u.trajectory:
                ts.data["step"] = int(dump["step"][ts.frame])
                w.write(u.atoms)
    return trr, gro


def write_wca_table(path: Path, points: int = 2000) -> Path:
    """WCA (σ = 0.3 nm, ε = 2 kJ/mol, shifted) as 3-column r U F in nm, kJ/mol, kJ/(mol nm),
    from 0.6 σ to its cutoff 2^(1/6) σ."""
    r = np.linspace(0.6 * SIGMA, 2 ** (1 / 6) * SIGMA, points)
    x6 = (SIGMA / r) ** 6
    u = 4 * EPSILON * (x6 * x6 - x6) + EPSILON
    f = 24 * EPSILON * (2 * x6 * x6 - x6) / r
    rows = "\n".join(f"{a:.15g} {b:.15g} {c:.15g}" for a, b, c in zip(r, u, f, strict=True))
    path.write_text("# WCA, sigma 0.3 nm, epsilon 2 kJ/mol: r (nm) U (kJ/mol) F (kJ/(mol nm))\n"
                    + rows + "\n")  # fmt: skip
    return path


def write_scheme(dump: dict, path: Path) -> Path:
    """One bead per trimer, with the masses the GRO does not carry (12, 24, 12 amu)."""
    from mzdpd.mapping import MappingScheme

    n = dump["x"].shape[1]
    masses = np.where(dump["type"] == 2, 2.0, 1.0) * MASS
    return MappingScheme.from_groups([[3 * m, 3 * m + 1, 3 * m + 2] for m in range(n // 3)],
                                     masses).save(path)  # fmt: skip


SCENE = """[scene]
name = "gromacs_trr_trimers"
workflow = "from_trajectory"
seed = 1
output_dir = "{out}/run"

[trajectory]
file = "traj.trr"           # nm, ps, kJ/(mol nm) and the frame times: no units, no interval
topology = "conf.gro"       # atom names A, B (types A, B); no masses, no bonds
scheme = "trimers.json"     # one bead per trimer, with the atom masses
cg_cutoff = 0.96
kT = {epsilon}

[trajectory.pair_potential]
style = "table"
exclude = "none"            # the GRO has no bonds; bonded pairs lie within one bead
pairs."A-A" = {{ table = "wca.table" }}
pairs."A-B" = {{ table = "wca.table" }}
pairs."B-B" = {{ table = "wca.table" }}

[estimate.friction]
method = "green_kubo"
max_lag_ps = 2.0

[dpd]
integrator = "vv"
dt = 0.005                  # the engine sweep of this model rejects 0.01 ps (kT off by 6 %)
steps = 2000
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, required=True, help="folder the LAMMPS run and its files are written to"
    )
    parser.add_argument("--steps", type=int, default=8000, help="NVE steps dumped")
    parser.add_argument("--every", type=int, default=20, help="steps between dumped frames")
    args = parser.parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    write_data(out / "in.data")
    lmp = _lammps()
    for line in f"""
        units lj
        atom_style molecular
        pair_style lj/cut {2 ** (1 / 6)!r}
        bond_style harmonic
        read_data {out / "in.data"}
        pair_modify shift yes
        bond_coeff 1 100 0.97
        special_bonds lj 0.0 1.0 1.0
        minimize 1e-6 1e-8 1000 10000
        reset_timestep 0
        velocity all create 1.0 5 mom yes
        fix heat all langevin 1.0 1.0 1.0 7
        fix move all nve
        timestep {DT}
        run 2000
        unfix heat
        dump d all custom {args.every} {out / "traj.dump"} id type xu yu zu vx vy vz fx fy fz
        dump_modify d sort id format float %.10g
        run {args.steps}
    """.strip().splitlines():
        lmp.command(line.strip())
    lmp.close()
    dump = read_dump(out / "traj.dump", 3 * N_MOL)
    write_trr_gro(dump, out, DT * args.every * TAU)
    write_wca_table(out / "wca.table")
    write_scheme(dump, out / "trimers.json")
    scene = out / "scene.toml"
    scene.write_text(SCENE.format(out=out, epsilon=EPSILON))
    mzdpd = [sys.executable, "-m", "mzdpd.cli"]
    subprocess.run([*mzdpd, "check", str(scene)], check=True)
    subprocess.run([*mzdpd, "run", str(scene), "--quiet"], check=True)
    metrics = json.loads((out / "run" / "report" / "metrics.json").read_text())["metrics"]
    keys = ("rdf_error", "diffusion_md", "diffusion_cg", "diffusion_rel_error", "vacf_error",
            "timescale_separation")  # fmt: skip
    print(json.dumps({"tau_ps": TAU, **{k: metrics.get(k) for k in keys}}))


if __name__ == "__main__":
    main()
