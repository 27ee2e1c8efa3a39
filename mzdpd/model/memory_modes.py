"""Pairwise memory of a CG model: the memory kernel as a sum of decaying modes (issue 15).

Per unordered pair of bead types, the Mori–Zwanzig memory kernel of the pair friction is

    K_X(r, t) = Σ_k K_Xk(r, t)        (X = ∥, ⊥; amu ps⁻² = kJ mol⁻¹ nm⁻²)

with decay times τ_k (ps) and angular frequencies ω_k ≥ 0 (rad/ps) shared by every pair and both
directions, and per mode

    exponential mode (ω_k = 0):  K_Xk = a_Xk(r) e^{−t/τ_k}
    oscillatory mode (ω_k > 0):  K_Xk = e^{−t/τ_k} [a_Xk(r) cos ω_k t + c_Xk(r) sin ω_k t/(ω_k τ_k)]

amplitudes a_Xk(r) ≥ 0 (= K_Xk(r, 0)) and sine amplitudes |c_Xk(r)| ≤ a_Xk(r), given on radii r
(nm), linear in between, zero at and beyond the pair cutoff. The Markovian limit is

    γ_X(r) = ∫₀^∞ K_X dt = Σ_k τ_k (a_Xk + c_Xk) / (1 + ω_k² τ_k²)      (amu ps⁻¹).

**Embedding of an oscillatory mode** (the derivation behind the engine, docs/design.md §11.5).
Take, per spatial component of the pair frame, a 2-D auxiliary vector s = (y, z) (√(kJ/mol)
each) with the drift of a damped oscillator written in variables of equal variance,

    ds = A s dt + √(4 k_BT/τ) (0, dW),     A = [[0, Ω], [−Ω, −2/τ]],    Ω = √(ω² + 1/τ²),

and let the pair feel the force b·s, b = (b_y, b_z), while s feels −b v_ij dt. A has the
eigenvalues −1/τ ± iω. The Lyapunov equation A Σ + Σ Aᵀ + D = 0 with D = diag(0, 4k_BT/τ)
has the solution Σ = k_BT 1: the stationary law is N(0, k_BT 1), the same for every mode and
every r, which is what makes fresh draws and the energy argument of the exponential modes carry
over (½|s|² is an energy; the coupling conserves kinetic + ½|s|², the antisymmetric part ΩJ of
A conserves |s|², and the symmetric part −diag(0, 2/τ) with D is an OU process that leaves
N(0, k_BT 1) invariant: a valid OU process obeying fluctuation–dissipation exactly when
A + Aᵀ ≼ 0, here diag(0, −4/τ)). Eliminating s as for the exponential modes gives the kernel
K(t) = bᵀ e^{At} b and noise of covariance k_BT K. With λ = 1/τ, (A + λ1)² = −ω² 1, so

    e^{At} = e^{−λt} [cos ωt 1 + (sin ωt/ω)(A + λ1)],   A + λ1 = [[λ, Ω], [−Ω, −λ]]

and bᵀ e^{At} b = e^{−λt} [(b_y² + b_z²) cos ωt + (b_y² − b_z²)(λ/ω) sin ωt] (the off-diagonal
terms cancel): the oscillatory mode above with a = b_y² + b_z², c = b_y² − b_z², i.e.

    b_y = √((a + c)/2),   b_z = √((a − c)/2).

**Which kernels are valid.** Every kernel of an embedding with stationary covariance k_BT 1 and
D ≽ 0 has a non-negative spectrum, S(ν) = 2∫₀^∞ K cos νt dt = bᵀ(iν − A)⁻¹ D (iν − A)⁻ᴴ b/k_BT
≥ 0. For the two-pole kernel above, with D_± = λ² + (ν ± ω)²,

    S(ν) = 2λ [(a + c)(λ² + ω²) + (a − c) ν²] / (D₊ D₋),

which is ≥ 0 for every ν exactly when |c| ≤ a, the condition under which b is real: the
embedding covers every valid kernel with these poles. c = a is the damped oscillator's position
autocorrelation e^{−t/τ}(cos ωt + sin ωt/(ωτ)) (flat at t = 0), c = −a its velocity
autocorrelation (zero integral at ω = 0), c = 0 the damped cosine. A kernel overshooting below
zero after its fast decay (the star melt's) needs ω > 0; positive exponentials cannot give it.
An exponential mode is the 1-D case A = −1/τ, D = 2k_BT/τ, b = √a.

The engine integrates both with auxiliary variables per pair and mode (:mod:`mzdpd.dpd.memory`;
an oscillatory mode uses two of them). A :class:`MemoryModes` is an optional part of a
:class:`~mzdpd.model.cgmodel.CGModel`; pairs it does not list have no memory.

Saved in the model file as the group ``/cgmodel/memory`` (attribute ``origin``,
``relaxation_times`` in ps, ``frequencies`` in ps-1 (rad/ps; absent in files written before
oscillatory modes: all 0), one subgroup per pair with ``r`` in nm and
``amplitude_parallel``/``amplitude_perpendicular`` and, when a mode oscillates,
``sine_amplitude_parallel``/``sine_amplitude_perpendicular`` in amu ps-2); a file without
the group is a model without memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from mzdpd.errors import ModelError


def mode_kernel(
    t: np.ndarray,
    relaxation_time: float,
    frequency: float,
    amplitude: np.ndarray,
    sine_amplitude: np.ndarray | float = 0.0,
) -> np.ndarray:
    """K(t) of one mode (amu ps⁻²), shape t.shape + amplitude.shape: a e^{−t/τ} for ω = 0,
    e^{−t/τ} [a cos ωt + c sin(ωt)/(ωτ)] for ω > 0 (t in ps, τ ps, ω rad/ps)."""
    t = np.asarray(t, dtype=np.float64)[(...,) + (None,) * np.ndim(amplitude)]
    decay = np.exp(-t / relaxation_time)
    if frequency == 0.0:
        return decay * np.asarray(amplitude, dtype=np.float64)
    wt = frequency * t
    return decay * (
        amplitude * np.cos(wt) + sine_amplitude * np.sin(wt) / (frequency * relaxation_time)
    )


def mode_friction(
    relaxation_time: float,
    frequency: float,
    amplitude: np.ndarray,
    sine_amplitude: np.ndarray | float = 0.0,
) -> np.ndarray:
    """The Markovian limit ∫₀^∞ K dt of one mode, τ (a + c)/(1 + ω²τ²) (amu ps⁻¹)."""
    tau, w = relaxation_time, frequency
    return tau * (np.asarray(amplitude) + sine_amplitude) / (1.0 + (w * tau) ** 2)


def mode_spectrum(
    nu: np.ndarray,
    relaxation_time: float,
    frequency: float,
    amplitude: float,
    sine_amplitude: float = 0.0,
) -> np.ndarray:
    """S(ν) = 2∫₀^∞ K cos νt dt of one mode (amu ps⁻¹, ν in rad/ps):
    2λ[(a + c)(λ² + ω²) + (a − c)ν²]/(D₊D₋), D_± = λ² + (ν ± ω)², λ = 1/τ; non-negative for
    every ν exactly when |c| ≤ a."""
    nu = np.asarray(nu, dtype=np.float64)
    lam, w = 1.0 / relaxation_time, frequency
    a, c = amplitude, sine_amplitude
    dp, dm = lam**2 + (nu + w) ** 2, lam**2 + (nu - w) ** 2
    return 2.0 * lam * ((a + c) * (lam**2 + w**2) + (a - c) * nu**2) / (dp * dm)


def oscillator_drift(relaxation_time: float, frequency: float) -> tuple[np.ndarray, np.ndarray]:
    """The drift A (ps⁻¹) and the noise D/k_BT (ps⁻¹) of an oscillatory mode's auxiliary pair
    s = (y, z): A = [[0, Ω], [−Ω, −2/τ]], Ω = √(ω² + 1/τ²), D/k_BT = diag(0, 4/τ), so that
    A + Aᵀ + D/k_BT = 0 (stationary covariance k_BT 1) and the eigenvalues are −1/τ ± iω."""
    lam = 1.0 / relaxation_time
    big = math.sqrt(frequency**2 + lam**2)
    return np.array([[0.0, big], [-big, -2.0 * lam]]), np.diag([0.0, 4.0 * lam])


def slot_amplitudes(
    amplitude: np.ndarray, sine_amplitude: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The squared couplings (b_y², b_z²) = ((a + c)/2, (a − c)/2) of an oscillatory mode's two
    auxiliary variables (amu ps⁻², ≥ 0 when |c| ≤ a; round-off below 0 is clipped)."""
    a = np.asarray(amplitude, dtype=np.float64)
    c = np.asarray(sine_amplitude, dtype=np.float64)
    return np.maximum(0.5 * (a + c), 0.0), np.maximum(0.5 * (a - c), 0.0)


@dataclass(frozen=True, eq=False)
class PairMemoryModes:
    """a∥k(r) and a⊥k(r) (amu ps⁻², shape (K, n)) of the pair ``type_a``–``type_b`` on the
    increasing radii ``r`` (n,) nm; ``amplitude_perpendicular`` ``None`` for no transverse
    memory. The sine amplitudes c∥k(r), c⊥k(r) of oscillatory modes (same shapes,
    |c| ≤ a) are ``sine_amplitude_parallel``/``_perpendicular``; ``None`` is all zero (the
    only value an exponential mode may have)."""

    type_a: str
    type_b: str
    r: np.ndarray
    amplitude_parallel: np.ndarray
    amplitude_perpendicular: np.ndarray | None = None
    sine_amplitude_parallel: np.ndarray | None = None
    sine_amplitude_perpendicular: np.ndarray | None = None

    def __post_init__(self) -> None:
        r = np.asarray(self.r, dtype=np.float64)
        par = np.atleast_2d(np.asarray(self.amplitude_parallel, dtype=np.float64))
        if r.ndim != 1 or r.size < 2 or r[0] < 0.0 or np.any(np.diff(r) <= 0.0):
            raise ModelError(
                f"memory of pair {self.name}: r must be 1-D, >= 2 points, start at >= 0 nm and "
                "increase strictly"
            )
        amplitudes = {"amplitude_parallel": par}
        if self.amplitude_perpendicular is not None:
            amplitudes["amplitude_perpendicular"] = np.atleast_2d(
                np.asarray(self.amplitude_perpendicular, dtype=np.float64)
            )
        for name, a in amplitudes.items():
            if a.ndim != 2 or a.shape[1] != r.size or a.shape[0] != par.shape[0]:
                raise ModelError(
                    f"memory of pair {self.name}: {name} has shape {a.shape}, need "
                    f"(n_modes = {par.shape[0]}, len(r) = {r.size})"
                )
            if not (np.all(np.isfinite(a)) and np.all(a >= 0.0)):
                raise ModelError(
                    f"memory of pair {self.name}: every {name} a_k(r) must be finite and >= 0 "
                    "amu/ps² (a negative mode would heat the system)"
                )
        object.__setattr__(self, "r", r)
        object.__setattr__(self, "amplitude_parallel", par)
        if self.amplitude_perpendicular is not None:
            perp = amplitudes["amplitude_perpendicular"]
            object.__setattr__(self, "amplitude_perpendicular", perp)
        for component in ("parallel", "perpendicular"):
            name = f"sine_amplitude_{component}"
            value = getattr(self, name)
            if value is None:
                continue
            c = np.atleast_2d(np.asarray(value, dtype=np.float64))
            a = amplitudes.get(f"amplitude_{component}")
            if a is None:
                raise ModelError(
                    f"memory of pair {self.name}: {name} without amplitude_{component}"
                )
            if c.shape != a.shape or not np.all(np.isfinite(c)):
                raise ModelError(
                    f"memory of pair {self.name}: {name} must be finite with the shape "
                    f"{a.shape} of amplitude_{component}, got {c.shape}"
                )
            if np.any(np.abs(c) > a * (1.0 + 1e-12)):
                raise ModelError(
                    f"memory of pair {self.name}: every |{name}| c_k(r) must be <= "
                    f"amplitude_{component} a_k(r) (|c| > a has a negative spectrum: it "
                    "would heat the system)"
                )
            object.__setattr__(self, name, np.clip(c, -a, a))

    @property
    def name(self) -> str:
        return f"{self.type_a}-{self.type_b}"

    @property
    def key(self) -> frozenset[str]:
        return frozenset((self.type_a, self.type_b))

    @property
    def n_modes(self) -> int:
        return int(self.amplitude_parallel.shape[0])

    @property
    def oscillates(self) -> bool:
        """Whether any sine amplitude is given."""
        return self.sine_amplitude_parallel is not None or (
            self.sine_amplitude_perpendicular is not None
        )

    def amplitude(
        self, r: np.ndarray, cutoff: float, component: str = "parallel", sine: bool = False
    ) -> np.ndarray:
        """a_Xk(r) (K, len(r)) amu ps⁻², or with ``sine`` c_Xk(r), linear between the given
        radii (the first value held below r[0], the last beyond r[-1]), zero at and beyond
        ``cutoff``."""
        prefix = "sine_amplitude_" if sine else "amplitude_"
        table = getattr(self, prefix + ("parallel" if component == "parallel" else "perpendicular"))
        r = np.asarray(r, dtype=np.float64)
        if table is None:
            return np.zeros((self.n_modes, r.size))
        inside = r < cutoff
        return np.array([np.where(inside, np.interp(r, self.r, a), 0.0) for a in table])


#: where a model's memory amplitudes come from (``MemoryModes.origin``)
MEMORY_ORIGINS = ("first-principles", "reconstruction")


@dataclass(frozen=True, eq=False)
class MemoryModes:
    """The memory of a model: decay times ``relaxation_times`` τ_k (K,) ps and angular
    frequencies ``frequencies`` ω_k (K,) rad/ps (``None``: all 0, every mode exponential),
    shared, and the amplitude profiles of the pairs that have memory. ``origin`` says where the
    amplitudes come from: ``"first-principles"`` (the MD's pair force correlations) or
    ``"reconstruction"`` (corrected from the CG dynamics against the MD's VACF,
    :mod:`mzdpd.estimators.memory_correction`: a fit to the MD's dynamics)."""

    relaxation_times: np.ndarray
    pairs: tuple[PairMemoryModes, ...]
    frequencies: np.ndarray | None = None
    origin: str = "first-principles"

    def __post_init__(self) -> None:
        if self.origin not in MEMORY_ORIGINS:
            raise ModelError(f"memory origin {self.origin!r}: must be one of {MEMORY_ORIGINS}")
        tau = np.atleast_1d(np.asarray(self.relaxation_times, dtype=np.float64))
        if tau.ndim != 1 or not np.all(np.isfinite(tau)) or np.any(tau <= 0.0):
            raise ModelError(
                f"memory relaxation_times {tau}: need a 1-D list of finite decay times > 0 ps"
            )
        omega = (
            np.zeros_like(tau)
            if self.frequencies is None
            else np.atleast_1d(np.asarray(self.frequencies, dtype=np.float64))
        )
        if omega.shape != tau.shape or not np.all(np.isfinite(omega)) or np.any(omega < 0.0):
            raise ModelError(
                f"memory frequencies {omega}: need one finite angular frequency >= 0 rad/ps per "
                f"relaxation time ({tau.size}); 0 is an exponential mode"
            )
        object.__setattr__(self, "relaxation_times", tau)
        object.__setattr__(self, "frequencies", omega)
        object.__setattr__(self, "pairs", tuple(self.pairs))
        seen: set[frozenset[str]] = set()
        for p in self.pairs:
            if p.n_modes != tau.size:
                raise ModelError(
                    f"memory of pair {p.name}: {p.n_modes} amplitude profiles for {tau.size} "
                    "relaxation times: give one per mode"
                )
            if p.key in seen:
                raise ModelError(f"memory of pair {p.name} is given twice")
            seen.add(p.key)
            for name in ("sine_amplitude_parallel", "sine_amplitude_perpendicular"):
                c = getattr(p, name)
                if c is not None and np.any(c[omega == 0.0] != 0.0):
                    raise ModelError(
                        f"memory of pair {p.name}: {name} is nonzero for an exponential mode "
                        "(frequency 0): give the mode a frequency > 0 or a zero sine amplitude"
                    )

    @property
    def n_modes(self) -> int:
        return int(self.relaxation_times.size)

    @property
    def has_perpendicular(self) -> bool:
        return any(p.amplitude_perpendicular is not None for p in self.pairs)

    @property
    def oscillatory(self) -> np.ndarray:
        """Per mode, whether it oscillates (ω_k > 0; it then takes two auxiliary variables)."""
        return self.frequencies > 0.0

    def for_pair(self, a: str, b: str) -> PairMemoryModes | None:
        key = frozenset((a, b))
        for p in self.pairs:
            if p.key == key:
                return p
        return None

    def markovian_friction(
        self, pair: PairMemoryModes, r: np.ndarray, cutoff: float, component: str = "parallel"
    ) -> np.ndarray:
        """γ_X(r) = Σ_k τ_k (a_Xk + c_Xk)/(1 + ω_k²τ_k²) (amu/ps), the friction of the
        memoryless limit (∥ by default)."""
        a = pair.amplitude(r, cutoff, component)
        c = pair.amplitude(r, cutoff, component, sine=True)
        tau, omega = self.relaxation_times, self.frequencies
        return (tau / (1.0 + (omega * tau) ** 2)) @ (a + c)

    def kernel(
        self,
        pair: PairMemoryModes,
        r: np.ndarray,
        t: np.ndarray,
        cutoff: float,
        component: str = "parallel",
    ) -> np.ndarray:
        """K_X(r, t) = Σ_k K_Xk (len(t), len(r)) amu ps⁻² (t in ps)."""
        a = pair.amplitude(r, cutoff, component)
        c = pair.amplitude(r, cutoff, component, sine=True)
        out = np.zeros((np.size(t), np.size(r)))
        for k in range(self.n_modes):
            tau, omega = self.relaxation_times[k], self.frequencies[k]
            out += mode_kernel(np.ravel(t), tau, omega, a[k], c[k])
        return out


@dataclass(frozen=True, eq=False)
class MemoryTables:
    """The memory amplitudes on the grid of :class:`~mzdpd.model.cgmodel.ModelTables`:
    ``amplitude_parallel`` and ``amplitude_perpendicular`` (None: no pair has it) of shape
    (n_pairs, K, n + 1) in amu ps⁻², rows as the model tables' ``pair_table_index``;
    ``frequencies`` ω_k (K,) rad/ps and the sine amplitudes of the same shapes (None: zero)."""

    relaxation_times: np.ndarray
    amplitude_parallel: np.ndarray
    amplitude_perpendicular: np.ndarray | None
    frequencies: np.ndarray | None = None
    sine_amplitude_parallel: np.ndarray | None = None
    sine_amplitude_perpendicular: np.ndarray | None = None


def tabulate_memory(
    memory: MemoryModes, pairs: tuple[Any, ...], cutoffs: np.ndarray, n_points: int
) -> MemoryTables:
    """The amplitudes of ``memory`` per row of the model's pair interactions ``pairs`` (each
    with ``type_a``, ``type_b``), on r_n = n Δr, Δr = r_c/(n_points − 1), one padding column (a
    copy of the value just below r_c, as the model tables)."""
    k = memory.n_modes
    par = np.zeros((len(pairs), k, n_points + 1))
    perp = np.zeros_like(par) if memory.has_perpendicular else None
    oscillates = any(p.oscillates for p in memory.pairs)
    sine_par = np.zeros_like(par) if oscillates else None
    sine_perp = np.zeros_like(par) if oscillates and perp is not None else None
    for row, p in enumerate(pairs):
        modes = memory.for_pair(p.type_a, p.type_b)
        if modes is None:
            continue
        rc = float(cutoffs[row])
        r = np.linspace(0.0, rc, n_points)
        r[-1] = np.nextafter(rc, 0.0)
        for table, component, sine in (
            (par, "parallel", False),
            (perp, "perpendicular", False),
            (sine_par, "parallel", True),
            (sine_perp, "perpendicular", True),
        ):
            if table is not None:
                a = modes.amplitude(r, rc, component, sine)
                table[row, :, :n_points] = a
                table[row, :, n_points] = a[:, -1]
    return MemoryTables(
        memory.relaxation_times.copy(), par, perp, memory.frequencies.copy(), sine_par, sine_perp
    )


def write_memory(root: h5py.Group, memory: MemoryModes | None) -> None:
    """The group ``memory`` of a model file (nothing for a model without memory)."""
    if memory is None:
        return
    g = root.create_group("memory")
    g.attrs["origin"] = memory.origin
    g.create_dataset("relaxation_times", data=memory.relaxation_times).attrs["unit"] = "ps"
    g.create_dataset("frequencies", data=memory.frequencies).attrs["unit"] = "ps-1"
    pairs = g.create_group("pairs")
    for p in memory.pairs:
        pg = pairs.create_group(p.name)
        pg.attrs["type_a"] = p.type_a
        pg.attrs["type_b"] = p.type_b
        pg.create_dataset("r", data=p.r).attrs["unit"] = "nm"
        d = pg.create_dataset("amplitude_parallel", data=p.amplitude_parallel)
        d.attrs["unit"] = "amu ps-2"
        for name in (
            "amplitude_perpendicular",
            "sine_amplitude_parallel",
            "sine_amplitude_perpendicular",
        ):
            if getattr(p, name) is not None:
                pg.create_dataset(name, data=getattr(p, name)).attrs["unit"] = "amu ps-2"


def read_memory(root: h5py.Group) -> MemoryModes | None:
    """The memory of a model file, or None (files written before memory existed have none).
    Raises KeyError/ValueError on a malformed group (the loader turns them into its one-line
    file error)."""
    if "memory" not in root:
        return None
    g = root["memory"]
    units = {"relaxation_times": "ps", "frequencies": "ps-1", "r": "nm"}
    for name in (
        "amplitude_parallel",
        "amplitude_perpendicular",
        "sine_amplitude_parallel",
        "sine_amplitude_perpendicular",
    ):
        units[name] = "amu ps-2"

    def read(group: h5py.Group, name: str) -> np.ndarray:
        d = group[name]
        unit = d.attrs.get("unit")
        if unit is not None and unit != units[name]:
            raise ValueError(f"memory {name} has unit {unit!r}, expected {units[name]!r}")
        return d[()]

    pairs = []
    for name in g["pairs"]:
        pg = g["pairs"][name]
        optional = {
            name: read(pg, name) if name in pg else None
            for name in (
                "amplitude_perpendicular",
                "sine_amplitude_parallel",
                "sine_amplitude_perpendicular",
            )
        }
        pairs.append(
            PairMemoryModes(
                type_a=str(pg.attrs["type_a"]),
                type_b=str(pg.attrs["type_b"]),
                r=read(pg, "r"),
                amplitude_parallel=read(pg, "amplitude_parallel"),
                **optional,
            )
        )
    # files written before oscillatory modes have no frequencies: every mode exponential
    frequencies = read(g, "frequencies") if "frequencies" in g else None
    # files written before the origin was recorded hold first-principles memory
    origin = str(g.attrs.get("origin", "first-principles"))
    return MemoryModes(read(g, "relaxation_times"), tuple(pairs), frequencies, origin)


def check_memory_types(memory: MemoryModes, bead_types: tuple[str, ...]) -> None:
    """Every pair with memory names bead types of the model."""
    for p in memory.pairs:
        for t in (p.type_a, p.type_b):
            if t not in bead_types:
                raise ModelError(
                    f"memory of pair {p.name}: bead type {t!r} is not defined (types: {bead_types})"
                )


__all__ = [
    "MEMORY_ORIGINS",
    "MemoryModes",
    "MemoryTables",
    "PairMemoryModes",
    "check_memory_types",
    "mode_friction",
    "mode_kernel",
    "mode_spectrum",
    "oscillator_drift",
    "read_memory",
    "slot_amplitudes",
    "tabulate_memory",
    "write_memory",
]
