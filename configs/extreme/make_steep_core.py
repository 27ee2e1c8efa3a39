"""Write the inputs of configs/extreme/steep_core.toml: the CG model with a steep tabulated core
(steep_core_model.h5) and a lattice start (steep_core_start.h5md), which the scene schema
cannot express inline (tabulated pair forces; a start without overlaps).

The pair force is the WCA repulsion of σ = 0.8 nm, ε = 1 kJ/mol,
f(r) = 48 ε/r (σ/r)¹² − 24 ε/r (σ/r)⁶ for r < 2^(1/6) σ, tabulated on 401 points from 0.6 nm
to the cutoff 1 nm (held at f(0.6) = 2301 kJ/mol/nm below), with the Groot–Warren friction
γ = 450 amu/ps (the WCA pairs sit where the weight (1 − r/r_c)² is ~0.01). The start is a
5 × 5 × 5 lattice of spacing 1 nm (no pair within the cutoff) with Maxwell–Boltzmann
velocities at k_BT = 1 kJ/mol (seed 1, centre-of-mass velocity removed).

Run from the repository root:  python configs/extreme/make_steep_core.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mzdpd.io.h5md import H5MDWriter
from mzdpd.model import CGModel, PairInteraction, TabulatedForce, WeightFriction

SIGMA, CUTOFF, BOX, N_SIDE = 0.8, 1.0, 5.0, 5


def steep_core_model() -> CGModel:
    r = np.linspace(0.6, CUTOFF, 401)
    # (σ/r)^6 by products, not ``**``: numpy's power takes a SIMD path on some CPUs (AVX-512) that
    # rounds differently, and the committed file should be what any machine writes
    s2 = (SIGMA / r) * (SIGMA / r)
    s6 = s2 * s2 * s2
    f = np.where(r < 2 ** (1 / 6) * SIGMA, 48.0 / r * s6 * s6 - 24.0 / r * s6, 0.0)
    pair = PairInteraction("A", "A", CUTOFF, TabulatedForce(r, f), WeightFriction(450.0))
    return CGModel(("A",), (1.0,), (pair,), (), {"made_by": "configs/extreme/make_steep_core.py"})


def lattice_start() -> tuple[np.ndarray, np.ndarray]:
    g = (np.arange(N_SIDE) + 0.5) * BOX / N_SIDE
    positions = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    v = np.random.default_rng(1).standard_normal(positions.shape)
    return positions, v - v.mean(0)


def write(folder: Path) -> tuple[Path, Path]:
    model_path = steep_core_model().save(folder / "steep_core_model.h5")
    positions, velocities = lattice_start()
    start_path = folder / "steep_core_start.h5md"
    with H5MDWriter(
        start_path,
        n_particles=len(positions),
        box=np.full(3, BOX),
        group="trajectory",
        species=np.zeros(len(positions), dtype=np.int64),
        masses=np.ones(len(positions)),
        species_names=["A"],
        store=("position", "velocity"),
        provenance={"made_by": "configs/extreme/make_steep_core.py"},
    ) as writer:
        writer.append(0, 0.0, positions, velocities)
    return model_path, start_path


if __name__ == "__main__":
    for path in write(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent):
        print(path)
