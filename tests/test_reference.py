"""The Groot–Warren fluid against LAMMPS (data/reference/gw_fluid_lammps.json).

LAMMPS ran N = 24000 with velocity Verlet (`pair_style dpd`); here N = 3000 with `vv`, which
should agree within the statistical errors of this short run (finite-size effects on T, P and
g(r) at this box size are below them)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mzdpd.analysis import RadialDistribution, RDFSampler
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "reference" / "gw_fluid_lammps.json"


@pytest.mark.parametrize("dt", [0.01, 0.04])
def test_gw_fluid_matches_lammps(dt):
    ref = json.loads(REFERENCE.read_text())[f"{dt:g}"]
    model = CGModel(
        ("A",),
        (1.0,),
        (PairInteraction("A", "A", 1.0, GrootWarrenForce(25.0), WeightFriction(4.5)),),
    )
    engine = DPDEngine(model, integrator="vv", dt=dt, kT=1.0, seed=31)
    state = State.random(model, [3000], 10.0, 1.0, 5)
    warm = engine.run(state, round(8.0 / dt), thermo_interval=50).state
    rdf = RadialDistribution(1, 2.0, 100)
    thermo = engine.run(
        warm, round(16.0 / dt), thermo_interval=5, samplers=[RDFSampler(rdf, 20)]
    ).thermo
    # errors of the means over 16 ps of 3000 beads: ~0.002 in k_BT, ~0.02 in P
    assert thermo.kT_kinetic[1:].mean() == pytest.approx(ref["T_kin"], abs=0.008)
    assert thermo.pressure[1:].mean() == pytest.approx(ref["pressure_total_virial"], abs=0.08)
    g = rdf.result().g[0, 0]
    np.testing.assert_allclose(rdf.result().r, ref["rdf_r"], atol=1e-9)
    assert np.abs(g - np.asarray(ref["rdf_g"])).max() < 0.04
