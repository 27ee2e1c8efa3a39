"""MSD, VACF and RDF sampled inside the engine's compiled step loop (issue 16): the curves are
those of the same accumulators fed from Python, to the last bit, whatever the loop (serial,
threaded), the number of threads and the split of the steps into compiled calls."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from cg_models import gw_model

from mzdpd.analysis import (
    CorrelationSampler,
    MeanSquaredDisplacement,
    RadialDistribution,
    RDFSampler,
    VelocityAutocorrelation,
)
from mzdpd.analysis import samplers as sampler_module
from mzdpd.dpd.engine import DPDEngine, State

STEPS = 240


class _FromPython:
    """The same sampler without its compiled slots: the engine calls ``sample`` from Python
    (and ends a compiled call at each of its samples), as before issue 16."""

    def __init__(self, inner: CorrelationSampler | RDFSampler) -> None:
        self.inner, self.interval = inner, inner.interval

    def sample(self, state: State) -> None:
        self.inner.sample(state)


class _StepProbe:
    """A Python sampler at another interval: the compiled calls end at its steps."""

    def __init__(self, interval: int) -> None:
        self.interval = interval
        self.steps: list[int] = []

    def sample(self, state: State) -> None:
        self.steps.append(state.step)


def _sampler(state: State, msd: bool = True, vacf: bool = True) -> CorrelationSampler:
    # 60 lags: 16 linear, then three coarse levels (the cascade is exercised)
    kwargs = {"types": state.types, "linear_lags": 16, "block_length": 8}
    return CorrelationSampler(
        MeanSquaredDisplacement(state.n_particles, 60, 0.12, **kwargs) if msd else None,
        VelocityAutocorrelation(state.n_particles, 60, 0.12, **kwargs) if vacf else None,
        3,
    )


def _rdf_sampler() -> RDFSampler:
    return RDFSampler(RadialDistribution(1, 1.9, 38), 4)


def _assert_same_rdf(a: RDFSampler, b: RDFSampler) -> None:
    assert a.rdf.n_frames == b.rdf.n_frames == STEPS // 4
    ra, rb = a.rdf.result(), b.rdf.result()
    for field in ("g", "g_error", "coordination"):
        np.testing.assert_array_equal(getattr(ra, field), getattr(rb, field), err_msg=field)
    assert ra.g.max() > 1.0  # the histogram saw the fluid's first shell


def _run(integrator: str, state: State, sampler, **kwargs):
    scheme = {"integrator": integrator}
    if integrator == "shardlow-middle":
        scheme = {"integrator": "shardlow", "sweep_at": "middle"}
    engine = DPDEngine(gw_model(gamma_perp=1.0), **scheme, dt=0.04, kT=1.0, seed=11)
    return engine.run(state, STEPS, thermo_interval=7, samplers=sampler, **kwargs)


def _assert_same_curves(a: CorrelationSampler, b: CorrelationSampler) -> None:
    for name in ("msd", "vacf"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None)
        if x is None:
            continue
        assert x.n_frames == y.n_frames == STEPS // 3
        rx, ry = x.result(), y.result()
        for field in rx.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(rx, field), getattr(ry, field), err_msg=field)


@pytest.mark.parametrize("integrator", ["vv", "shardlow", "shardlow-middle"])
def test_compiled_sampling_equals_python_sampling(integrator):
    state = State.random(gw_model(), [96], 4.0, 1.0, 5)
    reference, reference_rdf = _sampler(state), _rdf_sampler()
    expected = _run(
        integrator, state, [_FromPython(reference), _FromPython(reference_rdf)], parallel=False
    )
    threads = numba.get_num_threads()
    cases = [(False, None, 1), (False, 1, 1), (True, 13, 1), (True, None, 2), (True, 5, 2)]
    try:
        for parallel, per_call, n_threads in cases:
            numba.set_num_threads(min(n_threads, numba.config.NUMBA_NUM_THREADS))
            compiled, rdf = _sampler(state), _rdf_sampler()
            probe = _StepProbe(17)  # ends calls off the sampling grid
            result = _run(
                integrator,
                state,
                [probe, compiled, rdf],
                parallel=parallel,
                steps_per_call=per_call,
            )
            assert probe.steps == list(range(17, STEPS + 1, 17))
            _assert_same_curves(compiled, reference)
            _assert_same_rdf(rdf, reference_rdf)
            np.testing.assert_array_equal(result.state.positions, expected.state.positions)
            np.testing.assert_array_equal(result.state.velocities, expected.state.velocities)
            np.testing.assert_array_equal(result.thermo.pressure, expected.thermo.pressure)
    finally:
        numba.set_num_threads(threads)


@pytest.mark.parametrize(("msd", "vacf"), [(True, False), (False, True)])
def test_one_correlator_alone(msd, vacf):
    state = State.random(gw_model(), [96], 4.0, 1.0, 6)
    reference, compiled = _sampler(state, msd, vacf), _sampler(state, msd, vacf)
    _run("shardlow", state, [_FromPython(reference)])
    _run("shardlow", state, [compiled])
    _assert_same_curves(compiled, reference)


def test_compiled_sampling_continues_across_runs():
    """A run continued from its end state samples on where it stopped (the absolute step
    counter), as one run of both lengths."""
    state = State.random(gw_model(), [96], 4.0, 1.0, 7)
    whole, split = _sampler(state), _sampler(state)
    engine = DPDEngine(gw_model(), integrator="shardlow", dt=0.04, kT=1.0, seed=3)
    engine.run(state, STEPS, samplers=[whole])
    half = engine.run(state, STEPS // 2 - 1, samplers=[split]).state
    engine.run(half, STEPS // 2 + 1, samplers=[split])
    _assert_same_curves(split, whole)
    # the diffusive MSD grows with the lag: the correlator saw moving particles
    msd = whole.msd.result().msd
    assert msd[0] == 0.0 and np.all(np.diff(msd) > 0.0)


def test_rdf_buffer_returns_full_frames(monkeypatch):
    """A buffer of 3 histograms makes the loop return every 3 RDF frames: nothing is lost or
    counted twice."""
    monkeypatch.setattr(sampler_module, "RDF_BUFFER_FRAMES", 3)
    state = State.random(gw_model(), [96], 4.0, 1.0, 8)
    reference, compiled = _rdf_sampler(), _rdf_sampler()
    _run("vv", state, [_FromPython(reference)])
    _run("vv", state, [compiled])
    assert compiled._frames.shape[0] == 3
    _assert_same_rdf(compiled, reference)


def test_compiled_sampling_with_pairwise_memory():
    """A model with pairwise memory (issue 15) samples inside the compiled loop as well, after
    each step's last coupling half-step: the curves, trajectory and auxiliary variables are
    those of the same run sampled from Python (which ends a compiled call at every sample)."""
    from dataclasses import replace

    from cg_models import RC

    from mzdpd.model import MemoryModes, PairMemoryModes

    r = np.linspace(0.0, RC, 21)
    a = np.outer([40.0, 4.0], (1.0 - r / RC) ** 2)
    memory = MemoryModes(np.array([0.05, 0.5]), (PairMemoryModes("A", "A", r, a, 0.5 * a),))
    engine = DPDEngine(
        replace(gw_model(), memory=memory), integrator="shardlow", dt=0.04, kT=1.0, seed=4
    )
    state = State.random(gw_model(), [96], 4.0, 1.0, 9)
    reference = _sampler(state)
    expected = engine.run(state, STEPS, samplers=[_FromPython(reference)], parallel=False)
    for per_call in (None, 13):
        compiled = _sampler(state)
        result = engine.run(
            state, STEPS, samplers=[compiled], parallel=False, steps_per_call=per_call
        )
        _assert_same_curves(compiled, reference)
        for name in ("positions", "velocities", "memory_pairs", "memory_auxiliary"):
            got, want = getattr(result.state, name), getattr(expected.state, name)
            np.testing.assert_array_equal(got, want, err_msg=name)
    assert expected.state.memory_auxiliary.shape[1] == 2
