"""Pairwise memory by auxiliary variables (mzdpd.kernels.memory, mzdpd.dpd.memory) on tiny
systems, with a brute-force O(N²) driver here (soft Groot–Warren force, velocity Verlet); the
same sub-steps inside DPDEngine are tested in tests/test_memory_in_engine.py.

Checked: the coupling sub-step is the exact flow of the linear equations; momentum; k_BT and
equipartition of ζ with pairs entering and leaving (skin 0 and a skin); the pair force
autocorrelation at frozen positions is the kernel Σ a_k e^{−t/τ_k}; stability and conservation of
the coupling at huge Δt; determinism at 1 and 2 threads; zero modes change nothing. Each also with
an oscillatory mode (two auxiliary slots, e^{−t/τ}(a cos ωt + c sin ωt/(ωτ))), and a DPDEngine
run of a model with one."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from scipy.linalg import expm

from mzdpd.dpd.memory import MemoryKernelTables, PairMemory, PairMemoryError
from mzdpd.kernels.memory import carry_over, sorted_pair_keys
from mzdpd.model.memory_modes import mode_kernel

RC = 1.0
N_POINTS = 101
A_CONS = 25.0  # Groot–Warren repulsion, kJ mol⁻¹ nm⁻¹


def kernel_tables(
    tau: tuple[float, ...] = (0.05, 0.5),
    a_par: tuple[float, ...] = (40.0, 4.0),
    a_perp: tuple[float, ...] | None = (20.0, 2.0),
    omega: tuple[float, ...] | None = None,
    c_par: tuple[float, ...] | None = None,
    c_perp: tuple[float, ...] | None = None,
) -> MemoryKernelTables:
    """a_Xk(r) = a_Xk(0) (1 − r/r_c)² (and c_Xk alike): √a and √((a ± c)/2) are linear in r, so
    the tables' interpolation is exact."""
    r = np.linspace(0.0, RC, N_POINTS)
    profile = np.concatenate([(1.0 - r / RC) ** 2, [0.0]])

    def table(values):
        if values is None:
            return None
        return np.asarray(values, dtype=float)[None, :, None] * profile[None, None, :]

    return MemoryKernelTables(
        np.asarray(tau, dtype=float),
        table(a_par),
        table(a_perp),
        np.zeros((1, 1), dtype=np.int64),
        np.array([RC]),
        frequencies=None if omega is None else np.asarray(omega, dtype=float),
        sine_amplitude_parallel=table(c_par),
        sine_amplitude_perpendicular=table(c_perp),
    )


def oscillatory_tables() -> MemoryKernelTables:
    """A damped oscillation (τ = 0.05 ps, ω = 25 rad/ps: its kernel dips below zero at 0.1 ps)
    and a slow exponential mode; three slots."""
    return kernel_tables(
        tau=(0.05, 0.5),
        a_par=(40.0, 4.0),
        a_perp=(20.0, 2.0),
        omega=(25.0, 0.0),
        c_par=(30.0, 0.0),
        c_perp=(-12.0, 0.0),
    )


TABLES = {"exponential": kernel_tables, "oscillatory": oscillatory_tables}


def minimum_image(positions: np.ndarray, box: np.ndarray) -> np.ndarray:
    d = positions[:, None, :] - positions[None, :, :]
    return d - box * np.rint(d / box)


def keys_within(d: np.ndarray, cutoff: float) -> np.ndarray:
    """Sorted keys i·N + j (i < j) of the pairs of separation vectors ``d`` closer than cutoff."""
    n = d.shape[0]
    i, j = np.nonzero(np.triu((d**2).sum(-1) < cutoff**2, 1))
    return i * n + j  # row-major order of (i, j): already sorted


def brute_keys(positions: np.ndarray, box: np.ndarray, cutoff: float) -> np.ndarray:
    return keys_within(minimum_image(positions, box), cutoff)


def soft_forces(d: np.ndarray) -> np.ndarray:
    """Groot–Warren F_i = Σ_j A (1 − r/r_c) e_ij from the separation vectors d_ij."""
    r = np.sqrt((d**2).sum(-1))
    np.fill_diagonal(r, np.inf)
    w = np.where(r < RC, A_CONS * (1.0 / r - 1.0 / RC), 0.0)
    return (w[:, :, None] * d).sum(1)


class Driver:
    """Velocity Verlet for the soft force (or none), pair list rebuilt by brute force every step
    within r_c + skin, the memory sub-steps of PairMemory.step around it."""

    def __init__(
        self,
        n: int,
        density: float,
        tables: MemoryKernelTables,
        dt: float = 0.01,
        kT: float = 1.0,
        seed: int = 7,
        skin: float = 0.0,
        conservative: bool = True,
        masses: np.ndarray | None = None,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.box = np.full(3, (n / density) ** (1.0 / 3.0))
        self.positions = rng.uniform(0.0, self.box[0], size=(n, 3))
        self.masses = np.ones(n) if masses is None else masses
        self.velocities = rng.normal(size=(n, 3)) * np.sqrt(kT / self.masses)[:, None]
        self.velocities -= (self.masses[:, None] * self.velocities).sum(0) / self.masses.sum()
        self.types = np.zeros(n, dtype=np.int64)
        self.dt = dt
        self.skin = skin
        self.conservative = conservative
        self.force = np.zeros_like(self.positions)
        keys = self._update()
        self.memory = PairMemory(tables, n, kT, dt, seed)
        self.memory.set_pairs(keys, 0)
        self.step_count = 0

    def keys(self, d: np.ndarray) -> np.ndarray:
        return keys_within(d, RC + self.skin)

    def _update(self) -> np.ndarray:
        """Conservative force into self.force; returns the pair keys within r_c + skin."""
        d = minimum_image(self.positions, self.box)
        if self.conservative:
            self.force = soft_forces(d)
        return self.keys(d)

    def advance_conservative(self, positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        inv_m = (1.0 / self.masses)[:, None]
        velocities += 0.5 * self.dt * self.force * inv_m
        positions += self.dt * velocities
        keys = self._update()
        velocities += 0.5 * self.dt * self.force * inv_m
        return keys

    def step(self):
        self.step_count += 1
        return self.memory.step(
            self.positions,
            self.velocities,
            self.masses,
            self.types,
            self.box,
            self.step_count,
            self.advance_conservative,
        )

    def kinetic_kT(self) -> float:
        n = self.masses.shape[0]
        return float((self.masses[:, None] * self.velocities**2).sum() / (3 * n - 3))


def block_error(series: np.ndarray, n_blocks: int = 20) -> np.ndarray:
    """Standard error of the mean of a time series (first axis) from block means."""
    m = series.shape[0] // n_blocks
    blocks = series[: m * n_blocks].reshape(n_blocks, m, *series.shape[1:]).mean(1)
    return blocks.std(0, ddof=1) / np.sqrt(n_blocks)


# ---- the coupling sub-step is the exact flow ------------------------------------------------


def test_coupling_is_the_exact_flow_of_the_linear_equations():
    """For one pair, v_i, v_j, ζ_k after the sweep equal exp(A h) of the lab-frame equations
    dv_i = B ζ/m_i, dv_j = −B ζ/m_j, dζ_k = −B_k (v_i − v_j), at a small and a huge h."""
    tables = kernel_tables(tau=(0.1, 1.0, 3.0), a_par=(30.0, 5.0, 1.0), a_perp=(10.0, 2.0, 7.0))
    masses = np.array([1.3, 2.1])
    box = np.full(3, 5.0)
    positions = np.array([[1.0, 1.0, 1.0], [1.3, 1.2, 0.9]])
    d = positions[0] - positions[1]
    r = np.linalg.norm(d)
    e = d / r
    P = np.outer(e, e)
    n_modes = 3
    b_par = np.sqrt(tables.amplitude_parallel[0, :, 0]) * (1.0 - r / RC)
    b_perp = np.sqrt(tables.amplitude_perpendicular[0, :, 0]) * (1.0 - r / RC)
    A = np.zeros((6 + 3 * n_modes, 6 + 3 * n_modes))
    for k in range(n_modes):
        B = b_par[k] * P + b_perp[k] * (np.eye(3) - P)
        z = slice(6 + 3 * k, 9 + 3 * k)
        A[0:3, z] = B / masses[0]
        A[3:6, z] = -B / masses[1]
        A[z, 0:3] = -B
        A[z, 3:6] = B
    for h in (0.013, 0.37, 40.0):
        memory = PairMemory(tables, 2, kT=1.0, dt=0.01, seed=5)
        memory.set_pairs(np.array([1]), 0)
        velocities = np.random.default_rng(1).normal(size=(2, 3))
        y = np.concatenate([velocities.ravel(), memory.zeta.ravel()])
        memory.couple(positions, velocities, masses, np.zeros(2, dtype=np.int64), box, h)
        expected = expm(A * h) @ y
        np.testing.assert_allclose(velocities.ravel(), expected[:6], rtol=0, atol=1e-12)
        np.testing.assert_allclose(memory.zeta.ravel(), expected[6:], rtol=0, atol=1e-12)


# ---- (a) momentum ---------------------------------------------------------------------------


@pytest.mark.parametrize("kind", TABLES)
def test_momentum_is_conserved_every_step_with_unequal_masses(kind):
    rng = np.random.default_rng(11)
    masses = rng.uniform(0.5, 3.0, size=100)
    driver = Driver(100, 3.0, TABLES[kind](), masses=masses, dt=0.02)
    p0 = (masses[:, None] * driver.velocities).sum(0)
    scale = np.abs(masses[:, None] * driver.velocities).sum()
    for _ in range(200):
        driver.step()
        drift = np.abs((masses[:, None] * driver.velocities).sum(0) - p0).max()
        assert drift < 1e-13 * scale
    assert np.isfinite(driver.velocities).all()


# ---- (b) k_BT and equipartition of ζ, pairs entering and leaving ------------------------------


@pytest.mark.parametrize(("skin", "kind"), [(0.0, "exponential"), (0.3, "exponential"),
                                            (0.0, "oscillatory")])  # fmt: skip
def test_temperature_and_equipartition_of_auxiliary_variables(skin, kind):
    """A soft fluid at density 3 with two parallel and transverse modes (Σ a τ = 2.2 + 1.1 amu/ps at
    r = 0), or an oscillatory and an exponential one, stays at k_BT = 1, and ⟨ζ_k,α²⟩ = k_BT for
    every auxiliary slot (both of an oscillatory mode), with pairs continually entering and
    leaving (fresh ζ for new pairs; kept within r_c + skin)."""
    kT = 1.0
    tables = TABLES[kind]()
    driver = Driver(125, 3.0, tables, dt=0.01, kT=kT, skin=skin)
    for _ in range(200):
        driver.step()
    n_steps = 2000
    temperature = np.empty(n_steps)
    moments = np.empty((n_steps, tables.n_slots))
    fresh = dropped = 0
    for s in range(n_steps):
        turnover = driver.step()
        fresh += turnover.fresh
        dropped += turnover.dropped
        temperature[s] = driver.kinetic_kT()
        moments[s] = driver.memory.second_moments()
    assert fresh > 500 and dropped > 500  # pairs do come and go
    for value, error in (
        (temperature.mean(), block_error(temperature)),
        *zip(moments.mean(0), block_error(moments), strict=True),
    ):
        # 4 standard errors, plus 1% for the Verlet step of the conservative force
        assert abs(value - kT) < 4.0 * error + 0.01 * kT, (value, error)


# ---- (c) the kernel comes back ----------------------------------------------------------------


@pytest.mark.parametrize("kind", TABLES)
def test_frozen_pair_force_autocorrelation_is_the_kernel(kind):
    """Positions frozen and particles so heavy that the back-coupling is negligible: the pair
    force F = Σ B_k ζ_k is the fluctuating force, ⟨F_X(t) F_X(0)⟩/k_BT = Σ_k a_Xk(r) e^{−t/τ_k};
    with an oscillatory mode (ω = 25 rad/ps) its term is e^{−t/τ}(a cos ωt + c sin ωt/(ωτ)),
    and the kernel dips below its exponential-only counterpart."""
    tau = np.array([0.05, 0.5])
    a_par = np.array([40.0, 4.0])
    a_perp = np.array([10.0, 6.0])
    omega = np.array([25.0, 0.0]) if kind == "oscillatory" else np.zeros(2)
    c_par = np.array([30.0, 0.0]) if kind == "oscillatory" else np.zeros(2)
    c_perp = np.array([-8.0, 0.0]) if kind == "oscillatory" else np.zeros(2)
    kT = 2.5
    if kind == "oscillatory":
        tables = kernel_tables(
            tuple(tau), tuple(a_par), tuple(a_perp), tuple(omega), tuple(c_par), tuple(c_perp)
        )
    else:
        tables = kernel_tables(tuple(tau), tuple(a_par), tuple(a_perp))
    driver = Driver(60, 2.2, tables, dt=0.01, kT=kT, masses=np.full(60, 1e9), conservative=False)
    frozen = driver.positions.copy()
    keys = driver.memory.keys.copy()

    def hold(positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        positions[:] = frozen
        return keys

    driver.advance_conservative = hold
    n_steps = 6000
    i, j = np.divmod(keys, 60)
    d = frozen[i] - frozen[j]
    d -= driver.box * np.rint(d / driver.box)
    r = np.sqrt((d**2).sum(-1))
    e = d / r[:, None]
    inside = r < RC
    f_par = np.empty((n_steps, inside.sum()))
    f_perp = np.empty((n_steps, inside.sum(), 3))
    for s in range(n_steps):
        driver.step()
        f = driver.memory.pair_forces(frozen, driver.types, driver.box)[inside]
        par = (f * e[inside]).sum(-1)
        f_par[s] = par
        f_perp[s] = f - par[:, None] * e[inside]

    def autocorrelation(x: np.ndarray, lags: np.ndarray) -> np.ndarray:
        """Per pair (axis 1), ⟨x(t + lag) x(t)⟩ summed over trailing axes; (len(lags), P)."""
        flat = x.reshape(x.shape[0], x.shape[1], -1)
        return np.array(
            [(flat[lag:] * flat[: flat.shape[0] - lag]).sum(-1).mean(0) for lag in lags]
        )

    lags = np.array([0, 2, 5, 8, 10, 13, 25, 50, 100])
    profile = (1.0 - r[inside] / RC) ** 2
    for force, amplitude, sine, components in (
        (f_par, a_par, c_par, 1),
        (f_perp, a_perp, c_perp, 2),
    ):
        measured = autocorrelation(force, lags) / (components * kT)
        k_modes = sum(
            mode_kernel(lags * 0.01, tau[k], omega[k], amplitude[k], sine[k]) for k in range(2)
        )
        expected = k_modes[:, None] * profile[None, :]
        diff = measured - expected  # pairs are independent: their spread is the error
        error = diff.std(1, ddof=1) / np.sqrt(diff.shape[1])
        mean = diff.mean(1)
        scale = expected.mean(1)
        assert np.all(np.abs(mean) < 4.0 * error + 0.01 * scale[0]), (mean, error, scale)
        # and the two time scales are both seen: the short mode is gone by t = 0.25 ps
        assert scale[6] < 0.5 * scale[0]
        if kind == "oscillatory" and components == 1:
            # the overshoot: at t = 0.1 ps the kernel lies far below its exponential-only
            # counterpart Σ a e^{−t/τ}, by many errors
            exponential = (amplitude * np.exp(-0.1 / tau)).sum() * profile
            assert (exponential - measured[4]).mean() > 10 * error[4]


# ---- (d) huge Δt ------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["exponential", "oscillatory"])
@pytest.mark.parametrize("h", [1e-3, 1.0, 1e4])
def test_coupling_sweep_keeps_energy_and_momentum_at_any_step(h, kind):
    """The sweep conserves Σ ½ m v² + Σ ½|ζ|² and Σ m v to round-off for any h (γΔt/m up to
    ~10⁶), and nothing grows: each pair update is a rotation (also with both slots of an
    oscillatory mode coupled)."""
    rng = np.random.default_rng(3)
    masses = rng.uniform(0.5, 3.0, size=150)
    omega = (40.0, 0.0, 2.0) if kind == "oscillatory" else None
    c = (60.0, 0.0, -0.5) if kind == "oscillatory" else None
    tables = kernel_tables(
        tau=(0.02, 0.2, 2.0), a_par=(90.0, 9.0, 0.9), a_perp=(30.0, 3.0, 0.3), omega=omega,
        c_par=c, c_perp=None if c is None else tuple(0.3 * x for x in c),
    )  # fmt: skip
    driver = Driver(150, 3.0, tables, masses=masses)
    memory = driver.memory

    def energy() -> float:
        return (
            0.5 * float((masses[:, None] * driver.velocities**2).sum()) + memory.auxiliary_energy()
        )

    e0 = energy()
    p0 = (masses[:, None] * driver.velocities).sum(0)
    for reverse in (False, True, False):
        memory.couple(
            driver.positions, driver.velocities, masses, driver.types, driver.box, h, reverse
        )
        assert abs(energy() - e0) < 1e-12 * e0
        assert np.abs((masses[:, None] * driver.velocities).sum(0) - p0).max() < 1e-12 * e0


# ---- (e) determinism -------------------------------------------------------------------------


def run_bits(n_steps: int, kind: str = "exponential") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    driver = Driver(120, 3.0, TABLES[kind](), dt=0.02, skin=0.2)
    driver.keys = lambda d: sorted_pair_keys(driver.positions, driver.box, RC + driver.skin)
    for _ in range(n_steps):
        driver.step()
    driver.memory.relax(0.1, 10**6)  # the parallel OU kernel
    return driver.velocities.copy(), driver.memory.zeta.copy(), driver.memory.keys.copy()


@pytest.mark.parametrize("kind", TABLES)
def test_bit_identical_reruns_and_thread_counts(kind):
    first = run_bits(60, kind)
    again = run_bits(60, kind)
    for a, b in zip(first, again, strict=True):
        assert np.array_equal(a, b)
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread here")
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run_bits(60, kind)
        numba.set_num_threads(2)
        two = run_bits(60, kind)
    finally:
        numba.set_num_threads(threads)
    for a, b, c in zip(first, one, two, strict=True):
        assert np.array_equal(a, b) and np.array_equal(a, c)


def test_sorted_pair_keys_match_brute_force():
    rng = np.random.default_rng(4)
    for n, box, cut in ((200, 4.1, 1.0), (90, 2.9, 1.2), (50, 3.5, 1.7)):
        positions = rng.uniform(-box, 2 * box, size=(n, 3))  # unwrapped: any image
        b = np.full(3, box)
        assert np.array_equal(sorted_pair_keys(positions, b, cut), brute_keys(positions, b, cut))


# ---- (f) zero modes --------------------------------------------------------------------------


def test_zero_modes_leave_velocities_unchanged_bit_for_bit():
    empty = MemoryKernelTables(
        np.empty(0), np.zeros((1, 0, N_POINTS + 1)), None, np.zeros((1, 1), np.int64), np.ones(1)
    )
    with_memory = Driver(100, 3.0, empty, dt=0.02)
    plain = Driver(100, 3.0, empty, dt=0.02)
    for _ in range(50):
        with_memory.step()
        plain.advance_conservative(plain.positions, plain.velocities)
    assert with_memory.memory.zeta.shape == (with_memory.memory.keys.shape[0], 0, 3)
    assert np.array_equal(with_memory.velocities, plain.velocities)
    assert np.array_equal(with_memory.positions, plain.positions)


# ---- carry-over and input checks -------------------------------------------------------------


def test_carry_over_keeps_shared_pairs_and_draws_new_ones_fresh():
    rng = np.random.default_rng(8)
    old = np.array([1, 5, 7, 12, 40], dtype=np.int64)
    new = np.array([0, 5, 12, 13, 41, 99], dtype=np.int64)
    old_zeta = rng.normal(size=(5, 2, 3))
    zeta, kept = carry_over(old, old_zeta, new, 10, np.uint64(77), 4.0)
    assert kept == 2
    assert np.array_equal(zeta[1], old_zeta[1]) and np.array_equal(zeta[2], old_zeta[3])
    # fresh draws: a pure function of the pair and the key, N(0, k_BT)
    again, _ = carry_over(np.empty(0, np.int64), np.empty((0, 2, 3)), new, 10, np.uint64(77), 4.0)
    assert np.array_equal(again[[0, 3, 4, 5]], zeta[[0, 3, 4, 5]])
    many = np.arange(1, 40001, dtype=np.int64)
    big, _ = carry_over(np.empty(0, np.int64), np.empty((0, 2, 3)), many, 10**6, np.uint64(3), 4.0)
    assert abs(big.var() - 4.0) < 0.05 and abs(big.mean()) < 0.02
    assert abs(((big / 2.0) ** 4).mean() - 3.0) < 0.1  # Gaussian, not uniform (1.8)
    memory = PairMemory(kernel_tables(), 10, 1.0, 0.01)
    with pytest.raises(PairMemoryError, match="strictly increasing"):
        memory.set_pairs(np.array([5, 3]), 0)
    with pytest.raises(PairMemoryError, match="i\\*N \\+ j"):
        memory.set_pairs(np.array([3, 100]), 0)
    with pytest.raises(PairMemoryError, match="i < j"):
        memory.set_pairs(np.array([3, 30]), 0)  # (3, 0): i > j


def test_bad_tables_are_refused_with_the_field_name():
    good = kernel_tables()
    with pytest.raises(PairMemoryError, match="amplitude_parallel"):
        MemoryKernelTables(
            good.relaxation_times,
            -good.amplitude_parallel,
            None,
            good.pair_table_index,
            good.cutoff,
        )
    with pytest.raises(PairMemoryError, match="relaxation_times"):
        MemoryKernelTables(
            np.array([0.1, 0.0]), good.amplitude_parallel, None, good.pair_table_index, good.cutoff
        )
    # the Markovian limit of the tables
    gamma = good.friction(good.amplitude_parallel)
    assert gamma[0, 0] == pytest.approx(40.0 * 0.05 + 4.0 * 0.5)
    osc = oscillatory_tables()
    assert osc.n_slots == 3 and list(osc.slot_mode) == [0, 0, 1]
    gamma = osc.friction(osc.amplitude_parallel, osc.sine_amplitude_parallel)
    assert gamma[0, 0] == pytest.approx(0.05 * 70.0 / (1 + 1.25**2) + 4.0 * 0.5)
    with pytest.raises(PairMemoryError, match="sine_amplitude_parallel"):
        kernel_tables(omega=(25.0, 0.0), c_par=(41.0, 0.0))  # |c| > a
    with pytest.raises(PairMemoryError, match="sine_amplitude_parallel"):
        kernel_tables(omega=(25.0, 0.0), c_par=(1.0, 1.0))  # c on an exponential mode
    with pytest.raises(PairMemoryError, match="frequencies"):
        kernel_tables(omega=(-1.0, 0.0))


def test_oscillatory_ou_step_is_exact():
    """The OU block of an oscillatory mode over h is M = e^{Ah} with noise L Lᵀ = k_BT(1 − MMᵀ):
    against scipy's expm and the covariance integral ∫₀ʰ e^{As} D e^{Aᵀs} ds (Van Loan)."""
    from mzdpd.model.memory_modes import oscillator_drift

    tables = oscillatory_tables()
    kT, h = 2.0, 0.013
    memory = PairMemory(tables, 10, kT, h)
    ou, partner = memory.ou_step(h)
    assert list(partner) == [1, 0, 2]
    drift, noise = oscillator_drift(0.05, 25.0)
    m = expm(drift * h)
    block = expm(np.block([[-drift, kT * noise], [np.zeros((2, 2)), drift.T]]) * h)
    q = block[2:, 2:].T @ block[:2, 2:]
    np.testing.assert_allclose([[ou[0, 0], ou[0, 1]], [ou[1, 1], ou[1, 0]]], m, atol=1e-13)
    root = np.array([[ou[0, 2], ou[0, 3]], [ou[1, 3], ou[1, 2]]])
    np.testing.assert_allclose(root @ root.T, q, rtol=1e-9, atol=1e-13)
    assert ou[2, 0] == np.exp(-h / 0.5) and ou[2, 1] == 0.0 and ou[2, 3] == 0.0


# ---- the engine with an oscillatory mode -------------------------------------------------------


def test_engine_runs_an_oscillatory_model_at_kT_with_momentum_and_thread_independent_bits():
    """DPDEngine with a model whose memory has an oscillatory mode (three slots): k_BT = 1 and
    ⟨ζ²⟩ = k_BT per slot over the run, momentum to round-off, the same bits for a serial and a
    parallel run and at 1 and 2 threads."""
    from dataclasses import replace

    from cg_models import gw_model

    from mzdpd.dpd.engine import DPDEngine, State
    from mzdpd.model import MemoryModes, PairMemoryModes

    r = np.linspace(0.0, RC, 21)
    profile = (1.0 - r / RC) ** 2
    pair = PairMemoryModes(
        "A",
        "A",
        r,
        np.outer([40.0, 4.0], profile),
        np.outer([20.0, 2.0], profile),
        np.outer([30.0, 0.0], profile),
        np.outer([-12.0, 0.0], profile),
    )
    memory = MemoryModes(np.array([0.05, 0.5]), (pair,), np.array([25.0, 0.0]))
    model = replace(gw_model(), memory=memory)
    engine = DPDEngine(model, integrator="shardlow", dt=0.02, kT=1.0, seed=4)
    state = engine.run(State.random(gw_model(), [192], 4.0, 1.0, 3), 150).state
    assert state.memory_auxiliary.shape[1] == 3
    masses = np.asarray(model.masses)[state.types]
    kT, zeta2, momentum = [], [], []

    class Probe:
        interval = 5

        def sample(self, s: State) -> None:
            v = s.velocities
            kT.append(float((masses[:, None] * v * v).sum() / (3 * s.n_particles - 3)))
            z = s.memory_auxiliary
            zeta2.append((z * z).sum(axis=(0, 2)) / (3 * z.shape[0]))
            momentum.append((masses[:, None] * v).sum(0))

    engine.run(state, 1000, samplers=[Probe()])
    kT, zeta2 = np.array(kT), np.array(zeta2)
    for value, error in (
        (kT.mean(), block_error(kT)),
        *zip(zeta2.mean(0), block_error(zeta2), strict=True),
    ):
        assert abs(value - 1.0) < 4.0 * error + 0.02, (value, error)
    scale = np.abs(masses[:, None] * state.velocities).sum()
    assert np.abs(np.array(momentum) - momentum[0]).max() < 1e-13 * scale

    def bits(parallel: bool) -> State:
        return engine.run(state, 30, parallel=parallel).state

    names = ("positions", "velocities", "memory_pairs", "memory_auxiliary")
    reference = bits(True)
    for other in (bits(True), bits(False)):
        for name in names:
            assert np.array_equal(getattr(other, name), getattr(reference, name)), name
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread here")
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = bits(True)
        numba.set_num_threads(2)
        two = bits(True)
    finally:
        numba.set_num_threads(threads)
    for name in names:
        assert np.array_equal(getattr(one, name), getattr(reference, name)), name
        assert np.array_equal(getattr(two, name), getattr(reference, name)), name
