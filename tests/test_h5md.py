"""H5MD writer and reader: round trips, MDAnalysis compatibility, atomicity and errors."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from mzdpd import __version__
from mzdpd.io import h5md
from mzdpd.io.errors import H5MDError
from mzdpd.io.h5md import (
    H5MDWriter,
    open_cg_frames,
    open_universe,
    read_extra,
    read_h5md,
    read_observable,
)

N, T = 5, 4


def _frames(dtype=np.float64) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(42)
    return {
        "step": np.arange(T, dtype=np.int64) * 10,
        "time": np.arange(T) * 0.05,
        "box": np.array([[3.0 + 0.1 * t, 3.5, 4.0] for t in range(T)]),
        "position": rng.uniform(0, 3, (T, N, 3)).astype(dtype),
        "velocity": rng.normal(size=(T, N, 3)).astype(dtype),
        "force": rng.normal(scale=50, size=(T, N, 3)).astype(dtype),
    }


def _write(path: Path, data: dict[str, np.ndarray], **kw) -> None:
    with H5MDWriter(
        path,
        n_particles=N,
        box=data["box"][0],
        species=np.array([0, 0, 1, 1, 1]),
        masses=np.array([1.0, 1.0, 2.0, 2.0, 2.0]),
        species_names=["A", "B"],
        provenance={"seed": 7, "config": {"dt": 0.01}},
        **kw,
    ) as w:
        for t in range(T):
            w.append(
                int(data["step"][t]),
                float(data["time"][t]),
                data["position"][t],
                data["velocity"][t],
                data["force"][t],
                box=data["box"][t],
            )
            w.write_observable(
                "energy", int(data["step"][t]), float(data["time"][t]), t * 1.5, "kJ mol-1"
            )
        w.write_extra("rdf/g", np.linspace(0, 2, 7), unit=None, attrs={"dr": 0.1})


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_round_trip_exact(tmp_path: Path, dtype) -> None:
    path, data = tmp_path / "traj.h5md", _frames(dtype)
    _write(path, data, compression="gzip")
    tr = read_h5md(path)
    assert tr.n_frames == T
    for key in ("step", "time", "box", "position", "velocity", "force"):
        np.testing.assert_array_equal(getattr(tr, key), data[key])
    assert tr.position.dtype == dtype and tr.step.dtype == np.int64
    np.testing.assert_array_equal(tr.species, [0, 0, 1, 1, 1])
    np.testing.assert_array_equal(tr.masses, [1, 1, 2, 2, 2])
    assert tr.species_names == ["A", "B"]
    assert tr.units == {
        "position": "nm",
        "velocity": "nm ps-1",
        "force": "kJ mol-1 nm-1",
        "time": "ps",
        "box": "nm",
        "mass": "amu",
    }
    assert tr.provenance == {"seed": 7, "config": {"dt": 0.01}, "mzdpd_version": __version__}
    sub = read_h5md(path, frames=[3, 1])
    np.testing.assert_array_equal(sub.position, data["position"][[3, 1]])
    np.testing.assert_array_equal(sub.step, [30, 10])
    with h5py.File(path) as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert f["h5md/creator"].attrs["name"] == "mzdpd"
        assert list(f["particles/all/box"].attrs["boundary"]) == ["periodic"] * 3


def test_observable_and_extra_round_trip(tmp_path: Path) -> None:
    path, data = tmp_path / "traj.h5md", _frames()
    _write(path, data)
    step, time, value, unit = read_observable(path, "energy")
    np.testing.assert_array_equal(step, data["step"])
    np.testing.assert_array_equal(time, data["time"])
    np.testing.assert_array_equal(value, np.arange(T) * 1.5)
    assert unit == "kJ mol-1"
    g, unit = read_extra(path, "rdf/g")
    np.testing.assert_array_equal(g, np.linspace(0, 2, 7))
    assert unit is None
    with pytest.raises(H5MDError, match="no observable pressure"):
        read_observable(path, "pressure")


def test_array_observable(tmp_path: Path) -> None:
    path = tmp_path / "obs.h5md"
    with H5MDWriter(path, n_particles=N, box=[2, 2, 2], store=("position",)) as w:
        for t in range(2):
            w.append(t, 0.1 * t, np.zeros((N, 3)))
            w.write_observable("stress", t, 0.1 * t, np.full((3, 3), t), "kJ mol-1 nm-3")
        with pytest.raises(ValueError, match=r"stress must have shape \(3, 3\)"):
            w.write_observable("stress", 5, 0.5, np.zeros(3), "kJ mol-1 nm-3")
    _, _, value, _ = read_observable(path, "stress")
    assert value.shape == (2, 3, 3)
    assert read_h5md(path).velocity is None


def test_mdanalysis_reads_file(tmp_path: Path) -> None:
    import MDAnalysis as mda

    path, data = tmp_path / "traj.h5md", _frames()
    _write(path, data)
    for convert, length in ((False, 1.0), (True, 10.0)):  # MDAnalysis: nm -> Å
        u = open_universe(path, convert_units=convert)
        assert u.trajectory.n_frames == T and len(u.atoms) == N
        for ts in u.trajectory:
            t = ts.frame
            np.testing.assert_allclose(ts.positions, data["position"][t] * length, rtol=1e-6)
            np.testing.assert_allclose(ts.velocities, data["velocity"][t] * length, rtol=1e-6)
            np.testing.assert_allclose(ts.forces, data["force"][t] / length, rtol=1e-6)
            np.testing.assert_allclose(ts.dimensions[:3], data["box"][t] * length, rtol=1e-6)
            np.testing.assert_allclose(ts.dimensions[3:], 90.0)
            assert ts.time == pytest.approx(data["time"][t])
            assert ts.data["step"] == data["step"][t]
            assert ts.data["energy"] == pytest.approx(1.5 * t)
    # the documented plain MDAnalysis call, without mzdpd
    u = mda.Universe(str(path), n_atoms=N, topology_format="MINIMAL", format="H5MD", to_guess=())
    np.testing.assert_allclose(u.atoms.positions, data["position"][0] * 10, rtol=1e-6)
    # mda.Universe(path) alone works when the group is named "trajectory"
    path2 = tmp_path / "traj2.h5md"
    _write(path2, data, group="trajectory")
    assert mda.Universe(str(path2), to_guess=()).trajectory.n_frames == T


def test_exception_leaves_no_file_and_keeps_older(tmp_path: Path) -> None:
    path, data = tmp_path / "traj.h5md", _frames()
    with pytest.raises(RuntimeError, match="boom"):
        with H5MDWriter(path, n_particles=N, box=[3, 3, 3], store=("position",)) as w:
            w.append(0, 0.0, data["position"][0])
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    _write(path, data)
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="boom"):
        with H5MDWriter(path, n_particles=N, box=[3, 3, 3], store=("position",)) as w:
            w.append(0, 0.0, data["position"][0] + 1)
            raise RuntimeError("boom")
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["traj.h5md"]


def test_close_abort_without_context(tmp_path: Path) -> None:
    path = tmp_path / "traj.h5md"
    w = H5MDWriter(path, n_particles=N, box=[3, 3, 3], store=("position",))
    w.append(0, 0.0, np.ones((N, 3)))
    w.abort()
    assert not path.exists()
    w = H5MDWriter(path, n_particles=N, box=[3, 3, 3], store=("position",))
    w.append(0, 0.0, np.ones((N, 3)))
    w.close()
    np.testing.assert_array_equal(read_h5md(path).position, np.ones((1, N, 3)))


def test_nan_refused_and_no_file(tmp_path: Path) -> None:
    path, data = tmp_path / "traj.h5md", _frames()
    bad = data["force"][1].copy()
    bad[2, 1] = np.nan
    with pytest.raises(H5MDError, match=r"traj\.h5md.*force at step 10"):
        with H5MDWriter(path, n_particles=N, box=[3, 3, 3]) as w:
            w.append(0, 0.0, data["position"][0], data["velocity"][0], data["force"][0])
            w.append(10, 0.05, data["position"][1], data["velocity"][1], bad)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(H5MDError, match="NaN or infinite"):
        with H5MDWriter(path, n_particles=N, box=[3, 3, 3], store=("position",)) as w:
            w.append(0, 0.0, data["position"][0])
            w.write_observable("energy", 0, 0.0, np.inf, "kJ mol-1")
    assert list(tmp_path.iterdir()) == []


def test_bad_shapes_and_arguments(tmp_path: Path) -> None:
    path = tmp_path / "traj.h5md"
    with pytest.raises(ValueError, match=r"position must have shape \(5, 3\)"):
        with H5MDWriter(path, n_particles=N, box=[3, 3, 3], store=("position",)) as w:
            w.append(0, 0.0, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="velocity is required"):
        with H5MDWriter(path, n_particles=N, box=[3, 3, 3], store=("position", "velocity")) as w:
            w.append(0, 0.0, np.zeros((N, 3)))
    with pytest.raises(ValueError, match=r"box must have shape \(3,\)"):
        H5MDWriter(path, n_particles=N, box=[3, 3])
    with pytest.raises(ValueError, match="steps must increase"):
        with H5MDWriter(path, n_particles=N, box=[3, 3, 3], store=("position",)) as w:
            w.append(5, 0.0, np.zeros((N, 3)))
            w.append(5, 0.1, np.zeros((N, 3)))
    with pytest.raises(ValueError, match="must not be under"):
        with H5MDWriter(path, n_particles=N, box=[3, 3, 3], store=("position",)) as w:
            w.write_extra("observables/x", np.zeros(3))
    with pytest.raises(H5MDError, match="no frame was appended"):
        with H5MDWriter(path, n_particles=N, box=[3, 3, 3]):
            pass
    assert list(tmp_path.iterdir()) == []


def test_read_errors_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "missing.h5md"
    with pytest.raises(H5MDError, match=r"missing\.h5md: no such file"):
        read_h5md(missing)
    text = tmp_path / "text.h5"
    text.write_text("not hdf5 at all\n")
    with pytest.raises(H5MDError, match=r"text\.h5: not an HDF5 file"):
        read_h5md(text)
    good = tmp_path / "good.h5md"
    _write(good, _frames())
    cut = tmp_path / "cut.h5md"
    raw = good.read_bytes()
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(H5MDError, match=r"cut\.h5md"):
        read_h5md(cut)
    plain = tmp_path / "plain.h5"
    with h5py.File(plain, "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(H5MDError, match=r"plain\.h5: has no /h5md group"):
        read_h5md(plain)
    with pytest.raises(H5MDError, match=r"good\.h5md: no particle group particles/cg"):
        read_h5md(good, group="cg")
    nopos = tmp_path / "nopos.h5md"
    with h5py.File(nopos, "w") as f:
        f.create_group("h5md")
        f.create_group("particles/all/box")
    with pytest.raises(H5MDError, match=r"nopos\.h5md: .*has no position"):
        read_h5md(nopos)


def test_connectivity_round_trips_and_bad_bonds_are_refused(tmp_path):
    from mzdpd.io.h5md import read_connectivity

    bonds = np.array([[0, 1], [2, 3]])
    with H5MDWriter(
        tmp_path / "b.h5md",
        n_particles=4,
        box=[2.0, 2.0, 2.0],
        store=("position",),
        connectivity={"stiff": bonds},
    ) as w:
        w.append(0, 0.0, np.zeros((4, 3)))
    got = read_connectivity(tmp_path / "b.h5md")
    assert list(got) == ["stiff"]
    np.testing.assert_array_equal(got["stiff"], bonds)
    with H5MDWriter(
        tmp_path / "none.h5md", n_particles=4, box=[2.0, 2.0, 2.0], store=("position",)
    ) as w:
        w.append(0, 0.0, np.zeros((4, 3)))
    assert read_connectivity(tmp_path / "none.h5md") == {}
    for bad in (np.array([[0, 4]]), np.array([0, 1]), np.array([[0.0, 1.0]])):
        with pytest.raises(ValueError, match="connectivity 'b'"):
            H5MDWriter(tmp_path / "x.h5md", n_particles=4, box=[2.0] * 3, connectivity={"b": bad})


def test_cg_frames_stream_what_read_h5md_reads(tmp_path: Path, monkeypatch) -> None:
    """The frame iterator the estimators and the run report read CG trajectories with: the
    selected frames' positions, boxes and forces in float64, the same in chunks of one frame
    as in one read, with the types and their names."""
    path = tmp_path / "cg.h5md"
    data = _frames(np.float32)
    _write(path, data)
    cg = open_cg_frames(path, frames=slice(1, None))
    assert cg.group == "all" and cg.n_beads == N and cg.has_force  # the one group
    assert cg.type_names == ("A", "B") and cg.types.tolist() == [0, 0, 1, 1, 1]
    np.testing.assert_array_equal(cg.box, data["box"][1:])
    whole = read_h5md(path, frames=slice(1, None))
    monkeypatch.setattr(h5md, "_CG_CHUNK_BYTES", 1)  # one frame a read
    frames = list(cg.iter_frames(force=True))
    assert len(frames) == T - 1
    for t, (position, box, force) in enumerate(frames):
        assert position.dtype == force.dtype == np.float64
        np.testing.assert_array_equal(position, whole.position[t])
        np.testing.assert_array_equal(box, whole.box[t])
        np.testing.assert_array_equal(force, whole.force[t])
    assert all(f is None for _, _, f in cg.iter_frames())


def test_cg_frames_raise_the_callers_error(tmp_path: Path) -> None:
    path = tmp_path / "cg.h5md"
    _write(path, _frames())

    class CallersError(Exception):
        pass

    with pytest.raises(CallersError, match="selects no frame"):
        open_cg_frames(path, frames=slice(T, None), error=CallersError)
    assert open_cg_frames(path, frames=slice(T, None), allow_empty=True).frames.size == 0
    with pytest.raises(H5MDError, match="no particle group 'beads'"):
        open_cg_frames(path, group="beads")
    with pytest.raises(CallersError, match="no such file"):
        open_cg_frames(tmp_path / "missing.h5md", error=CallersError)
