"""Pressure corrections of a CG model (issue 17 item 2): the ramp's virial derivative, the
target-driven ramp iteration, and the volume term U₀(V) of a model."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from cg_models import RC, gw_model

from mzdpd.config import ConfigError, parse_scene
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.estimators import EstimatorError
from mzdpd.estimators.ibi.pressure_matching import (
    corrected_model,
    match_pressure_ramp,
    measure_model,
    ramp_pressure_slope,
)
from mzdpd.model import CGModel

ROOT = Path(__file__).resolve().parents[1]


def test_slope_of_an_ideal_gas():
    """g = 1: ∂P/∂A = 2π/3 N(N − 1)/V²/r_c ∫₀^{r_c} r³ dr = π N(N − 1)/V² r_c³ / 6."""
    n = 4000
    edges = np.linspace(0.0, 2.0, n + 1)
    r = 0.5 * (edges[1:] + edges[:-1])
    count, volume, rc = 300, 100.0, 1.2
    slope = ramp_pressure_slope(r, np.ones((1, 1, n)), [count], volume, np.array([[rc]]))
    expected = math.pi * count * (count - 1) / volume**2 * rc**3 / 6.0
    assert slope == pytest.approx(expected, rel=1e-5)


def test_slope_is_the_ramp_virial_of_a_frozen_configuration():
    """The ramp A (1 − r/r_c) added to a model changes the conservative pressure of one
    configuration by A/(3 V r_c) Σ_{pairs r < r_c} r, which the slope formula gives from that
    configuration's g(r) up to the binning."""
    from mzdpd.analysis import RadialDistribution

    model = gw_model()
    state = State.random(model, [192], 4.0, 1.0, 3)
    state = DPDEngine(model, integrator="shardlow", dt=0.02, kT=1.0, seed=1).run(state, 200).state
    amplitude = 0.7
    ramped = corrected_model(model, amplitude)
    p0, p1 = (
        DPDEngine(m, integrator="shardlow", dt=0.02, kT=1.0, seed=1)
        .run(state, 0)
        .thermo.pressure_conservative[0]
        for m in (model, ramped)
    )
    rdf = RadialDistribution(1, 1.9, 950)
    for _ in range(2):  # one frame, twice: the result needs two blocks
        rdf.accumulate(state.positions, state.box, state.types)
    res = rdf.result(2)
    slope = ramp_pressure_slope(res.r, res.g, [192], 64.0, np.array([[RC]]))
    assert (p1 - p0) == pytest.approx(amplitude * slope, rel=2e-3)


def test_ramp_brings_a_too_soft_fluid_to_the_target_pressure():
    """Target: a Groot–Warren fluid with a = 25; start: a = 20, 10 % low in pressure. The ramp
    iteration reaches |P/P_target − 1| ≤ 5 % with the RDF within twice its noise."""
    kT = 1.0
    target_model = gw_model(a=25.0)
    start = State.random(target_model, [192], 4.0, kT, 3)
    ref = measure_model(
        target_model, start, kT, 1.9, 38, equilibration_steps=500, production_steps=4000, seed=7
    )
    soft = gw_model(a=20.0)
    before = measure_model(soft, ref.state, kT, 1.9, 38, production_steps=2000, seed=8)
    assert before.pressure < 0.95 * ref.pressure
    r = (np.arange(38) + 0.5) * 1.9 / 38
    result = match_pressure_ramp(
        soft, ref.state, kT, ref.pressure, r, ref.g, ref.g_error,
        iterations=5, production_steps=4000, seed=11,
    )  # fmt: skip
    best = result.steps[result.best]
    assert result.status == "matched"
    assert abs(best.pressure / ref.pressure - 1.0) <= 0.05
    assert best.rdf_error <= 2.0 * best.rdf_noise
    assert best.amplitude > 0.0  # a repulsive ramp for a too-low pressure
    assert result.model.provenance == soft.provenance


def test_ramp_refuses_a_missing_target_pressure():
    model = gw_model()
    state = State.random(model, [64], 4.0, 1.0, 3)
    r = (np.arange(10) + 0.5) * 0.19
    with pytest.raises(EstimatorError, match="MD pressure"):
        match_pressure_ramp(model, state, 1.0, math.nan, r, np.ones(10), np.ones(10) * 0.1)


def test_volume_term_shifts_the_thermo_pressures_and_survives_a_file(tmp_path):
    model = gw_model()
    shifted = CGModel(model.bead_types, model.masses, model.pairs, volume_pressure=1.75)
    state = State.random(model, [192], 4.0, 1.0, 3)
    a, b = (
        DPDEngine(m, integrator="shardlow", dt=0.02, kT=1.0, seed=2)
        .run(state, 20, thermo_interval=5)
        .thermo
        for m in (model, shifted)
    )
    np.testing.assert_allclose(b.pressure - a.pressure, 1.75, rtol=1e-12)
    np.testing.assert_allclose(b.pressure_conservative - a.pressure_conservative, 1.75, rtol=1e-12)
    np.testing.assert_allclose(b.pressure_tensor[:, :3] - a.pressure_tensor[:, :3], 1.75)
    np.testing.assert_array_equal(b.pressure_tensor[:, 3:], a.pressure_tensor[:, 3:])
    loaded = CGModel.load(shifted.save(tmp_path / "m.h5"))
    assert loaded.volume_pressure == 1.75
    assert CGModel.load(model.save(tmp_path / "plain.h5")).volume_pressure == 0.0


def test_pressure_route_config_error_names_the_key():
    with open(ROOT / "configs" / "star_melt_small.toml", "rb") as fh:
        data = tomllib.load(fh)
    assert parse_scene(data, "s.toml").estimate.pressure.route == "volume"  # as shipped
    del data["estimate"]["pressure"]
    assert parse_scene(data, "s.toml").estimate.pressure.route == "none"  # the default
    data["estimate"]["pressure"] = {"route": "ramp", "iterations": 3}
    assert parse_scene(data, "s.toml").estimate.pressure.iterations == 3
    data["estimate"]["pressure"] = {"route": "magic"}
    with pytest.raises(ConfigError) as info:
        parse_scene(data, "s.toml")
    message = str(info.value)
    assert "estimate.pressure.route" in message and "ramp" in message
    assert len(message.splitlines()) == 1
