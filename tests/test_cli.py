"""The command line end to end on a tiny scene: outputs, reruns, refusals and blow-ups."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import h5py
import MDAnalysis as mda
import numpy as np
import pytest

from mzdpd.cli import main

ROOT = Path(__file__).resolve().parents[1]


def tiny_scene(tmp_path: Path, a: float = 25.0, **dpd) -> Path:
    data = tomllib.loads((ROOT / "configs" / "dpd_fluid.toml").read_text())
    data["scene"]["output_dir"] = str(tmp_path / "default-out")
    data["model"]["pairs"]["A-A"]["a"] = a
    data["system"]["box"] = [4.0, 4.0, 4.0]
    data["dpd"].update(
        {"steps": 60, "equilibration_steps": 20, "trajectory_interval": 10, "thermo_interval": 5}
    )
    data["dpd"]["observables"].update({"rdf_r_max": 1.9, "correlation_lags": 10})
    data["dpd"].update(dpd)
    path = tmp_path / "scene.toml"
    path.write_text(_dumps(data))
    return path


def _dumps(data: dict, prefix: str = "") -> str:
    """Minimal TOML writer for the scene dicts of these tests (tables, scalars, lists)."""
    lines, tables = [], []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {json.dumps(value)}")
    out = "\n".join(lines) + "\n"
    for key, value in tables:
        name = f"{prefix}.{json.dumps(key)}" if prefix else json.dumps(key)
        out += f"\n[{name}]\n" + _dumps(value, name)
    return out


@pytest.mark.filterwarnings("ignore:.*guess:UserWarning")
def test_run_writes_outputs_that_mdanalysis_reads(tmp_path):
    out = tmp_path / "run" / "dpd"  # the dpd workflow's one stage
    assert main(["run", str(tiny_scene(tmp_path)), "--out", str(out.parent), "--quiet"]) == 0
    for name in ("model.h5", "trajectory.h5md", "observables.h5", "summary.json", "manifest.json"):
        assert (out / name).is_file(), name
    u = mda.Universe(str(out / "trajectory.h5md"))
    assert len(u.trajectory) == 7  # frames at steps 0, 10, ..., 60
    assert u.atoms.n_atoms == 192
    with h5py.File(out / "trajectory.h5md") as f:
        np.testing.assert_allclose(
            u.trajectory[-1].positions / 10.0,  # Å → nm
            f["particles/trajectory/position/value"][-1],
            rtol=1e-6,
        )
    summary = json.loads((out / "summary.json").read_text())
    assert np.isfinite(summary["kT_kinetic"]["mean"]) and np.isfinite(summary["pressure"]["mean"])
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["files"]) == {
        "model.h5",
        "trajectory.h5md",
        "observables.h5",
        "summary.json",
    }
    assert all(len(record["sha256"]) == 64 for record in manifest["files"].values())


def test_rerun_gives_bit_identical_trajectory(tmp_path):
    scene = tiny_scene(tmp_path)
    for name in ("a", "b"):
        assert main(["run", str(scene), "--out", str(tmp_path / name), "--quiet"]) == 0
    with (
        h5py.File(tmp_path / "a" / "dpd" / "trajectory.h5md") as fa,
        h5py.File(tmp_path / "b" / "dpd" / "trajectory.h5md") as fb,
    ):
        for element in ("position", "velocity"):
            path = f"particles/trajectory/{element}/value"
            np.testing.assert_array_equal(fa[path][()], fb[path][()])
    with (
        h5py.File(tmp_path / "a" / "dpd" / "observables.h5") as fa,
        h5py.File(tmp_path / "b" / "dpd" / "observables.h5") as fb,
    ):
        np.testing.assert_array_equal(fa["thermo/pressure"][()], fb["thermo/pressure"][()])


def test_bad_config_is_one_line_and_exit_2(tmp_path, capsys):
    scene = tiny_scene(tmp_path, dt=-0.01)
    assert main(["run", str(scene), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "dpd.dt" in err and "-0.01" in err
    assert not (tmp_path / "run").exists()


def test_bad_config_from_the_shell_has_no_traceback(tmp_path):
    scene = tiny_scene(tmp_path, integratr=3)
    done = subprocess.run(
        [sys.executable, "-m", "mzdpd.cli", "run", str(scene)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert "dpd.integratr" in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("store", [["position", "velocity", "force"]])
def test_blow_up_stops_with_exit_3_and_no_trajectory(tmp_path, capsys, store):
    scene = tiny_scene(tmp_path, a=3000.0, integrator="vv", dt=0.3, trajectory_store=store)
    out = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 3
    err = capsys.readouterr().err
    assert "blew up at step" in err and "dpd.dt" in err
    assert not (out / "dpd" / "trajectory.h5md").exists()
    assert not (out / "dpd" / "manifest.json").exists()  # nothing a rerun would trust
    assert not list(out.rglob("*partial*"))  # no temporary left behind


def test_md_scene_and_offline_map_from_the_command_line(tmp_path):
    scene = tmp_path / "md.toml"
    scene.write_text(
        """
[scene]
name = "tiny_melt"
workflow = "md"
seed = 5
[md]
system = "star_melt"
dt = 0.005
equilibration_steps = 100
production_steps = 200
cg_interval = 10
atom_interval = 50
thermo_interval = 50
checkpoint_interval = 100
threads = 1
[md.star_melt]
n_stars = 4
arms = 3
beads_per_arm = 3
[mapping]
scheme = "molecule"
cg_cutoff = 1.7
"""
    )
    out = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    md = out / "md"
    for name in ("cg.h5md", "atoms.h5md", "md_summary.json", "scheme.json", "system.xml"):
        assert (md / name).is_file(), name
    mapped = tmp_path / "mapped.h5md"
    args = ["map", str(md / "atoms.h5md"), "--system", str(md / "system.xml")]
    assert main([*args, "--cg-cutoff", "1.7", "--out", str(mapped), "--quiet"]) == 0
    with h5py.File(mapped) as f:
        assert f["particles/trajectory/position/value"].shape == (4, 4, 3)
        assert f["pair_forces/offset"].shape == (5,)
