"""Weight-form fit of an r-dependent friction (mzdpd.model.friction_fit)."""

import numpy as np
import pytest

from mzdpd.model import (
    CGModel,
    GrootWarrenForce,
    PairInteraction,
    TabulatedFriction,
    WeightFriction,
)
from mzdpd.model.friction_fit import fit_model_friction, fit_weight_form

RC = 1.3


@pytest.mark.parametrize("s", [0.0, 0.5, 1.0, 2.0, 3.7])
def test_weight_form_recovered_exactly(s):
    r = np.linspace(0.0, RC, 501)
    gamma = WeightFriction(45.0, s).friction(r[:-1], RC)
    gamma = np.append(gamma, 45.0 * (1.0 - np.nextafter(RC, 0.0) / RC) ** s)
    fit = fit_weight_form(r, gamma, RC)
    assert fit.exponent == pytest.approx(s, abs=1e-6)
    assert fit.gamma == pytest.approx(45.0, rel=1e-6)
    assert fit.rms_error < 1e-5
    assert fit.relative_error < 1e-6
    fixed = fit_weight_form(r, gamma, RC, exponent=s)
    assert fixed.gamma == pytest.approx(45.0, rel=1e-12)
    assert fixed.exponent == s


def test_non_weight_form_reports_its_error():
    # a friction peaked inside r_c (as Green-Kubo gives for soft blobs) is not a weight form
    r = np.linspace(0.0, RC, 801)
    gamma = 30.0 * np.exp(-(((r - 0.5) / 0.2) ** 2))
    fit = fit_weight_form(r, gamma, RC)
    assert 0.1 < fit.relative_error < 1.0
    resid = fit.evaluate(r, RC) - gamma
    assert fit.rms_error == pytest.approx(np.sqrt(np.mean(resid[r <= RC] ** 2)), rel=1e-9)
    rel = np.trapezoid(np.abs(resid), r) / np.trapezoid(gamma, r)
    assert fit.relative_error == pytest.approx(rel, rel=1e-9)
    # the free exponent fits at least as well as any fixed one
    for s in (0.5, 1.0, 2.0, 4.0):
        assert fit.rms_error <= fit_weight_form(r, gamma, RC, exponent=s).rms_error + 1e-12


def test_fixed_exponent_closed_form():
    r = np.linspace(0.0, RC, 301)
    gamma = 10.0 * (1.0 - r / RC) ** 3
    fit = fit_weight_form(r, gamma, RC, exponent=2.0)
    phi = (1.0 - r / RC) ** 2
    assert fit.gamma == pytest.approx(phi @ gamma / (phi @ phi), rel=1e-12)
    assert fit.relative_error > 0.05


def test_zero_friction_and_bad_input():
    r = np.linspace(0.0, RC, 11)
    fit = fit_weight_form(r, np.zeros_like(r), RC)
    assert (fit.gamma, fit.rms_error, fit.relative_error) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"negative"):
        fit_weight_form(r, -np.ones_like(r), RC)
    g = np.ones_like(r)
    g[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fit_weight_form(r, g, RC)
    with pytest.raises(ValueError, match="cutoff"):
        fit_weight_form(r, np.ones_like(r), 0.0)
    with pytest.raises(ValueError, match="same length"):
        fit_weight_form(r, np.ones(3), RC)


def test_model_friction_fit_every_pair():
    r = np.linspace(0.0, 1.0, 50)
    model = CGModel(
        ("A", "B"),
        (50.0, 80.0),
        (
            PairInteraction("A", "A", 1.0, GrootWarrenForce(100.0), WeightFriction(20.0, 2.0)),
            PairInteraction(
                "A",
                "B",
                1.2,
                GrootWarrenForce(80.0),
                WeightFriction(10.0, 1.0),
                WeightFriction(4.0, 0.5),
            ),
            PairInteraction("B", "B", 0.9, None, TabulatedFriction(r, 5.0 + 0.0 * r), None),
        ),
    )
    fits = {f.pair: f for f in fit_model_friction(model, n_points=401)}
    assert fits["A-A"].parallel.gamma == pytest.approx(20.0, rel=1e-6)
    assert fits["A-A"].perpendicular is None
    assert fits["A-B"].parallel.exponent == pytest.approx(1.0, abs=1e-6)
    assert fits["A-B"].perpendicular.exponent == pytest.approx(0.5, abs=1e-6)
    assert fits["A-B"].perpendicular.gamma == pytest.approx(4.0, rel=1e-6)
    # a constant friction to r_c is the s = 0 weight form
    assert fits["B-B"].parallel.exponent == pytest.approx(0.0, abs=1e-6)
    assert fits["B-B"].parallel.gamma == pytest.approx(5.0, rel=1e-6)


def test_model_weight_form_is_taken_as_it_is_unless_another_exponent_is_imposed():
    """A WeightFriction is its own weight form (no refit of its tabulation, zero error); an
    imposed other exponent is fitted to the engine's table of it, with a nonzero error."""
    model = CGModel(
        ("A",),
        (1.0,),
        (PairInteraction("A", "A", RC, None, WeightFriction(7.3, 1.37), WeightFriction(2.1, 2.0)),),
    )
    (fit,) = fit_model_friction(model, n_points=401)
    assert (fit.parallel.gamma, fit.parallel.exponent) == (7.3, 1.37)
    assert fit.parallel.rms_error == 0.0 and fit.parallel.relative_error == 0.0
    (same,) = fit_model_friction(model, n_points=401, exponent_perpendicular=2.0)
    assert (same.perpendicular.gamma, same.perpendicular.exponent) == (2.1, 2.0)
    (forced,) = fit_model_friction(model, n_points=401, exponent_parallel=2.0)
    r = np.linspace(0.0, RC, 401)
    table = model.tabulate(401).friction_parallel[0, :401]
    ref = fit_weight_form(r, table, RC, exponent=2.0)
    assert forced.parallel == ref
    assert forced.parallel.exponent == 2.0 and 0.05 < forced.parallel.relative_error < 0.5


def test_green_kubo_and_grid_fits_agree_on_the_same_points():
    """fit_friction (weights 1/σ²) with one σ for all points is the unweighted fit_weight_form:
    both are the one least squares of γ₀ (1 − r/r_c)^s, so they find the same γ₀ and s."""
    from mzdpd.estimators import fit_friction

    rng = np.random.default_rng(3)
    r = np.linspace(0.05, 1.2, 40)
    gamma = 12.0 * (1.0 - r / RC) ** 1.8 * (1.0 + 0.05 * rng.standard_normal(r.size))
    grid = fit_weight_form(r, gamma, RC)
    gk = fit_friction(r, gamma, np.full(r.size, 0.3), RC)
    assert gk.exponent == pytest.approx(grid.exponent, abs=1e-6)
    assert gk.gamma0 == pytest.approx(grid.gamma, rel=1e-6)
    assert grid.exponent == pytest.approx(1.8, abs=0.2)
