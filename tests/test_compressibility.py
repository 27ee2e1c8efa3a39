"""The isothermal compressibility from S(q → 0) (mzdpd.analysis.compressibility): the box's
wavevectors, S(q) of configurations whose S is known exactly, the ideal gas (S = 1,
κ_T = 1/(ρ k_BT)) and the Groot–Warren DPD fluid, whose κ_T⁻¹ = ρ ∂P/∂ρ is measured with the
engine at two densities."""

from __future__ import annotations

import math

import numpy as np
import pytest
from cg_models import gw_model

from mzdpd.analysis import block_average
from mzdpd.analysis.compressibility import (
    StructureFactor,
    box_wavevectors,
    isothermal_compressibility,
)
from mzdpd.dpd.engine import DPDEngine, State


def test_wavevectors_of_a_cubic_and_an_orthorhombic_box():
    """One of each ±q per shell: |n|² = 1, 2, 3, 4, 5 hold 3, 6, 4, 3, 12 vectors of a cube."""
    L = 5.0
    vectors, shell, q, n = box_wavevectors(np.full(3, L), 2.0 * np.pi / L * math.sqrt(5.0))
    np.testing.assert_allclose(q, 2.0 * np.pi / L * np.sqrt([1, 2, 3, 4, 5]))
    np.testing.assert_array_equal(n, [3, 6, 4, 3, 12])
    # no vector together with its negative
    keys = {tuple(np.round(v, 9)) for v in vectors}
    assert not any(tuple(np.round(-v, 9)) in keys for v in vectors)
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), q[shell])
    # a box of edges 4, 8, 8: the smallest |q| is 2π/8 (y and z), then 2π/8 √2, then 2π/4 (x)
    _, _, q, n = box_wavevectors(np.array([4.0, 8.0, 8.0]), 2.0 * np.pi / 4.0)
    np.testing.assert_allclose(q, 2.0 * np.pi / 8.0 * np.array([1.0, math.sqrt(2.0), 2.0]))
    np.testing.assert_array_equal(n, [2, 2, 3])  # (0,±1,0),(0,0,±1); (0,1,±1); x, y, z at 2π/4
    with pytest.raises(ValueError, match="smallest wavevector"):
        box_wavevectors(np.full(3, L), 1.0)


def test_structure_factor_of_a_lattice_and_of_one_particle():
    """A simple cubic lattice of spacing a: ρ_q = 0 on every wavevector of the box below 2π/a,
    in any periodic image; S = N on the reciprocal vectors 2π/a. One particle: S = 1."""
    n_side, a = 4, 1.5
    L = n_side * a
    grid = np.arange(n_side) * a
    lattice = np.stack(np.meshgrid(grid, grid, grid, indexing="ij"), -1).reshape(-1, 3) + 0.3
    images = lattice + L * np.random.default_rng(0).integers(-3, 4, lattice.shape)
    sf = StructureFactor(np.full(3, L), 2.0 * np.pi / a)
    sf.accumulate(images)
    S = sf.result().S
    assert np.all(S[:-1] < 1e-20)  # every shell below 2π/a
    assert sf.shell_q[-1] == pytest.approx(2.0 * np.pi / a)
    # the shell at 2π/a = 4 (2π/L) holds only n = (4, 0, 0) and its permutations, all of them
    # reciprocal vectors of the lattice
    assert S[-1] == pytest.approx(lattice.shape[0])
    one = StructureFactor(np.full(3, L), 3.0)
    one.accumulate(np.array([[0.1, 2.0, 5.9]]))
    np.testing.assert_allclose(one.result().S, 1.0)


def test_ideal_gas_has_S_one_and_kappa_one_over_rho_kT():
    """Uniform independent positions: S(q) = 1 on every shell within its block error, and the
    extrapolated κ_T = 1/(ρ k_BT) within 3σ, its error a few per cent."""
    rng = np.random.default_rng(11)
    L, N, kT = 5.0, 64, 2.5
    sf = StructureFactor(np.full(3, L), 3.0)
    sf.accumulate(rng.uniform(0.0, L, (3000, N, 3)), box=np.full(3, L))
    sq = sf.result(n_blocks=10)
    assert sq.n_blocks == 10 and sq.n_frames == 3000
    assert np.all(np.abs(sq.S - 1.0) < 4.0 * sq.S_error)
    kappa = isothermal_compressibility(sq, kT, 2.6)
    expected = 1.0 / (N / L**3 * kT)
    assert kappa.extrapolated and kappa.n_shells == 4
    assert 0.0 < kappa.kappa_T_error < 0.05 * expected
    assert abs(kappa.kappa_T - expected) < 3.0 * kappa.kappa_T_error
    assert abs(kappa.kappa_q_min - expected) < 3.0 * kappa.kappa_q_min_error


def test_a_changing_box_or_particle_number_is_refused():
    sf = StructureFactor(np.full(3, 5.0), 2.0)
    sf.accumulate(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="fixed box"):
        sf.accumulate(np.zeros((4, 3)), box=np.full(3, 5.1))
    with pytest.raises(ValueError, match="fixed N"):
        sf.accumulate(np.zeros((5, 3)))


class _Frames:
    """Engine sampler: every ``interval`` steps, the positions into a StructureFactor."""

    def __init__(self, sf: StructureFactor, interval: int) -> None:
        self.sf, self.interval = sf, interval

    def sample(self, state) -> None:
        self.sf.accumulate(state.positions, state.box)


def _run(n: int, density: float, ps: float, sf: StructureFactor | None = None):
    """Groot–Warren fluid (a = 25, γ = 4.5, k_BT = 1) of n beads at ``density``: 10 ps of
    equilibration, then ``ps`` of production; (mean conservative pressure, its error)."""
    model, dt = gw_model(), 0.02
    box = (n / density) ** (1.0 / 3.0)
    # two conservative substeps: the time-step bias of the sampled distribution stays well
    # below the errors compared here
    engine = DPDEngine(model, integrator="shardlow", dt=dt, kT=1.0, seed=4, conservative_substeps=2)
    state = engine.run(State.random(model, [n], box, 1.0, 3), round(10.0 / dt)).state
    samplers = [_Frames(sf, round(0.4 / dt))] if sf is not None else []
    thermo = engine.run(state, round(ps / dt), thermo_interval=5, samplers=samplers).thermo
    return block_average(thermo.pressure_conservative[1:])


def test_dpd_fluid_compressibility_matches_the_pressure_equation_of_state():
    """81 Groot–Warren beads at ρ = 3 (a box of 3 r_c, q_min = 2π/3 nm⁻¹): the fluctuation
    S₀ = ρ k_BT κ_T agrees within 3σ with k_BT / (∂P/∂ρ), ∂P/∂ρ from the engine's conservative
    pressure at ρ ± 0.15 (the central difference is exact for the quadratic equation of state
    P = ρ k_BT + α a ρ², α ≈ 0.101, which gives S₀ ≈ 0.062)."""
    n, rho, h = 81, 3.0, 0.15
    sf = StructureFactor(np.full(3, (n / rho) ** (1.0 / 3.0)), 4.0)
    _run(n, rho, 400.0, sf)
    kappa = isothermal_compressibility(sf.result(n_blocks=10), 1.0, 3.7)
    p_plus, p_plus_err = _run(n, rho + h, 200.0)
    p_minus, p_minus_err = _run(n, rho - h, 200.0)
    slope = (p_plus - p_minus) / (2.0 * h)
    S0 = 1.0 / slope
    S0_err = math.hypot(p_plus_err, p_minus_err) / (2.0 * h) / slope**2
    assert 12.0 < slope < 20.0  # Groot–Warren's 1 + 2 α a ρ = 16.2
    assert kappa.extrapolated and kappa.n_shells == 3
    assert 0.0 < kappa.S0_error < 0.1 * kappa.S0
    assert abs(kappa.S0 - S0) < 3.0 * math.hypot(kappa.S0_error, S0_err)
    assert kappa.kappa_T == pytest.approx(kappa.S0 / rho)  # κ_T = S₀/(ρ k_BT), k_BT = 1
    # S rises with q: the finite-box value at q_min lies above the extrapolation
    assert kappa.S_q_min > S0 + 2.0 * kappa.S_q_min_error


def test_the_verdict_row_of_the_compressibility_warns_but_never_fails(tmp_path):
    """κ_CG within the tolerance passes; far off (many σ) it warns, never fails, since no
    pressure route fits κ_T; the row is there only when the validation measured κ_T, and the
    report shows it with its values."""
    import json

    from mzdpd.validation.report import write_report
    from mzdpd.validation.verdict import headline

    base = {"pressure_md": {"value": 4.9, "error": 0.02}, "speedup": 16.5}
    assert "compressibility" not in {r.key for r in headline(base)}
    close = {
        **base,
        "compressibility_md": {"value": 0.32, "error": 0.04},
        "compressibility_cg": {"value": 0.34, "error": 0.03},
        "compressibility_rel_error": {"value": 0.0625, "error": 0.16},
        "compressibility": {"compared": "kappa_T (q -> 0)"},
    }
    row = {r.key: r for r in headline(close)}["compressibility"]
    assert row.status == "pass" and row.comment == "kappa_T (q -> 0)"
    assert math.isclose(row.noise_floor, 0.04 / 0.32)
    far = {
        **close,
        "compressibility_cg": {"value": 0.72, "error": 0.02},
        "compressibility_rel_error": {"value": 1.25, "error": 0.1},
    }
    row = {r.key: r for r in headline(far)}["compressibility"]
    assert row.status == "warn" and "never fails" in row.comment
    # a tighter tolerance of [validate.tolerances] turns the close pair into a warning
    tight = {r.key: r for r in headline(close, {"compressibility_rel_error": 0.01})}
    assert tight["compressibility"].status == "warn"

    metrics = {
        **far,
        "rdf_error": None,
        "pressure_cg": None,
        "diffusion_md": None,
        "diffusion_cg": None,
        "diffusion_rel_error": None,
        "vacf_error": None,
        "timescale_separation": None,
        "error_vs_runtime": {},
    }
    files = write_report(tmp_path, "t", metrics)
    page = files.html.read_text()
    assert "κ_T (nm³ mol kJ⁻¹)" in page and "0.720 ± 0.020" in page
    summary = json.loads(files.metrics.read_text())
    verdict = {r["key"]: r["status"] for r in summary["verdict"]}
    assert verdict["compressibility"] == "warn"
    assert summary["units"]["compressibility_md"] == "nm3 mol kJ-1"
