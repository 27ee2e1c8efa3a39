"""The DPD engine with pairwise memory (issue 15 part 2): a CGModel with MemoryModes run by
DPDEngine, the auxiliary variables integrated around the engine's compiled step.

Checked: zero modes (and modes of zero amplitude) give today's Markovian trajectory bit for bit;
the pair list the engine's traversal builds is every pair within the cutoff; momentum to
round-off; k_BT and ⟨ζ²⟩ = k_BT; bit-identical reruns at 1 and 2 threads and a continued run
equal to an uninterrupted one; the model file keeps the memory with its units; bad input and a
blow-up give the engine's one-line errors."""

from __future__ import annotations

from dataclasses import replace

import numba
import numpy as np
import pytest
from cg_models import RC, gw_model

from mzdpd.dpd.engine import DPDEngine, EngineError, SimulationBlowUp, State
from mzdpd.model import CGModel, MemoryModes, ModelError, PairMemoryModes

TAU = (0.05, 0.5)
A_PAR = (40.0, 4.0)  # amu ps⁻²: Σ a τ = 4 amu/ps at r = 0
A_PERP = (20.0, 2.0)


def memory_modes(
    tau: tuple[float, ...] = TAU,
    a_par: tuple[float, ...] = A_PAR,
    a_perp: tuple[float, ...] | None = A_PERP,
) -> MemoryModes:
    """a_Xk(r) = a_Xk(0) (1 − r/r_c)² on 21 radii."""
    r = np.linspace(0.0, RC, 21)
    profile = (1.0 - r / RC) ** 2
    perp = None if a_perp is None else np.outer(a_perp, profile)
    modes = PairMemoryModes("A", "A", r, np.outer(a_par, profile).reshape(len(tau), -1), perp)
    return MemoryModes(np.asarray(tau, dtype=float), (modes,))


def with_memory(model: CGModel, memory: MemoryModes) -> CGModel:
    return replace(model, memory=memory)


def fluid(n: int = 192, box: float = 4.0, seed: int = 3) -> State:
    return State.random(gw_model(), [n], box, 1.0, seed)


def brute_keys(state: State) -> np.ndarray:
    d = state.positions[:, None, :] - state.positions[None, :, :]
    d -= state.box * np.rint(d / state.box)
    i, j = np.nonzero(np.triu((d**2).sum(-1) < RC**2, 1))
    return i * state.n_particles + j


# ---- zero modes: the Markovian engine bit for bit ---------------------------------------------


@pytest.mark.parametrize("integrator", ["shardlow", "vv"])
def test_zero_modes_equal_the_markovian_engine_bit_for_bit(integrator):
    """No modes, and two modes of zero amplitude (ζ relaxes, couples to nothing): the same
    positions, velocities and thermo as the model without memory, which runs many steps per
    compiled call (the memory path runs one)."""
    state = fluid()
    plain = DPDEngine(gw_model(), integrator=integrator, dt=0.02, kT=1.0, seed=9)
    expected = plain.run(state, 60, thermo_interval=7)
    no_modes = MemoryModes(np.empty(0), ())
    silent = memory_modes(a_par=(0.0, 0.0), a_perp=(0.0, 0.0))
    for memory in (no_modes, silent):
        engine = DPDEngine(
            with_memory(gw_model(), memory), integrator=integrator, dt=0.02, kT=1.0, seed=9
        )
        got = engine.run(state, 60, thermo_interval=7)
        assert np.array_equal(got.state.positions, expected.state.positions)
        assert np.array_equal(got.state.velocities, expected.state.velocities)
        assert np.array_equal(got.thermo.kT_kinetic, expected.thermo.kT_kinetic)
        assert np.array_equal(got.thermo.pressure, expected.thermo.pressure)
        # the pair list is every pair within the cutoff of the final positions
        assert np.array_equal(got.state.memory_pairs, brute_keys(got.state))
        assert got.state.memory_auxiliary.shape == (len(got.state.memory_pairs), memory.n_modes, 3)


# ---- momentum, k_BT and ⟨ζ²⟩ -----------------------------------------------------------------


class _Moments:
    """Every ``interval`` steps: the kinetic k_BT, ⟨ζ_k,α²⟩ per mode and the momentum."""

    def __init__(self, interval: int, masses: np.ndarray) -> None:
        self.interval = interval
        self.masses = masses
        self.kT: list[float] = []
        self.zeta2: list[np.ndarray] = []
        self.momentum: list[np.ndarray] = []

    def sample(self, state: State) -> None:
        m = self.masses[state.types]
        v = state.velocities
        self.kT.append(float((m[:, None] * v * v).sum() / (3 * state.n_particles - 3)))
        z = state.memory_auxiliary
        self.zeta2.append((z * z).sum(axis=(0, 2)) / (3 * z.shape[0]))
        self.momentum.append((m[:, None] * v).sum(0))


def block_error(series: np.ndarray, n_blocks: int = 20) -> np.ndarray:
    m = series.shape[0] // n_blocks
    blocks = series[: m * n_blocks].reshape(n_blocks, m, *series.shape[1:]).mean(1)
    return blocks.std(0, ddof=1) / np.sqrt(n_blocks)


@pytest.mark.parametrize(
    ("integrator", "gamma"), [("shardlow", 0.0), ("shardlow", 4.5), ("vv", 4.5)]
)
def test_temperature_equipartition_and_momentum(integrator, gamma):
    """The Groot–Warren fluid (density 3) with two parallel and transverse memory modes, alone
    or beside a Markovian friction: k_BT = 1 and ⟨ζ_k,α²⟩ = k_BT for each mode while pairs come
    and go; the momentum stays at its start value to round-off."""
    model = with_memory(gw_model(gamma=gamma), memory_modes())
    engine = DPDEngine(model, integrator=integrator, dt=0.02, kT=1.0, seed=4)
    state = engine.run(fluid(), 200, thermo_interval=200).state
    probe = _Moments(5, np.asarray(model.masses))
    result = engine.run(state, 3000, thermo_interval=100, samplers=[probe])
    kT = np.array(probe.kT)
    zeta2 = np.array(probe.zeta2)
    for value, error in (
        (kT.mean(), block_error(kT)),
        *zip(zeta2.mean(0), block_error(zeta2), strict=True),
    ):
        # 4 standard errors, plus 2 % for the time step (Δt = 0.02 ps)
        assert abs(value - 1.0) < 4.0 * error + 0.02, (value, error)
    p0 = result.thermo.momentum[0]
    scale = np.abs(np.asarray(model.masses)[state.types][:, None] * state.velocities).sum()
    assert np.abs(np.array(probe.momentum) - p0).max() < 1e-13 * scale
    assert np.abs(result.thermo.momentum - p0).max() < 1e-13 * scale


def test_memory_is_felt():
    """Strong memory slows the fluid: the mean squared displacement over 0.5 ps is smaller than
    with the silent modes (a sanity check that the coupling acts in the engine)."""

    def msd(memory: MemoryModes) -> float:
        engine = DPDEngine(
            with_memory(gw_model(gamma=0.0), memory), integrator="shardlow", dt=0.02, kT=1.0, seed=2
        )
        state = engine.run(fluid(), 50).state
        end = engine.run(state, 25).state
        return float(((end.positions - state.positions) ** 2).sum(1).mean())

    strong = memory_modes(a_par=(400.0, 40.0), a_perp=(400.0, 40.0))
    silent = memory_modes(a_par=(0.0, 0.0), a_perp=(0.0, 0.0))
    assert msd(strong) < 0.7 * msd(silent)


# ---- determinism -----------------------------------------------------------------------------


def _run(parallel: bool, steps: int = 40, state: State | None = None) -> State:
    engine = DPDEngine(
        with_memory(gw_model(), memory_modes()), integrator="shardlow", dt=0.02, kT=1.0, seed=6
    )
    return engine.run(fluid() if state is None else state, steps, parallel=parallel).state


def test_bit_identical_reruns_thread_counts_and_continued_runs():
    reference = _run(True)
    outputs = ("positions", "velocities", "memory_pairs", "memory_auxiliary")
    for other in (_run(True), _run(False)):
        for name in outputs:
            assert np.array_equal(getattr(other, name), getattr(reference, name)), name
    # a continued run carries ζ in the state: the same as an uninterrupted one
    halves = _run(True, 15, _run(True, 25))
    for name in outputs:
        assert np.array_equal(getattr(halves, name), getattr(reference, name)), name
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread here")
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = _run(True)
        numba.set_num_threads(2)
        two = _run(True)
    finally:
        numba.set_num_threads(threads)
    for name in outputs:
        assert np.array_equal(getattr(one, name), getattr(reference, name)), name
        assert np.array_equal(getattr(two, name), getattr(reference, name)), name


# ---- the model file --------------------------------------------------------------------------


def test_model_file_keeps_the_memory_with_units(tmp_path):
    import h5py

    model = with_memory(gw_model(), memory_modes())
    path = model.save(tmp_path / "model.h5")
    with h5py.File(path, "r") as f:
        g = f["cgmodel/memory"]
        assert g["relaxation_times"].attrs["unit"] == "ps"
        assert g["pairs/A-A/amplitude_parallel"].attrs["unit"] == "amu ps-2"
        assert g["pairs/A-A/r"].attrs["unit"] == "nm"
    loaded = CGModel.load(path)
    assert np.array_equal(loaded.memory.relaxation_times, TAU)
    pair = loaded.memory.for_pair("A", "A")
    assert np.array_equal(pair.amplitude_parallel, model.memory.pairs[0].amplitude_parallel)
    assert np.array_equal(
        pair.amplitude_perpendicular, model.memory.pairs[0].amplitude_perpendicular
    )
    # a file without the memory group (as written before memory existed) has no memory
    old = gw_model().save(tmp_path / "old.h5")
    assert CGModel.load(old).memory is None
    # a damaged memory group is the loader's one-line file error
    with h5py.File(path, "a") as f:
        del f["cgmodel/memory/relaxation_times"]
        f["cgmodel/memory"].create_dataset("relaxation_times", data=[0.05])
    with pytest.raises(Exception, match="malformed CG model") as info:
        CGModel.load(path)
    assert "\n" not in str(info.value)


# ---- bad input and blow-ups ------------------------------------------------------------------


def test_bad_input_and_blow_up_give_one_line_errors():
    memory = memory_modes()
    with pytest.raises(EngineError, match=r"'nve'.*memory"):
        DPDEngine(
            with_memory(gw_model(gamma=0.0), memory), integrator="nve", dt=0.01, kT=1.0, seed=1
        )
    with pytest.raises(ModelError, match="bead type 'B'"):
        modes = replace(memory.pairs[0], type_b="B")
        with_memory(gw_model(), MemoryModes(memory.relaxation_times, (modes,)))
    with pytest.raises(ModelError, match=r"amplitude_parallel.*>= 0"):
        PairMemoryModes("A", "A", [0.0, 1.0], [[1.0, -1.0], [0.0, 0.0]])
    with pytest.raises(ModelError, match="2 amplitude profiles for 3 relaxation times"):
        MemoryModes(np.array([0.1, 0.2, 0.3]), memory.pairs)
    with pytest.raises(ModelError, match="relaxation_times"):
        MemoryModes(np.array([0.1, -0.2]), memory.pairs)
    # a state carrying ζ of another number of modes
    engine = DPDEngine(with_memory(gw_model(), memory), dt=0.02, kT=1.0, seed=1)
    state = fluid(81, 3.0)
    state.memory_pairs = brute_keys(state)
    state.memory_auxiliary = np.zeros((len(state.memory_pairs), 3, 3))
    with pytest.raises(EngineError, match="memory_pairs/memory_auxiliary") as info:
        engine.run(state, 1)
    assert "\n" not in str(info.value)
    # a time step far too long blows up with the engine's one-line diagnosis
    engine = DPDEngine(with_memory(gw_model(), memory), dt=2.0, kT=1.0, seed=1)
    with pytest.raises(SimulationBlowUp) as info:
        engine.run(fluid(81, 3.0), 50)
    assert "\n" not in str(info.value) and "step" in str(info.value)
