"""The one H5MD -> State builder (mzdpd.dpd.initial_state): species matched to the model's bead
types by name, bonds from the file's connectivity, wrapping, fill-ins for what a file lacks,
one-line refusals; and the random start."""

from __future__ import annotations

import numpy as np
import pytest

from mzdpd.dpd.initial_state import (
    InitialStateError,
    random_start,
    read_frame,
    split_counts,
    state_from_h5md,
)
from mzdpd.io.h5md import H5MDWriter
from mzdpd.model import BondType, CGModel, GrootWarrenForce, PairInteraction

BOX = np.array([3.0, 3.2, 2.8])


def model(types=("A", "B"), bonds=()):
    pairs = tuple(
        PairInteraction(a, b, 1.0, GrootWarrenForce(25.0))
        for i, a in enumerate(types)
        for b in types[i:]
    )
    return CGModel(types, (1.0, 3.0)[: len(types)], pairs, bonds)


def write(path, positions, velocities=None, names=("B", "A"), species=None, **kw):
    n = positions.shape[0]
    store = ("position", "velocity") if velocities is not None else ("position",)
    with H5MDWriter(
        path,
        n_particles=n,
        box=BOX,
        species=np.arange(n) % 2 if species is None else species,
        species_names=list(names),
        store=store,
        **kw,
    ) as w:
        w.append(0, 0.0, positions + 0.5, velocities)
        w.append(10, 0.1, positions, velocities)
    return path


def test_species_by_name_bonds_and_wrap(tmp_path):
    rng = np.random.default_rng(3)
    x = rng.random((6, 3)) * BOX * 3.0 - BOX  # several images
    v = rng.normal(size=(6, 3))
    bonds = np.array([[0, 1], [2, 3]])
    m = model(bonds=(BondType("AB", "harmonic", k=100.0, r0=0.5),))
    path = write(tmp_path / "cg.h5md", x, v, connectivity={"AB": bonds})
    state = state_from_h5md(path, m)
    # the file's species 0 is "B", the model's type 1: every index is swapped
    np.testing.assert_array_equal(state.types, 1 - np.arange(6) % 2)
    np.testing.assert_array_equal(state.positions, x)  # the last frame, unwrapped
    np.testing.assert_array_equal(state.velocities, v)
    np.testing.assert_array_equal(state.bonds, bonds)
    np.testing.assert_array_equal(state.bond_types, [0, 0])
    wrapped = state_from_h5md(path, m, wrap=True, frame=0)
    assert np.all((wrapped.positions >= 0.0) & (wrapped.positions < BOX))
    # the same point modulo the box, from the first frame
    d = wrapped.positions - (x + 0.5)
    np.testing.assert_allclose(d / BOX, np.round(d / BOX), atol=1e-12)
    # without a model: species are type indices and no bonds are read
    plain = state_from_h5md(path)
    np.testing.assert_array_equal(plain.types, np.arange(6) % 2)
    assert plain.bonds.shape == (0, 2)


def test_fill_ins_and_refusals(tmp_path):
    x = np.random.default_rng(4).random((4, 3)) * BOX
    path = write(tmp_path / "novel.h5md", x)
    frame = read_frame(path, type_names=("A", "B"))
    assert frame.velocities is None
    at_rest = frame.state()
    assert not np.any(at_rest.velocities)
    given = np.ones((4, 3))
    np.testing.assert_array_equal(frame.state(velocities=given).velocities, given)
    with pytest.raises(InitialStateError, match="species 'B' is not a bead type"):
        read_frame(write(tmp_path / "other.h5md", x), type_names=("A", "C"))
    with pytest.raises(InitialStateError, match=r"novel\.h5md"):
        read_frame(path, type_names=("A", "C"))


def test_random_start_counts_and_density():
    m = model()
    assert split_counts(7, 2) == [4, 3] and split_counts((2, 5), 2) == [2, 5]
    s = random_start(m, [40, 20], kT=2.0, seed=1, density=3.0)
    assert np.bincount(s.types).tolist() == [40, 20]
    assert s.volume == pytest.approx(60 / 3.0)
    # Maxwell–Boltzmann at kT: sum m v^2 / (3N - 3) ≈ kT (60 beads: ±20 %)
    mass = np.array([1.0, 3.0])[s.types]
    assert (mass[:, None] * s.velocities**2).sum() / (3 * 60 - 3) == pytest.approx(2.0, rel=0.2)
    with pytest.raises(InitialStateError, match="exactly one of density"):
        random_start(m, [1, 1], kT=1.0, seed=0)
