"""The iterative memory reconstruction (IOMK; issue 15, docs/design.md §11.6): the update's
algebra, its sign in a closed loop with the engine, and the history the model stage writes."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_memory_pipeline import CUTOFF, fit_and_radii, memory_model  # noqa: F401 (fixture)

from mzdpd.dpd import State
from mzdpd.estimators.memory_correction import (
    MemoryCorrection,
    TargetDynamics,
    iomk_factor,
    iomk_update,
    running_integral,
)
from mzdpd.model import CGModel

KT = 1.0


def scaled(model: CGModel, factor: float) -> CGModel:
    """The model with every memory amplitude multiplied by ``factor``."""
    pairs = tuple(
        dataclasses.replace(
            p,
            amplitude_parallel=factor * p.amplitude_parallel,
            amplitude_perpendicular=None
            if p.amplitude_perpendicular is None
            else factor * p.amplitude_perpendicular,
        )
        for p in model.memory.pairs
    )
    return dataclasses.replace(model, memory=dataclasses.replace(model.memory, pairs=pairs))


def test_update_multiplies_the_kernel_and_keeps_it_valid(fit_and_radii):  # noqa: F811
    fit, r = fit_and_radii
    memory = memory_model(fit, r).memory
    grid = 0.005 * np.arange(31)
    # a constant factor scales every amplitude by it (the refit is exact), and keeps the τ_k
    new = iomk_update(memory, grid, np.full(grid.size, 1.5), CUTOFF)
    assert new.origin == "reconstruction" and memory.origin == "first-principles"
    np.testing.assert_array_equal(new.relaxation_times, memory.relaxation_times)
    (p0,), (p1,) = memory.pairs, new.pairs
    np.testing.assert_allclose(p1.amplitude_parallel, 1.5 * p0.amplitude_parallel, rtol=1e-9)
    np.testing.assert_allclose(
        p1.amplitude_perpendicular, 1.5 * p0.amplitude_perpendicular, rtol=1e-9
    )
    # a factor rising in time moves weight to the slow mode; the amplitudes stay >= 0 and zero
    # at the cutoff
    rising = 1.0 + grid / grid[-1]
    p2 = iomk_update(memory, grid, rising, CUTOFF).pairs[0]
    assert np.all(p2.amplitude_parallel >= 0.0) and np.all(p2.amplitude_parallel[:, -1] == 0.0)
    inside = p0.amplitude_parallel[1] > 0
    assert np.all(
        p2.amplitude_parallel[1, inside] / p0.amplitude_parallel[1, inside]
        > p2.amplitude_parallel[0, inside] / np.maximum(p0.amplitude_parallel[0, inside], 1e-300)
    )


def test_factor_is_the_ratio_of_running_integrals():
    t = np.linspace(0.0, 2.0, 401)
    c_md = 3.0 * np.exp(-t / 0.2)
    c_cg = 3.0 * np.exp(-t / 0.3)  # decays slower: moves farther, needs more friction
    np.testing.assert_allclose(running_integral(t, c_md)[-1], 0.6 * (1 - np.exp(-10)), rtol=1e-4)
    grid = np.linspace(0.0, 0.5, 11)
    f = iomk_factor(grid, t, c_cg, t, c_md)
    assert f[0] == pytest.approx(1.0)
    expect = (0.3 * (1 - np.exp(-grid[1:] / 0.3))) / (0.2 * (1 - np.exp(-grid[1:] / 0.2)))
    np.testing.assert_allclose(f[1:], expect, rtol=1e-3)
    assert np.all(np.diff(f) > 0.0)
    assert iomk_factor(grid, t, 10 * c_cg, t, c_md).max() == 2.0  # clipped


def test_correction_moves_d_toward_the_target(fit_and_radii):  # noqa: F811
    """Closed loop: the "MD" is a CG run of the two-mode memory model; the correction starts
    from the same model with its memory cut to a third (too little friction: D too large) and
    must bring D toward the target and the memory's friction up. A wrong sign of the update
    would move both away."""
    fit, r = fit_and_radii
    truth = memory_model(fit, r)
    n, box = 60, 3.0
    start = State.random(truth, [n], box, KT, 11)
    grid = 0.005 * np.arange(61)
    probe = MemoryCorrection(
        TargetDynamics(grid, np.ones_like(grid), 1.0, 0.0, (0.6, 2.4)),
        KT,
        iterations=0,
        time_grid=grid,
        cutoff=CUTOFF,
        dt=0.01,
        production_ps=15.0,
        equilibration_ps=1.0,
        max_lag_ps=3.0,
        seed=4,
    )
    d, d_err, lag, c = probe.measure(truth, start)
    target = TargetDynamics(lag, c, d, d_err, (0.6, 2.4))
    correction = dataclasses.replace(probe) if False else probe
    correction.target = target
    correction.iterations = 2
    correction.seed = 9  # another noise than the target's
    result = correction.run(scaled(truth, 1.0 / 3.0), start)
    first = result.iterations[0]
    assert first.diffusion_rel_error > 3.0 * first.diffusion_rel_error_err > 0.0
    later = result.iterations[1:]
    assert later, "the first iteration cannot be within the noise"
    assert abs(later[-1].diffusion_rel_error) < 0.7 * abs(first.diffusion_rel_error)
    assert later[-1].friction_ratio > 1.2
    assert result.chosen > 0 and result.memory.origin == "reconstruction"
    record = json.loads(json.dumps(result.record(CUTOFF)))
    assert [row["iteration"] for row in record["iterations"]] == list(range(len(result.iterations)))
