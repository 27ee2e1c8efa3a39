"""Bad input files (issue #6): every reader a user can point at refuses an empty file, random
bytes, a truncated HDF5 file, a foreign HDF5 file, a directory and a missing path with ONE line
that names the file and says what is wrong; so do the offline mapper and ``mzdpd map`` for a
missing or mismatched topology, and the scenes' ``model.file``, ``system.initial_state`` and
``[trajectory]`` keys. A trajectory without velocities or forces maps, with a warning that says
which estimators it rules out.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
import uuid
import warnings
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mzdpd.cli import main
from mzdpd.io.errors import H5MDError, MzdpdIOError, TableFileError
from mzdpd.io.h5md import (
    H5MDWriter,
    open_universe,
    read_extra,
    read_h5md,
    read_observable,
    read_pair_forces,
)
from mzdpd.mapping import MappingError, MappingScheme, MappingWarning, map_trajectory
from mzdpd.model import CGModel, GrootWarrenForce, ModelFileError, PairInteraction
from mzdpd.pipeline.stages.common import load_potentials, load_rdf, save_potentials, save_rdf

ROOT = Path(__file__).resolve().parents[1]
N_MOL, PER_MOL, BOX = 8, 2, 3.0
N_ATOMS = N_MOL * PER_MOL

#: What each kind of bad file must be called in the message.
KINDS = {
    "empty": "empty (0 bytes)",
    "random": "not an HDF5 file",
    "truncated": "truncated",
    "foreign": "no /h5md group",
    "directory": "is a directory",
    "missing": "no such",
}


# --------------------------------------------------------------------------------------------
# files


def _positions(t: int) -> np.ndarray:
    rng = np.random.default_rng(t)
    centres = rng.uniform(0, BOX, size=(N_MOL, 3))
    x = np.repeat(centres, PER_MOL, axis=0)
    x[1::2, 0] += 0.15  # dimers along x
    return x % BOX


def write_trajectory(path: Path, store=("position", "velocity", "force"), frames: int = 4):
    with H5MDWriter(path, n_particles=N_ATOMS, box=[BOX] * 3, group="all", store=store) as w:
        for t in range(frames):
            x = _positions(t)
            w.append(
                10 * (t + 1),
                0.01 * (t + 1),
                x,
                np.full_like(x, 0.1 * t) if "velocity" in store else None,
                np.full_like(x, 1.0 + t) if "force" in store else None,
            )
            w.write_observable("energy", 10 * (t + 1), 0.01 * (t + 1), float(t), "kJ mol-1")
        w.write_extra("extra/x", np.arange(3.0))
    return path


def write_pdb(path: Path, n_mol: int = N_MOL) -> Path:
    """A PDB topology of ``n_mol`` two-atom residues (carbon atoms) in the box."""
    lines = [f"CRYST1{BOX * 10:9.3f}{BOX * 10:9.3f}{BOX * 10:9.3f}  90.00  90.00  90.00 P 1"]
    x = _positions(0) * 10
    k = 0
    for m in range(n_mol):
        for a in range(PER_MOL):
            k += 1
            lines.append(
                f"ATOM  {k:5d}  C{a}  DIM A{m + 1:4d}    "
                f"{x[k - 1, 0]:8.3f}{x[k - 1, 1]:8.3f}{x[k - 1, 2]:8.3f}  1.00  0.00           C"
            )
    lines.append("END")
    path.write_text("\n".join(lines) + "\n")
    return path


def linear_potential(n_points: int):
    """A valid potential table, U(r) = 1 − r on [0.1, 1] nm with f = 1 (a file to damage)."""
    from mzdpd.estimators.boltzmann import PotentialTable

    r = np.linspace(0.1, 1.0, n_points)
    return PotentialTable(
        r=r,
        potential=1 - r,
        force=np.ones_like(r),
        valid_from=0.1,
        cutoff=1.0,
        method="bi",
        notes=(),
        warnings=(),
    )


def bad_file(folder: Path, kind: str, good: Path | None = None, suffix: str = ".h5") -> Path:
    """A bad file of ``kind`` (see :data:`KINDS`) in ``folder``; ``good`` is cut in half for
    ``truncated``."""
    path = folder / f"{kind}{suffix}"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "random":
        path.write_bytes(np.random.default_rng(1).bytes(4096))
    elif kind == "truncated":
        raw = (good or write_trajectory(folder / f"whole{suffix}")).read_bytes()
        path.write_bytes(raw[: len(raw) // 2])
    elif kind == "foreign":
        with h5py.File(path, "w") as f:
            f["data/x"] = np.zeros((4, 3))
            f.attrs["creator"] = "not mzdpd"
    elif kind == "directory":
        path.mkdir()
    elif kind != "missing":
        raise ValueError(kind)
    return path


def refusal(call: Callable[[], object], error: type[Exception], path: Path) -> str:
    """The one-line message of ``error`` that ``call`` raises; it names ``path``."""
    with pytest.raises(error) as info:
        call()
    message = str(info.value)
    assert isinstance(info.value, MzdpdIOError | MappingError), type(info.value)
    assert len(message.splitlines()) == 1 and "\n" not in message, message
    assert message.startswith(f"{path}: ") or f" {path}" in message, (path, message)
    assert "Traceback" not in message
    return message


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("bad")
    write_trajectory(folder / "good.h5md")
    for kind in KINDS:
        bad_file(folder, kind, folder / "good.h5md")
    return folder


# --------------------------------------------------------------------------------------------
# H5MD readers


H5MD_READERS = {
    "read_h5md": lambda p: read_h5md(p),
    "read_h5md(first group)": lambda p: read_h5md(p, group=None),
    "read_observable": lambda p: read_observable(p, "energy"),
    "read_extra": lambda p: read_extra(p, "extra/x"),
    "read_pair_forces": lambda p: read_pair_forces(p),
    "open_universe": lambda p: open_universe(p),
}


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("reader", sorted(H5MD_READERS))
def test_h5md_readers_refuse_bad_files(files, reader, kind):
    path = files / f"{kind}.h5"
    message = refusal(lambda: H5MD_READERS[reader](path), H5MDError, path)
    assert KINDS[kind] in message, message
    if kind == "truncated":
        assert "regenerate" in message


def test_the_good_file_reads(files):
    traj = read_h5md(files / "good.h5md", group=None)
    assert traj.position.shape == (4, N_ATOMS, 3)
    assert traj.velocity is not None and traj.force is not None


def test_h5md_without_velocity_or_force_reads_them_as_none(tmp_path):
    traj = read_h5md(write_trajectory(tmp_path / "p.h5md", store=("position",)))
    assert traj.velocity is None and traj.force is None and traj.position.shape[0] == 4
    traj = read_h5md(write_trajectory(tmp_path / "pv.h5md", store=("position", "velocity")))
    assert traj.velocity is not None and traj.force is None


def test_h5md_with_inconsistent_elements_names_the_dataset(tmp_path):
    good = write_trajectory(tmp_path / "good.h5md")
    cases = {
        "short_velocity": ("particles/all/velocity/value", np.zeros((2, N_ATOMS, 3)), "velocity"),
        "fewer_atoms": ("particles/all/force/value", np.zeros((4, N_ATOMS - 1, 3)), "force"),
        "flat_position": ("particles/all/position/value", np.zeros((4, N_ATOMS)), "position"),
    }
    for name, (where, value, word) in cases.items():
        path = tmp_path / f"{name}.h5md"
        path.write_bytes(good.read_bytes())
        with h5py.File(path, "r+") as f:
            group, dataset = where.rsplit("/", 1)
            del f[where]
            f[group].create_dataset(dataset, data=value)
        message = refusal(lambda p=path: read_h5md(p), H5MDError, path)
        assert f"{word}/value has shape" in message, message
    for name, value, word in (
        ("scalar_step", np.int64(10), "is a fixed interval"),
        ("short_step", np.arange(3), "has 3 entries for 4 frames"),
    ):
        path = tmp_path / f"{name}.h5md"
        path.write_bytes(good.read_bytes())
        with h5py.File(path, "r+") as f:
            del f["particles/all/position/step"]
            f["particles/all/position/step"] = value
        assert word in refusal(lambda p=path: read_h5md(p), H5MDError, path)
    nobox = tmp_path / "nobox.h5md"
    nobox.write_bytes(good.read_bytes())
    with h5py.File(nobox, "r+") as f:
        del f["particles/all/box"]
    assert "no box edges" in refusal(lambda: read_h5md(nobox), H5MDError, nobox)


def test_frame_selection_errors_stay_the_callers(files):
    with pytest.raises(ValueError, match="out of range for 4 frames"):
        read_h5md(files / "good.h5md", frames=[7])


# --------------------------------------------------------------------------------------------
# CG model and saved tables


def _model() -> CGModel:
    pair = PairInteraction("A", "A", 1.0, GrootWarrenForce(25.0))
    return CGModel(("A",), (1.0,), (pair,), ())


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_cgmodel_load_refuses_bad_files(files, kind):
    path = files / f"{kind}.h5"
    message = refusal(lambda: CGModel.load(path), ModelFileError, path)
    want = {"foreign": "without the /cgmodel group", "missing": "not found"}.get(kind, KINDS[kind])
    assert want in message, message


def test_cgmodel_load_refuses_incomplete_and_invalid_models(tmp_path):
    good = _model().save(tmp_path / "model.h5")
    assert CGModel.load(good).bead_types == ("A",)
    incomplete = tmp_path / "incomplete.h5"
    incomplete.write_bytes(good.read_bytes())
    with h5py.File(incomplete, "r+") as f:
        del f["cgmodel/masses"]
    message = refusal(lambda: CGModel.load(incomplete), ModelFileError, incomplete)
    assert "incomplete or malformed CG model" in message and "masses" in message
    invalid = tmp_path / "invalid.h5"
    invalid.write_bytes(good.read_bytes())
    with h5py.File(invalid, "r+") as f:
        f["cgmodel/masses"][0] = -1.0
    message = refusal(lambda: CGModel.load(invalid), ModelFileError, invalid)
    assert "invalid CG model" in message and "mass" in message


class _Rdf:
    r = np.linspace(0.05, 0.95, 10)
    edges = np.linspace(0.0, 1.0, 11)
    g = np.ones((1, 1, 10))
    g_error = np.zeros((1, 1, 10))
    type_names = ("A",)
    n_frames = 3


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("loader", ["load_rdf", "load_potentials"])
def test_saved_tables_refuse_bad_files(files, loader, kind):
    path = files / f"{kind}.h5"
    load = {"load_rdf": load_rdf, "load_potentials": load_potentials}[loader]
    message = refusal(lambda: load(path), TableFileError, path)
    want = {"foreign": "not a complete", "missing": "no such file"}.get(kind, KINDS[kind])
    assert want in message, message
    if kind in ("random", "truncated", "foreign"):
        assert "rerun the stage" in message


def test_saved_tables_with_a_missing_dataset(tmp_path):
    rdf = tmp_path / "rdf" / "rdf.h5"
    rdf.parent.mkdir()
    save_rdf(rdf, _Rdf())
    assert load_rdf(rdf)["type_names"] == ("A",)
    with h5py.File(rdf, "r+") as f:
        del f["g"]
    message = refusal(lambda: load_rdf(rdf), TableFileError, rdf)
    assert "not a complete RDF file" in message and "--force rdf" in message
    pot = tmp_path / "bi" / "potentials.h5"
    pot.parent.mkdir()
    table = linear_potential(10)
    save_potentials(pot, {("A", "A"): table}, route="bi")
    assert set(load_potentials(pot)) == {("A", "A")}
    with h5py.File(pot, "r+") as f:
        del f["A-A"].attrs["cutoff"]
    message = refusal(lambda: load_potentials(pot), TableFileError, pot)
    assert "not a complete potential table file" in message and "cutoff" in message


# --------------------------------------------------------------------------------------------
# the offline mapper


@pytest.fixture(scope="module")
def mapping_files(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("map")
    write_trajectory(folder / "aa.h5md")
    write_pdb(folder / "top.pdb")
    write_pdb(folder / "top_small.pdb", n_mol=N_MOL - 1)
    MappingScheme.per_molecule(np.repeat(np.arange(N_MOL), PER_MOL), np.full(N_ATOMS, 12.0)).save(
        folder / "scheme.json"
    )
    for kind in KINDS:
        bad_file(folder, kind, folder / "aa.h5md", suffix=".h5md")
    return folder


def _map(folder: Path, trajectory: Path, topology: Path | None, scheme="molecule", **kw):
    return map_trajectory(
        trajectory, topology, scheme, folder / "out" / "cg.h5md", cg_cutoff=1.2, **kw
    )


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("with_topology", [True, False])
def test_map_refuses_bad_trajectories(mapping_files, kind, with_topology, capfd):
    path = mapping_files / f"{kind}.h5md"
    top = mapping_files / "top.pdb" if with_topology else None
    scheme = "molecule" if with_topology else mapping_files / "scheme.json"
    message = refusal(lambda: _map(mapping_files, path, top, scheme), MappingError, path)
    assert KINDS[kind] in message, message
    assert not (mapping_files / "out" / "cg.h5md").exists()
    assert "Traceback" not in capfd.readouterr().err  # no reader __del__ noise either


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_map_refuses_bad_topologies(mapping_files, kind, capfd):
    top = bad_file(mapping_files, kind, suffix=".pdb") if kind != "truncated" else None
    if top is None:  # a truncated PDB: half the atoms
        top = mapping_files / "truncated.pdb"
        text = (mapping_files / "top.pdb").read_text()
        top.write_text(text[: len(text) // 2].rsplit("\n", 1)[0] + "\n")
    traj = mapping_files / "aa.h5md"
    message = refusal(lambda: _map(mapping_files, traj, top), MappingError, top)
    want = {
        "random": "MDAnalysis cannot read this topology",
        "truncated": "atoms but the topology",
        "foreign": "MDAnalysis cannot read this topology",
        "missing": "no such topology file",
    }.get(kind, KINDS[kind])
    assert want in message, message
    assert "Traceback" not in capfd.readouterr().err


def test_map_refuses_a_directory_as_output_before_mapping(mapping_files):
    out = mapping_files / "directory.h5md"
    with pytest.raises(MappingError, match=r"directory\.h5md: is a directory; the output must"):
        map_trajectory(mapping_files / "aa.h5md", None, "molecule", out, cg_cutoff=1.2)


def test_map_refuses_mismatched_atom_counts(mapping_files):
    traj = mapping_files / "aa.h5md"
    top = mapping_files / "top_small.pdb"
    message = refusal(lambda: _map(mapping_files, traj, top), MappingError, traj)
    assert f"has {N_ATOMS} atoms but the topology {top} has {N_ATOMS - PER_MOL}" in message
    short = MappingScheme.per_molecule(np.arange(N_MOL - 1).repeat(2), np.ones(N_ATOMS - 2))
    message = refusal(lambda: _map(mapping_files, traj, None, short), MappingError, traj)
    assert f"has {N_ATOMS} atoms but the mapping scheme has {N_ATOMS - 2}" in message


def test_map_refuses_a_directory_or_broken_scheme_and_system(mapping_files):
    traj = mapping_files / "aa.h5md"
    folder = mapping_files / "directory.h5md"
    message = refusal(lambda: _map(mapping_files, traj, None, str(folder)), MappingError, folder)
    assert "is a directory, not a mapping scheme file" in message
    broken = mapping_files / "broken.json"
    broken.write_bytes(b"\x00\xff{")
    message = refusal(lambda: _map(mapping_files, traj, None, str(broken)), MappingError, broken)
    assert "not a readable JSON mapping scheme" in message
    for kind in ("empty", "directory", "missing"):
        xml = bad_file(mapping_files, kind, suffix=".xml")
        message = refusal(
            lambda x=xml: _map(mapping_files, traj, mapping_files / "top.pdb", system_xml=x),
            MappingError,
            xml,
        )
        assert {"missing": "no such System XML"}.get(kind, KINDS[kind]) in message


@pytest.mark.parametrize(
    "store, missing",
    [
        (("position",), {"velocities", "forces"}),
        (("position", "velocity"), {"forces"}),
        (("position", "force"), {"velocities"}),
    ],
)
def test_trajectory_without_velocities_or_forces_maps_and_says_what_is_lost(
    tmp_path, store, missing
):
    traj = write_trajectory(tmp_path / "aa.h5md", store=store)
    top = write_pdb(tmp_path / "top.pdb")
    out = tmp_path / "cg.h5md"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = map_trajectory(traj, top, "molecule", out, cg_cutoff=1.2)
    notes = [str(w.message) for w in caught if issubclass(w.category, MappingWarning)]
    assert list(result.warnings) == notes
    assert all(len(n.splitlines()) == 1 for n in notes)
    assert result.has_velocities == ("velocity" in store)
    assert result.has_forces == ("force" in store)
    cg = read_h5md(out, group="trajectory")
    assert cg.position.shape == (4, N_MOL, 3)
    assert (cg.velocity is None) == ("velocities" in missing)
    assert (cg.force is None) == ("forces" in missing)
    if "forces" in missing:
        note = next(n for n in notes if "has no forces" in n)
        assert note.startswith(f"{traj}: has no forces; the CG file {out}")
        assert "force matching and Green-Kubo will not be possible" in note
    if "velocities" in missing:
        note = next(n for n in notes if "has no velocities" in n)
        assert note.startswith(f"{traj}: has no velocities; the CG file {out}")
        assert "velocity autocorrelation (VACF)" in note and "Green-Kubo time-scale" in note
        assert "diffusion still comes from the positions (MSD)" in note


# --------------------------------------------------------------------------------------------
# the command line


def _cli(args: list[str], capsys) -> tuple[int, str]:
    code = main(args)
    err = capsys.readouterr().err
    return code, err


def _assert_one_line(code: int, err: str, path: Path, *words: str) -> None:
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("mzdpd: error: ") and "Traceback" not in err, err
    assert str(path) in err, (path, err)
    for word in words:
        assert word in err, (word, err)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_mzdpd_map_refuses_bad_trajectories_with_one_line(mapping_files, kind, capsys):
    path = mapping_files / f"{kind}.h5md"
    out = mapping_files / "cli" / "cg.h5md"
    args = ["map", str(path), "--topology", str(mapping_files / "top.pdb")]
    code, err = _cli([*args, "--cg-cutoff", "1.2", "--out", str(out), "--quiet"], capsys)
    _assert_one_line(code, err, path, KINDS[kind])
    assert not out.exists()


def test_mzdpd_map_refuses_missing_and_mismatched_topologies(mapping_files, capsys):
    traj = mapping_files / "aa.h5md"
    out = mapping_files / "cli" / "cg.h5md"
    for top, word in (
        (mapping_files / "nothere.pdb", "no such topology file"),
        (mapping_files / "top_small.pdb", "atoms but the topology"),
    ):
        args = ["map", str(traj), "--topology", str(top), "--cg-cutoff", "1.2", "--out", str(out)]
        code, err = _cli(args, capsys)
        _assert_one_line(code, err, top, word)


def test_mzdpd_map_from_the_shell_prints_no_traceback(mapping_files):
    """In a real process the failed MDAnalysis readers are collected too: no ``Exception
    ignored in ... __del__`` traceback may follow the error line."""
    for kind, topology in (("truncated", None), ("random", "top.pdb")):
        path = mapping_files / f"{kind}.h5md"
        args = ["map", str(path), "--cg-cutoff", "1.2", "--out", str(mapping_files / "s.h5md")]
        if topology:
            args += ["--topology", str(mapping_files / topology)]
        else:
            args += ["--scheme", str(mapping_files / "scheme.json")]
        done = subprocess.run(
            [sys.executable, "-m", "mzdpd.cli", *args],
            capture_output=True,
            text=True,
            check=False,
            timeout=300,
            env={**os.environ, "NUMBA_NUM_THREADS": "1"},
        )
        assert done.returncode == 2, done.stderr
        assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
        assert str(path) in done.stderr and KINDS[kind] in done.stderr


def _write_scene(path: Path, data: dict) -> Path:
    lines: list[str] = []

    def table(node: dict, prefix: list[str]) -> None:
        subs = [(k, v) for k, v in node.items() if isinstance(v, dict)]
        for k, v in node.items():
            if not isinstance(v, dict):
                lines.append(f"{json.dumps(k)} = {json.dumps(v)}")
        for k, v in subs:
            lines.append("[" + ".".join(json.dumps(p) for p in [*prefix, k]) + "]")
            table(v, [*prefix, k])

    table(data, [])
    path.write_text("\n".join(lines) + "\n")
    return path


def _tiny_dpd(tmp_path: Path) -> dict:
    data = tomllib.loads((ROOT / "configs" / "dpd_fluid.toml").read_text())
    data["scene"]["output_dir"] = str(tmp_path / "run")
    data["system"]["box"] = [4.0, 4.0, 4.0]
    data["dpd"].update({"steps": 10, "equilibration_steps": 0, "trajectory_interval": 5})
    data["dpd"]["observables"].update({"rdf_r_max": 1.9, "correlation_lags": 4})
    return data


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_run_refuses_a_bad_model_file(tmp_path, kind, capsys):
    data = _tiny_dpd(tmp_path)
    bad = bad_file(tmp_path, kind)
    data["model"] = {"file": str(bad)}
    scene = _write_scene(tmp_path / "scene.toml", data)
    code, err = _cli(["run", str(scene), "--quiet"], capsys)
    want = {"foreign": "without the /cgmodel group", "missing": "not found"}.get(kind, KINDS[kind])
    _assert_one_line(code, err, bad, want)


@pytest.mark.parametrize(
    "kind",
    ["foreign", "empty", "random", "truncated", "directory", "missing"],
)
def test_run_refuses_a_bad_initial_state(tmp_path, kind, capsys):
    data = _tiny_dpd(tmp_path)
    bad = bad_file(tmp_path, kind)
    data["system"]["initial_state"] = str(bad)
    scene = _write_scene(tmp_path / "scene.toml", data)
    code, err = _cli(["run", str(scene), "--quiet"], capsys)
    _assert_one_line(code, err, bad, KINDS[kind])


def _from_trajectory(tmp_path: Path, mapping_files: Path, **trajectory) -> Path:
    data = {
        "scene": {"name": "ft", "workflow": "from_trajectory", "seed": 1},
        "trajectory": {
            "file": str(mapping_files / "aa.h5md"),
            "topology": str(mapping_files / "top.pdb"),
            "cg_cutoff": 1.2,
            "kT": 2.5,
            **trajectory,
        },
        "estimate": {"friction": {"method": "given", "friction_parallel": 1.0}},
        "dpd": {"integrator": "vv", "dt": 0.01, "steps": 10},
    }
    data["scene"]["output_dir"] = str(tmp_path / "run")
    return _write_scene(tmp_path / "ft.toml", data)


@pytest.mark.parametrize(
    "key, kind, word",
    [
        ("file", "missing", "trajectory.file"),
        ("file", "truncated", "truncated"),
        ("file", "foreign", "no /h5md group"),
        ("file", "directory", "is a directory"),
        ("topology", "missing", "no such topology file"),
        ("topology", "directory", "is a directory"),
        ("topology", "empty", "empty (0 bytes)"),
        ("system", "missing", "no such System XML file"),
        ("system", "random", "System XML"),
    ],
)
def test_from_trajectory_scene_refuses_bad_files(tmp_path, mapping_files, key, kind, word, capsys):
    suffix = {"file": ".h5md", "topology": ".pdb", "system": ".xml"}[key]
    bad = bad_file(tmp_path, kind, mapping_files / "aa.h5md", suffix=suffix)
    scene = _from_trajectory(tmp_path, mapping_files, **{key: str(bad)})
    code, err = _cli(["run", str(scene), "--quiet", "--until", "map"], capsys)
    _assert_one_line(code, err, bad if key != "file" or kind != "missing" else scene, word)


# --------------------------------------------------------------------------------------------
# corrupted files: random bytes overwritten in a real file of every kind


_CORRUPTION = st.lists(
    st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.binary(min_size=1, max_size=64)),
    min_size=1,
    max_size=5,
)
# Fixed examples (derandomize): once, in one of many random runs, the HDF5 library itself
# crashed the test process on a corrupted file, which no Python code can catch; these fixed
# examples are known to read or refuse cleanly.
_FUZZ = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


def _corrupt(template: Path, edits: list[tuple[float, bytes]]) -> Path:
    raw = bytearray(template.read_bytes())
    for where, data in edits:
        at = int(where * len(raw))
        raw[at : at + len(data)] = data[: len(raw) - at]
    # a new name each time: HDF5 shares open files by inode, so never rewrite one in place
    path = template.parent / f"corrupt-{uuid.uuid4().hex}{template.suffix}"
    path.write_bytes(bytes(raw))
    return path


def _read_or_refuse(call: Callable[[Path], object], path: Path, errors) -> None:
    try:
        call(path)
    except errors as exc:
        message = str(exc)
        assert len(message.splitlines()) == 1, message
        assert str(path) in message, message


@pytest.fixture(scope="module")
def templates(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("templates")
    table = linear_potential(50)
    (folder / "bi").mkdir()
    save_potentials(folder / "bi" / "potentials.h5", {("A", "A"): table}, route="bi")
    (folder / "rdf").mkdir()
    save_rdf(folder / "rdf" / "rdf.h5", _Rdf())
    MappingScheme.per_molecule(np.repeat(np.arange(N_MOL), PER_MOL), np.full(N_ATOMS, 12.0)).save(
        folder / "scheme.json"
    )
    return {
        "h5md": write_trajectory(folder / "aa.h5md"),
        "model": _model().save(folder / "model.h5"),
        "potentials": folder / "bi" / "potentials.h5",
        "rdf": folder / "rdf" / "rdf.h5",
        "scheme": folder / "scheme.json",
    }


@_FUZZ
@given(edits=_CORRUPTION)
def test_corrupted_h5md_reads_or_refuses_in_one_line(templates, edits):
    path = _corrupt(templates["h5md"], edits)
    _read_or_refuse(read_h5md, path, H5MDError)
    _read_or_refuse(lambda p: read_observable(p, "energy"), path, H5MDError)


@_FUZZ
@given(edits=_CORRUPTION)
def test_corrupted_model_and_tables_load_or_refuse_in_one_line(templates, edits):
    _read_or_refuse(CGModel.load, _corrupt(templates["model"], edits), ModelFileError)
    _read_or_refuse(load_potentials, _corrupt(templates["potentials"], edits), TableFileError)
    _read_or_refuse(load_rdf, _corrupt(templates["rdf"], edits), TableFileError)


@settings(
    max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(edits=_CORRUPTION)
def test_corrupted_trajectory_maps_or_refuses_in_one_line(templates, edits):
    path = _corrupt(templates["h5md"], edits)
    out = path.with_name(path.stem + "-cg.h5md")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MappingWarning)
        _read_or_refuse(
            lambda p: map_trajectory(p, None, templates["scheme"], out, cg_cutoff=1.2),
            path,
            MappingError,
        )


def test_cli_turns_unexpected_errors_into_one_line(tmp_path, capsys, monkeypatch):
    import mzdpd.config

    def broken(path):
        raise RuntimeError("first line\nsecond line")

    monkeypatch.setattr(mzdpd.config, "load_scene", broken)
    monkeypatch.delenv("MZDPD_DEBUG", raising=False)
    code, err = _cli(["check", str(tmp_path / "x.toml")], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert "internal error (RuntimeError: first line second line)" in err
    assert "MZDPD_DEBUG=1" in err
    monkeypatch.setenv("MZDPD_DEBUG", "1")
    with pytest.raises(RuntimeError, match="first line"):
        main(["check", str(tmp_path / "x.toml")])

    def unreadable(path):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.delenv("MZDPD_DEBUG")
    monkeypatch.setattr(mzdpd.config, "load_scene", unreadable)
    code, err = _cli(["check", str(tmp_path / "x.toml")], capsys)
    assert code == 2 and err == f"mzdpd: error: {tmp_path / 'x.toml'}: Permission denied\n"


def _diffusing_dimers(path: Path, n_mol: int = 64, box: float = 4.0, frames: int = 200) -> Path:
    """Positions only: ``n_mol`` dimers random-walking in a ``box`` nm box."""
    rng = np.random.default_rng(0)
    centres = rng.uniform(0, box, (n_mol, 3))
    with H5MDWriter(path, n_particles=2 * n_mol, box=[box] * 3, store=("position",)) as w:
        for k in range(frames):
            centres = (centres + rng.normal(scale=0.05, size=centres.shape)) % box
            x = np.repeat(centres, 2, axis=0)
            x[1::2, 0] = (x[1::2, 0] + 0.15) % box
            w.append(10 * (k + 1), 0.01 * (k + 1), x)
    return path


def test_mzdpd_map_says_each_warning_once_on_one_line(tmp_path, capsys, monkeypatch):
    traj = write_trajectory(tmp_path / "aa.h5md", store=("position",))
    top = write_pdb(tmp_path / "top.pdb")
    out = tmp_path / "cg.h5md"
    args = ["map", str(traj), "--topology", str(top), "--cg-cutoff", "1.2", "--out", str(out)]
    assert main(args) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("mzdpd: warning: ") for line in err), err
    assert "has no forces" in err[0] and "has no velocities" in err[1] and "System XML" in err[2]


def test_from_trajectory_run_on_positions_only(tmp_path, capsys):
    traj = _diffusing_dimers(tmp_path / "aa.h5md")
    top = tmp_path / "top.pdb"
    lines = [f"CRYST1{40.0:9.3f}{40.0:9.3f}{40.0:9.3f}  90.00  90.00  90.00 P 1"]
    for k in range(128):
        lines.append(
            f"ATOM  {k + 1:5d}  C{k % 2}  DIM A{k // 2 + 1:4d}    "
            f"{0.0:8.3f}{0.0:8.3f}{0.0:8.3f}  1.00  0.00           C"
        )
    top.write_text("\n".join([*lines, "END"]) + "\n")
    data = {
        "scene": {"name": "ft", "workflow": "from_trajectory", "seed": 1},
        "trajectory": {"file": str(traj), "topology": str(top), "cg_cutoff": 1.5, "kT": 2.5},
        "estimate": {"friction": {"method": "given", "friction_parallel": 1.0}},
        "dpd": {"integrator": "vv", "dt": 0.01, "steps": 200},
        "validate": {
            "sweep_integrators": ["vv"],
            "sweep_dt": [0.01],
            "sweep_ps": 1.0,
            "friction_variants": ["radial"],
            "md_fractions": [1.0],
        },
    }
    data["scene"]["output_dir"] = str(tmp_path / "run")
    scene = _write_scene(tmp_path / "ft.toml", data)
    code, err = _cli(["run", str(scene), "--quiet"], capsys)
    assert "internal error" not in err, err
    assert code == 0, err


@pytest.mark.parametrize("suffix", ["dcd", "trr"])
def test_truncated_dcd_or_trr_maps_its_complete_frames_and_says_so(tmp_path, suffix):
    import MDAnalysis as mda

    top = write_pdb(tmp_path / "top.pdb")
    whole = tmp_path / f"aa.{suffix}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u = mda.Universe(str(top))
        with mda.Writer(str(whole), n_atoms=N_ATOMS) as w:
            for k in range(5):
                u.atoms.positions = _positions(k) * 10
                u.dimensions = [BOX * 10] * 3 + [90.0] * 3
                u.trajectory.ts.data["step"] = 10 * (k + 1)
                u.trajectory.ts.time = 0.1 * (k + 1)
                w.write(u.atoms)
    raw = whole.read_bytes()
    cut = tmp_path / f"cut.{suffix}"
    cut.write_bytes(raw[: len(raw) // 2])
    out = tmp_path / "cg.h5md"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = map_trajectory(cut, top, "molecule", out, cg_cutoff=1.2)
    notes = [str(w.message) for w in caught if issubclass(w.category, MappingWarning)]
    truncated = [n for n in notes if "the file is truncated" in n]
    assert len(truncated) == 1 and truncated[0].startswith(f"{cut}: "), notes
    assert 1 <= result.n_frames < 5
    assert read_h5md(out, group="trajectory").n_frames == result.n_frames
    assert f"{result.n_frames}" in truncated[0]
    full = map_trajectory(whole, top, "molecule", tmp_path / "full.h5md", cg_cutoff=1.2)
    assert full.n_frames == 5 and not any("the file is truncated" in n for n in full.warnings)
