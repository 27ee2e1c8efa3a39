"""The oscillatory memory mode (mzdpd.model.memory_modes, docs/design.md §11.5), checked
numerically against its derivation: the exact autocorrelation bᵀ e^{At} b of the embedded 2-D
Ornstein–Uhlenbeck process is the closed-form kernel, its stationary covariance is k_BT 1, its
spectrum and Markovian limit are the formulas, and the validity condition |c| ≤ a is sharp.
Plus the model's handling of frequencies and sine amplitudes (validation, file round trip, old
files read as exponential modes)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import expm, solve_continuous_lyapunov

from mzdpd.model import ModelError
from mzdpd.model.memory_modes import (
    MemoryModes,
    PairMemoryModes,
    mode_friction,
    mode_kernel,
    mode_spectrum,
    oscillator_drift,
    read_memory,
    slot_amplitudes,
    write_memory,
)

# (τ ps, ω rad/ps, a amu ps⁻², c amu ps⁻²): the three edges of |c| ≤ a, under- and overdamped-ish
CASES = [
    (0.05, 30.0, 40.0, 40.0),
    (0.05, 30.0, 40.0, -40.0),
    (0.2, 8.0, 5.0, 0.0),
    (1.0, 0.3, 2.0, 1.3),
    (0.03, 200.0, 7.0, -2.5),
]


@pytest.mark.parametrize(("tau", "omega", "a", "c"), CASES)
def test_embedded_process_has_the_kernel_its_spectrum_and_friction(tau, omega, a, c):
    A, D = oscillator_drift(tau, omega)
    # eigenvalues −1/τ ± iω, and A Σ + Σ Aᵀ + D = 0 solved by Σ = 1 (k_BT 1): a valid OU
    # process whose stationary law is the one fresh draws use
    eig = np.sort_complex(np.linalg.eigvals(A))
    np.testing.assert_allclose(eig, [-1 / tau - 1j * omega, -1 / tau + 1j * omega], rtol=1e-12)
    np.testing.assert_allclose(solve_continuous_lyapunov(A, -D), np.eye(2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(D) >= 0.0)
    # the exact autocorrelation of the coupling b·s, bᵀ e^{At} b, is the closed form
    b = np.sqrt(slot_amplitudes(a, c))
    t = np.linspace(0.0, 8 * tau, 97)
    exact = np.array([b @ expm(A * s) @ b for s in t])
    np.testing.assert_allclose(mode_kernel(t, tau, omega, a, c), exact, rtol=0, atol=1e-10 * a)
    assert exact[0] == pytest.approx(a)
    # Markovian limit and spectrum by quadrature
    kernel = lambda s: float(mode_kernel(np.array(s), tau, omega, a, c))  # noqa: E731
    integral = quad(kernel, 0.0, 60 * tau, limit=400)[0]
    assert integral == pytest.approx(float(mode_friction(tau, omega, a, c)), rel=1e-7, abs=1e-9)
    for nu in (0.0, 0.5 * omega, omega, 3.0 * omega):
        s = 2 * quad(kernel, 0.0, 60 * tau, weight="cos", wvar=nu, limit=400)[0]
        assert s == pytest.approx(float(mode_spectrum(nu, tau, omega, a, c)), rel=1e-6, abs=1e-9)
    nu = np.geomspace(1e-3, 1e3, 400) * omega
    assert np.all(mode_spectrum(nu, tau, omega, a, c) >= -1e-12 * a)


def test_validity_condition_is_sharp():
    """|c| > a has a spectrum that goes negative (no positive-definite embedding exists), and
    the model refuses it; ω → 0 with c = 0 is the exponential mode."""
    tau, omega, a = 0.1, 20.0, 3.0
    nu = np.geomspace(1e-2, 1e4, 300)
    assert mode_spectrum(nu, tau, omega, a, 1.05 * a).min() < 0.0  # at large ν
    assert mode_spectrum(nu, tau, omega, a, -1.05 * a).min() < 0.0  # at ν = 0
    t = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(mode_kernel(t, tau, 1e-9, a, 0.0), a * np.exp(-t / tau), rtol=1e-12)
    assert float(mode_friction(tau, 0.0, a)) == pytest.approx(a * tau)
    r = np.linspace(0.0, 1.0, 5)
    with pytest.raises(ModelError, match=r"sine_amplitude_parallel.*<= amplitude_parallel"):
        PairMemoryModes("A", "A", r, np.ones((1, 5)), sine_amplitude_parallel=np.full((1, 5), 1.1))
    ok = PairMemoryModes("A", "A", r, np.ones((1, 5)), sine_amplitude_parallel=np.full((1, 5), 0.5))
    with pytest.raises(ModelError, match="exponential mode"):
        MemoryModes(np.array([0.1]), (ok,))  # no frequency: ω = 0 may not have a sine part
    with pytest.raises(ModelError, match="frequencies"):
        MemoryModes(np.array([0.1]), (ok,), np.array([-1.0]))


def oscillatory_memory() -> MemoryModes:
    r = np.linspace(0.0, 1.0, 11)
    profile = (1.0 - r) ** 2
    a_par = np.outer([40.0, 4.0], profile)
    a_perp = np.outer([20.0, 2.0], profile)
    c_par = np.outer([-20.0, 0.0], profile)
    c_perp = np.outer([10.0, 0.0], profile)
    pair = PairMemoryModes("A", "A", r, a_par, a_perp, c_par, c_perp)
    return MemoryModes(np.array([0.05, 0.5]), (pair,), np.array([25.0, 0.0]))


def test_model_file_keeps_frequencies_and_old_files_read_as_exponential(tmp_path):
    memory = oscillatory_memory()
    path = tmp_path / "m.h5"
    with h5py.File(path, "w") as f:
        write_memory(f, memory)
    with h5py.File(path, "r") as f:
        back = read_memory(f)
        assert f["memory/frequencies"].attrs["unit"] == "ps-1"
        assert f["memory/pairs/A-A/sine_amplitude_parallel"].attrs["unit"] == "amu ps-2"
    np.testing.assert_array_equal(back.frequencies, memory.frequencies)
    p, q = back.pairs[0], memory.pairs[0]
    for name in ("amplitude_parallel", "sine_amplitude_parallel", "sine_amplitude_perpendicular"):
        np.testing.assert_array_equal(getattr(p, name), getattr(q, name))
    # Markovian limit: Σ τ (a + c)/(1 + ω²τ²)
    r = np.array([0.0, 0.5])
    expected = 0.05 * (40.0 - 20.0) / (1 + (25 * 0.05) ** 2) + 0.5 * 4.0
    gamma = back.markovian_friction(back.pairs[0], r, 1.0)
    assert gamma[0] == pytest.approx(expected)
    k = back.kernel(back.pairs[0], r, np.array([0.0, 0.1]), 1.0, "perpendicular")
    assert k[0, 0] == pytest.approx(22.0)
    # a file of an exponential-only model written before frequencies existed
    with h5py.File(path, "a") as f:
        del f["memory/frequencies"]
        for side in ("parallel", "perpendicular"):
            del f[f"memory/pairs/A-A/sine_amplitude_{side}"]
    with h5py.File(path, "r") as f:
        old = read_memory(f)
    np.testing.assert_array_equal(old.frequencies, [0.0, 0.0])
    assert not old.pairs[0].oscillates
