"""The CG model's pressure against the MD's, before and after a pressure correction (issue 17
item 2).

For each route of ``[estimate.pressure]`` asked for (``none``, ``ramp``, ``volume``) this runs
the scene's pipeline in ``RUN-<route>`` (``none``: ``RUN`` itself), reusing the MD, mapping and
estimator stages of ``RUN`` (copied; their cache keys do not depend on the route), and prints
from each run's ``validate/validation.json`` and ``model`` summary: P_MD, P_CG total and
conservative (with block errors), the relative pressure error (conservative), the RDF error
against its noise floor, the route's correction (ramp amplitude A or volume term Π₀) and the
model stage's wall time.

Make RUN first (a few minutes on 2 cores, niced and single-threaded):
    nice -n 5 env NUMBA_NUM_THREADS=1 mzdpd run configs/star_melt_small.toml --out RUN --quiet
then:
    nice -n 5 env NUMBA_NUM_THREADS=1 python benchmarks/pressure_matching.py --run-dir RUN

Units: pressures kJ mol⁻¹ nm⁻³, A kJ/mol.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

#: stages a route does not change: copied from RUN so only model, dpd, validate, report rerun
UPSTREAM = ("md", "map", "rdf", "bi", "fm", "ibi", "friction")


def _scene_with_route(scene: Path, route: str, out: Path, extra: str) -> Path:
    text = scene.read_text()
    if "[estimate.pressure]" in text:
        sys.exit(f"{scene} already has an [estimate.pressure] table; give a scene without it")
    path = out / f"scene_{route}.toml"
    body = f'\n[estimate.pressure]\nroute = "{route}"\n{extra}'
    # a relative path in the scene stays relative to the current directory (mzdpd's rule)
    path.write_text(text + body)
    return path


def _run(scene: Path, folder: Path) -> None:
    cmd = [sys.executable, "-m", "mzdpd.cli", "run", str(scene), "--out", str(folder), "--quiet"]
    subprocess.run(cmd, check=True)


def _row(route: str, folder: Path, r_cut: float) -> dict:
    val = json.loads((folder / "validate" / "validation.json").read_text())["metrics"]
    model = json.loads((folder / "model" / "manifest.json").read_text())
    summary = model.get("summary", {})
    corr = summary.get("pressure_correction") or {}
    p_cons = val.get("pressure_cg_conservative") or {}
    rdf = val["rdf_error"]
    floor = _noise_floor(folder, r_cut)
    return {
        "route": route,
        "potential": summary.get("potential"),
        "P_MD": val["pressure_md"]["value"],
        "P_MD_err": val["pressure_md"]["error"],
        "P_CG": val["pressure_cg"]["value"],
        "P_CG_err": val["pressure_cg"]["error"],
        "P_CG_cons": p_cons.get("value"),
        "P_CG_cons_err": p_cons.get("error"),
        "P_rel_err": (val.get("pressure_rel_error") or {}).get("value"),
        "rdf_error": rdf["value"],
        "rdf_error_err": rdf["error"],
        "rdf_noise_floor": floor,
        "rdf_err/floor": rdf["value"] / floor if floor else None,
        "correction": corr.get("amplitude", corr.get("volume_pressure")),
        "status": corr.get("status", ""),
        "model_wall_s": model.get("wall_seconds"),
    }


def _noise_floor(folder: Path, r_cut: float) -> float:
    """The noise floor of the validation's RDF error (mzdpd.validation.metrics.rdf_error over
    [0, r_c], as the validate stage computes it) from the curves the validate stage stored."""
    import h5py

    from mzdpd.validation.metrics import rdf_error

    with h5py.File(folder / "validate" / "curves.h5", "r") as f:
        md, cg = f["md"], f["cg"]
        m = rdf_error(
            md["r"][()], cg["g"][()], md["g"][()], r_cut, cg["g_error"][()], md["g_error"][()],
            r_cg=cg["r"][()],
        )  # fmt: skip
    return float(m.noise_floor)


def _fmt(x, digits: int = 4) -> str:
    return "-" if x is None else (f"{x:.{digits}g}" if isinstance(x, float) else str(x))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--run-dir", type=Path, required=True, help="finished run folder (route none)"
    )
    parser.add_argument("--scene", type=Path, default=Path("configs/star_melt_small.toml"))
    parser.add_argument("--routes", nargs="+", default=["none", "ramp", "volume"])
    parser.add_argument(
        "--extra", default="", help="more [estimate.pressure] lines, e.g. 'iterations = 8'"
    )
    parser.add_argument("--json", type=Path, help="also write the rows here")
    parser.add_argument(
        "--no-run", action="store_true", help="only read the run folders that exist"
    )
    args = parser.parse_args()
    run = args.run_dir.resolve()
    if not (run / "validate" / "validation.json").is_file():
        sys.exit(f"{run}: no validate/validation.json; make it first (see the docstring)")
    with open(args.scene, "rb") as fh:
        r_cut = float(tomllib.load(fh)["estimate"]["cutoff"])
    rows = []
    for route in args.routes:
        folder = run if route == "none" else run.with_name(f"{run.name}-{route}")
        if route != "none" and not args.no_run:
            folder.mkdir(exist_ok=True)
            for stage in UPSTREAM:
                if (run / stage).is_dir() and not (folder / stage).exists():
                    shutil.copytree(run / stage, folder / stage)
            _run(_scene_with_route(args.scene, route, folder, args.extra), folder)
        rows.append(_row(route, folder, r_cut))
        matching = folder / "model" / "pressure_matching.json"
        if matching.is_file():
            rows[-1]["_ramp_steps"] = json.loads(matching.read_text()).get("steps")
    names = [n for n in rows[0] if not n.startswith("_")]
    print("  ".join(f"{n:>14}" for n in names))
    for row in rows:
        print("  ".join(f"{_fmt(row[n]):>14}" for n in names))
    for row in rows:
        steps = row.pop("_ramp_steps", None)
        if steps:
            print(f"\nramp runs of {row['route']} (model stage, {steps[0]['wall_s']:.3g} s each):")
            print("  k  A (kJ/mol)  P_cons (kJ/mol/nm^3)  RDF error  noise  error/noise")
            for s in steps:
                print(
                    f"{s['index']:3d}  {s['amplitude']:10.4g}  {s['pressure']:10.4g} ± "
                    f"{s['pressure_error']:<8.2g}  {s['rdf_error']:9.3g}  {s['rdf_noise']:5.3g}"
                    f"  {s['rdf_error'] / s['rdf_noise']:11.3g}"
                )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
