"""A LAMMPS ``units lj`` trajectory taken through ``mzdpd run`` (issue 18), end to end.

The lammps wheel runs 60 bead-spring trimers (types 1-2-1, masses 1, 2, 1 m; harmonic bonds
K = 100 ε/σ², r0 = 0.97 σ; WCA between non-bonded pairs, ``special_bonds lj 0 1 1``) in a
cube of 7 σ: Langevin equilibration, then NVE with a ``dump custom id mol type xu yu zu vx vy
vz fx fy fz`` every ``--every`` steps. The scene maps it with σ = 0.3 nm, ε = 2 kJ/mol,
m = 12 amu (``[trajectory] units = "lj"``), pair forces from the data file's Pair Coeffs
(``[trajectory.pair_potential] style = "wca"``), Green–Kubo friction, and runs the DPD
model and its validation. Prints ``mzdpd check`` and the headline metrics as JSON.

Reproduce (about 5 minutes on 2 shared cores, mostly the validation stage):
    python benchmarks/lammps_lj_trajectory.py --out /tmp/lammps_lj
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.metadata
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

SIGMA, EPSILON, MASS = 0.3, 2.0, 12.0  # nm, kJ/mol, amu
N_MOL, EDGE, DT = 60, 7.0, 0.005  # molecules, box edge in σ, time step in τ


def _lammps():
    for f in importlib.metadata.files("mpich") or []:  # liblammps links the wheel's libmpi
        if f.name == "libmpi.so.12":
            ctypes.CDLL(str(f.locate()), mode=ctypes.RTLD_GLOBAL)
            break
    from lammps import lammps

    return lammps(cmdargs=["-log", "none", "-screen", "none"])


def write_data(path: Path) -> None:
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
    head = [
        "trimers",
        "",
        f"{len(atoms)} atoms",
        f"{len(bonds)} bonds",
        "2 atom types",
        "1 bond types",
        "",
        *(f"0 {EDGE} {a}lo {a}hi" for a in "xyz"),
        "",
        "Masses",
        "",
        "1 1.0",
        "2 2.0",
        "",
        "Pair Coeffs # lj/cut",
        "",
        "1 1.0 1.0",
        "2 1.0 1.0",
        "",
        "Atoms # molecular",
        "",
    ]
    path.write_text("\n".join([*head, *atoms, "", "Bonds", "", *bonds]) + "\n")


SCENE = """[scene]
name = "lammps_lj_trimers"
workflow = "from_trajectory"
seed = 1
output_dir = "{out}/run"

[trajectory]
file = "traj.dump"
topology = "topo.data"
units = "lj"
sigma = {sigma}
epsilon = {epsilon}
mass = {mass}
frame_interval = {interval}
cg_cutoff = 0.96
kT = {epsilon}

[trajectory.pair_potential]
style = "wca"

[estimate.friction]
method = "green_kubo"
max_lag_ps = 2.0

[dpd]
integrator = "vv"
dt = 0.01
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
        write_data {out / "topo.data"}
        unfix heat
        dump d all custom {args.every} {out / "traj.dump"} id mol type xu yu zu vx vy vz fx fy fz
        dump_modify d sort id
        run {args.steps}
    """.strip().splitlines():
        lmp.command(line.strip())
    lmp.close()
    scene = out / "scene.toml"
    scene.write_text(
        SCENE.format(out=out, sigma=SIGMA, epsilon=EPSILON, mass=MASS, interval=DT * args.every)
    )
    mzdpd = [sys.executable, "-m", "mzdpd.cli"]
    subprocess.run([*mzdpd, "check", str(scene)], check=True)
    subprocess.run([*mzdpd, "run", str(scene), "--quiet"], check=True)
    metrics = json.loads((out / "run" / "report" / "metrics.json").read_text())["metrics"]
    tau = SIGMA * math.sqrt(MASS / EPSILON)
    keys = ("rdf_error", "diffusion_md", "diffusion_cg", "diffusion_rel_error", "vacf_error",
            "timescale_separation")  # fmt: skip
    print(json.dumps({"tau_ps": tau, **{k: metrics.get(k) for k in keys}}))


if __name__ == "__main__":
    main()
