"""The ``mzdpd`` command line: ``mzdpd run SCENE``, ``mzdpd status SCENE``, ``mzdpd estimate
SCENE``, ``mzdpd report RUN``, ``mzdpd check SCENE``, ``mzdpd map TRAJ``,
``mzdpd export MODEL --to lammps|openmm DIR``.

Exit status: 0 success, 1 internal error (a bug: one line, ``MZDPD_DEBUG=1`` shows the traceback),
2 bad input (config, files), 3 the simulation blew up, 130 interrupted (SIGINT), 143 terminated
(SIGTERM, as a batch system sends before its time limit: the same clean stop as SIGINT).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from mzdpd import __version__
from mzdpd.interrupts import Terminated, raise_terminated

EXIT_BAD_INPUT = 2
EXIT_BLOW_UP = 3
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143

EXIT_INTERNAL = 1


def interrupt_behind(exc: BaseException) -> BaseException | None:
    """The SIGINT/SIGTERM interrupt that ``exc`` stands for, if any: the exception itself, or one
    in its cause/context chain. A signal that lands while a compiled (numba) function returns
    makes CPython raise ``SystemError: ... returned a result with an exception set`` with the
    KeyboardInterrupt as its cause; that is an interrupt, not a bug."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, (Terminated, KeyboardInterrupt)):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def exit_status(exc: BaseException) -> int:
    """The exit status of a command that ``exc`` ended: the one table of them."""
    exc = interrupt_behind(exc) or exc
    from mzdpd.dpd.engine import SimulationBlowUp
    from mzdpd.errors import MzdpdError

    table: tuple[tuple[type[BaseException], int], ...] = (
        (SimulationBlowUp, EXIT_BLOW_UP),
        (MzdpdError, EXIT_BAD_INPUT),  # config, files, a model or state the code refuses
        (Terminated, EXIT_TERMINATED),
        (KeyboardInterrupt, EXIT_INTERRUPTED),
        (BrokenPipeError, EXIT_INTERRUPTED),
        (OSError, EXIT_BAD_INPUT),  # a file the command needs cannot be read or written
    )
    return next((code for kind, code in table if isinstance(exc, kind)), EXIT_INTERNAL)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mzdpd",
        description="Bottom-up Mori-Zwanzig DPD: MD, mapping, estimators, DPD and validation.",
    )
    parser.add_argument("--version", action="version", version=f"mzdpd {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene (a TOML file in configs/)")
    run.add_argument("scene", type=Path, help="the scene TOML file")
    run.add_argument(
        "--out", type=Path, default=None, help="run folder (default: scene.output_dir)"
    )
    run.add_argument("--quiet", action="store_true", help="no progress bars, only errors")
    run.add_argument("--until", metavar="STAGE", help="run the stages up to STAGE only")
    run.add_argument(
        "--force",
        metavar="STAGE",
        action="append",
        default=[],
        help="rerun STAGE (and what depends on it) even if it is done; repeatable",
    )
    estimate = sub.add_parser(
        "estimate", help="run a scene up to its CG model (the estimator stages)"
    )
    estimate.add_argument("scene", type=Path)
    estimate.add_argument("--out", type=Path, default=None)
    estimate.add_argument("--quiet", action="store_true")
    estimate.add_argument("--force", metavar="STAGE", action="append", default=[])
    status = sub.add_parser("status", help="list each stage as done, stale, incomplete or missing")
    status.add_argument("scene", type=Path)
    status.add_argument("--out", type=Path, default=None)
    report = sub.add_parser("report", help="write the report of a run folder again")
    report.add_argument("run", type=Path, help="the run folder (with validate/ done)")
    check = sub.add_parser("check", help="validate a scene and print what it would run")
    check.add_argument("scene", type=Path)
    mapping = sub.add_parser(
        "map",
        help="map an atomistic trajectory (any format MDAnalysis reads) to a CG H5MD file",
    )
    mapping.add_argument(
        "trajectory", type=Path, help="trajectory with positions (velocities, forces)"
    )
    mapping.add_argument("--topology", type=Path, default=None, help="topology MDAnalysis reads")
    mapping.add_argument(
        "--scheme",
        default="molecule",
        help='"molecule", "star_arms" or a scheme JSON file (default: molecule)',
    )
    mapping.add_argument(
        "--system",
        type=Path,
        default=None,
        help="serialized OpenMM System XML with the non-bonded parameters (for pair forces)",
    )
    mapping.add_argument(
        "--units",
        choices=("lj", "real", "metal", "nm"),
        default=None,
        help="units of the file's numbers: lj (with --sigma, --epsilon, --mass), LAMMPS real or "
        "metal, or nm (nm, ps, kJ/mol, amu); default: as MDAnalysis reads the format "
        "(required for a LAMMPS dump)",
    )
    mapping.add_argument("--sigma", type=float, default=None, help="lj length unit, nm")
    mapping.add_argument("--epsilon", type=float, default=None, help="lj energy unit, kJ/mol")
    mapping.add_argument("--mass", type=float, default=None, help="lj mass unit, amu")
    mapping.add_argument(
        "--frame-interval",
        type=float,
        default=None,
        help="time between the file's frames, ps (tau for --units lj); required if the file "
        "stores no times (a LAMMPS dump)",
    )
    mapping.add_argument("--cg-cutoff", type=float, required=True, help="bead pair cutoff, nm")
    mapping.add_argument("--stride", type=int, default=1, help="map every n-th frame")
    mapping.add_argument("--out", type=Path, required=True, help="the CG H5MD file to write")
    mapping.add_argument("--quiet", action="store_true")
    _export_parser(sub)
    return parser


def _export_parser(sub) -> None:
    export = sub.add_parser(
        "export",
        help="write a CG model as a LAMMPS input deck or an OpenMM System, ready to run",
        description=(
            "Export MODEL (an mzdpd CG model .h5) to LAMMPS (DIR: data file, pair/bond tables, "
            "in.mzdpd with the friction fitted to dpd/tstat or dpd/ext/tstat) or OpenMM (DIR or "
            "DIR/system.xml: System, DPD integrator, state). The friction fit errors are printed."
        ),
    )
    export.add_argument("model", type=Path, help="the CG model file (CGModel.save)")
    export.add_argument("--to", choices=("lammps", "openmm"), required=True, dest="target")
    export.add_argument("out", type=Path, help="output directory (openmm: or the System .xml)")
    export.add_argument(
        "--state",
        type=Path,
        default=None,
        help="CG H5MD file whose last frame is the start (default: a random configuration)",
    )
    export.add_argument("--n-beads", type=int, default=None, help="beads of a random start")
    export.add_argument(
        "--density", type=float, default=None, help="number density of a random start, nm^-3"
    )
    temp = export.add_mutually_exclusive_group(required=True)
    temp.add_argument("--kT", type=float, default=None, help="thermostat k_B T, kJ/mol")
    temp.add_argument("--temperature", type=float, default=None, help="thermostat T, K")
    export.add_argument("--dt", type=float, required=True, help="time step, ps")
    export.add_argument("--steps", type=int, default=10000, help="steps of the run (lammps)")
    export.add_argument("--seed", type=int, default=1, help="random seed")
    export.add_argument(
        "--units",
        choices=("lj", "real"),
        default="lj",
        help="LAMMPS units: lj with sigma = 1 nm, epsilon = 1 kJ/mol, m = 1 amu (default), "
        "or real (A, fs, g/mol, kcal/mol)",
    )
    export.add_argument("--thermo-interval", type=int, default=10, help="steps (lammps)")
    export.add_argument("--sample-interval", type=int, default=10, help="dump steps (lammps)")
    export.add_argument(
        "--run", action="store_true", help="run the exported LAMMPS deck with the lammps wheel"
    )
    export.add_argument("--ranks", type=int, default=1, help="MPI ranks of --run (mpirun)")


def _memory_validation(model_path: Path) -> dict[str, float]:
    """The D errors of the Markovian and the memory model in the validation of the run that
    made ``model_path`` (``RUN/model/model.h5``), for the exporters' notes; {} if none."""
    from mzdpd.pipeline.stages.validate import validation_of_model

    metrics = validation_of_model(model_path) or {}
    memory = metrics.get("memory")
    if not isinstance(memory, dict):
        return {}
    out = {}
    for key, which in (
        ("markovian_diffusion_error", "markovian"),
        ("memory_diffusion_error", "memory"),
    ):
        value = (memory.get(which) or {}).get("diffusion_rel_error") or {}
        if isinstance(value, dict) and value.get("value") is not None:
            out[key] = float(value["value"])
    return out


def _export(args) -> int:
    from mzdpd.model import CGModel
    from mzdpd.units import kelvin_to_kT

    model = CGModel.load(args.model)
    kT = args.kT if args.kT is not None else kelvin_to_kT(args.temperature)
    common = {"kT": kT, "dt": args.dt, "seed": args.seed}
    if model.memory is not None:
        common.update(_memory_validation(args.model))
    if args.state is not None:
        common["state"] = args.state
    if args.n_beads is not None:
        common["n_beads"] = args.n_beads
    if args.density is not None:
        common["density"] = args.density
    if args.target == "openmm":
        from mzdpd.export.openmm import export_openmm

        path = args.out if args.out.suffix == ".xml" else args.out / "system.xml"
        path.parent.mkdir(parents=True, exist_ok=True)
        result = export_openmm(model, path, **common)
        print(f"{path}: OpenMM System of {result.n_particles} particles ({args.model})")
        for f in result.friction:
            print(
                f"  friction {f.pair}: friction_parallel fit relative error "
                f"{f.relative_error:.3g}, rms {f.rms_error:.3g} amu/ps"
            )
        for lost in result.unexported_perpendicular:
            print(
                f"  friction {lost.pair}: friction_perpendicular not exported "
                "(OpenMM form has none)"
            )
        for note in result.notes:
            print(f"  note: {note}")
        return 0

    from mzdpd.export.lammps import export_lammps, run_lammps

    result = export_lammps(
        model,
        args.out,
        steps=args.steps,
        units=args.units,
        thermo_interval=args.thermo_interval,
        sample_interval=args.sample_interval,
        **common,
    )
    print(
        f"{result.input_script}: LAMMPS deck ({result.units.name} units) of {result.n_atoms} "
        f"beads, {result.n_bonds} bonds; pair_style {result.pair_style}"
    )
    for pair, fits in result.fit_errors().items():
        for which, fit in fits.items():
            print(
                f"  friction {pair} {which}: gamma = {fit['gamma']:.6g} amu/ps "
                f"(1 - r/rc)^{fit['exponent']:.4g}, fit rms {fit['rms_error']:.3g} amu/ps, "
                f"relative error {fit['relative_error']:.3g}"
            )
    for p in result.pairs:
        if p.table_interpolation_error is not None:
            print(
                f"  table {p.pair}: inner cutoff {p.table_inner_cutoff:.4g}, linear-in-r^2 "
                f"interpolation error {p.table_interpolation_error:.2g} (r^2-weighted), "
                f"{p.table_interpolation_max_error:.2g} of max |f| at most (near r_in)"
            )
        if p.table_energy_adjusted_points:
            print(
                f"  table {p.pair}: the force has {p.table_energy_adjusted_points} local "
                f"{'extremum' if p.table_energy_adjusted_points == 1 else 'extrema'} on the grid, "
                "where U = int f fails LAMMPS's -dE/dr check; U is moved there by at "
                f"most {p.table_energy_max_adjustment:.2g} (energy units) so that LAMMPS does not "
                "flag them; the force is the engine's"
            )
    for note in result.notes:
        print(f"  note: {note}")
    print(f"  run: {result.shell_command(args.ranks)}")
    if args.run:
        run = run_lammps(result, n_ranks=args.ranks)
        print(
            f"  LAMMPS ran {result.steps} steps on {run.n_ranks} rank(s) in {run.wall_time:.1f} s"
        )
    return 0


def _map(args) -> int:
    from mzdpd.mapping import MappingError, map_trajectory, trajectory_units

    units = None
    scales = {"sigma": args.sigma, "epsilon": args.epsilon, "mass": args.mass}
    if args.units is not None:
        units = trajectory_units(args.units, **scales, prefix="--")
    elif any(v is not None for v in scales.values()):
        name = next(k for k, v in scales.items() if v is not None)
        raise MappingError(f"--{name} is a scale of --units lj; add --units lj or remove it")
    result = map_trajectory(
        args.trajectory,
        args.topology,
        args.scheme,
        args.out,
        units=units,
        frame_interval=args.frame_interval,
        system_xml=args.system,
        cg_cutoff=args.cg_cutoff,
        stride=args.stride,
        progress=not args.quiet and sys.stderr.isatty(),
    )
    for warning in result.warnings:
        print(f"mzdpd: warning: {warning}", file=sys.stderr)
    if not args.quiet:
        print(
            f"{args.out}: {result.n_frames} frames of {result.n_beads} beads from "
            f"{result.n_atoms} atoms ({result.seconds:.1f} s)"
        )
    return 0


def _check_inputs(scene, pipeline) -> list[str]:
    """The input checks of the scene's first stage (a ``from_trajectory`` scene: the files,
    units and what the stages need, see :func:`mzdpd.pipeline.stages.map.check_scene`)."""
    names = [s.name for s in pipeline.stages]
    if scene.trajectory is None or "map" not in names:
        return []
    from mzdpd.pipeline.stages.map import check_scene

    return check_scene(scene, names)


def _final_summary(pipeline, rows, out_dir: Path) -> str:
    """One screen: what ran and what was cached, and the headline numbers."""
    ran = [r for r in rows if r["action"] == "ran"]
    lines = [f"{pipeline.scene.scene.name}: {len(ran)} of {len(rows)} stages ran"]
    if not ran:
        lines[0] = f"{pipeline.scene.scene.name}: nothing to do, every stage is done (cached)"
    for row in rows:
        text = f"  {row['stage']:<10} {row['action']:<7}"
        if row["action"] == "ran":
            text += f" {row['seconds']:8.1f} s"
        lines.append(text)
    headline = next((r["summary"] for r in rows if r["stage"] == "report"), None)
    if headline:
        for key, value in headline.get("headline", {}).items():
            lines.append(f"  {key}: {value}")
    lines.append(f"outputs in {out_dir}")
    return "\n".join(lines)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as ``mzdpd: warning: <message>``, one line (not file:line plus source)."""
    from mzdpd.errors import one_line

    text = one_line(message, collapse=True)
    print(f"mzdpd: warning: {text}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    import signal
    import threading
    import warnings

    from mzdpd.mapping import MappingWarning

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, raise_terminated)
    try:
        with warnings.catch_warnings():  # restored on return: main() may be called in-process
            warnings.showwarning = _show_warning
            if args.command == "map":
                warnings.simplefilter("ignore", MappingWarning)  # _map prints them, once
            return _main(args)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(args) -> int:
    from mzdpd.config import load_scene
    from mzdpd.dpd.engine import SimulationBlowUp
    from mzdpd.errors import MzdpdError, one_line

    def fail(message: str, exc: BaseException) -> int:
        # one line whatever the message holds (library messages may quote multi-line text)
        print(f"mzdpd: error: {one_line(message, collapse=True)}", file=sys.stderr)
        return exit_status(exc)

    try:
        if args.command == "map":
            return _map(args)
        if args.command == "export":
            return _export(args)
        if args.command == "report":
            from mzdpd.pipeline.stages.report import rewrite_report

            print(rewrite_report(args.run))
            return 0
        scene = load_scene(args.scene)
        from mzdpd.pipeline.runner import Pipeline

        out = getattr(args, "out", None)
        out_dir = out if out is not None else Path(scene.scene.output_dir)
        if args.command == "check":
            pipeline = Pipeline(scene, out_dir)
            read = _check_inputs(scene, pipeline)
            names = ", ".join(s.name for s in pipeline.stages)
            print(f"{scene.source}: ok ({scene.scene.workflow} workflow; stages {names})")
            for line in read:
                print(f"  {line}")
            return 0
        if args.command == "status":
            pipeline = Pipeline(scene, out_dir)
            print(f"{scene.source}: workflow {pipeline.workflow.name}, run folder {out_dir}")
            for status in pipeline.status():
                print("  " + status.line())
            return 0
        until = args.until if args.command == "run" else "model"
        pipeline = Pipeline(scene, out_dir, until=until)
        _check_inputs(scene, pipeline)  # what `mzdpd check` proves, before any work
        progress = not args.quiet and sys.stderr.isatty()
        echo = (lambda *a, **k: None) if args.quiet else (lambda *a: print(*a, flush=True))
        rows = pipeline.run(force=tuple(args.force), progress=progress, echo=echo)
        if not args.quiet:
            print(_final_summary(pipeline, rows, out_dir))
        return 0
    except SimulationBlowUp as exc:
        return fail(f"{exc} (no output of the failed run was kept)", exc)
    except MzdpdError as exc:
        return fail(str(exc), exc)
    except Terminated as exc:
        return fail("terminated (SIGTERM); finished outputs are kept, partial ones removed", exc)
    except KeyboardInterrupt as exc:
        return fail("interrupted; finished outputs are kept, partial ones removed", exc)
    except BrokenPipeError as exc:
        # the reader of our output went away (``mzdpd run ... | head``): stop quietly; stdout
        # is pointed at devnull so the interpreter's final flush does not raise again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return exit_status(exc)
    except OSError as exc:
        # a file the command needs cannot be read or written (permissions, a directory where a
        # file belongs, a full disk): name it; the library's own errors were caught above
        if os.environ.get("MZDPD_DEBUG"):
            raise
        name = exc.filename if exc.filename is not None else ""
        reason = exc.strerror or str(exc)
        return fail(f"{name}: {reason}" if name else reason, exc)
    except Exception as exc:
        interrupt = interrupt_behind(exc)
        if isinstance(interrupt, Terminated):
            return fail(
                "terminated (SIGTERM); finished outputs are kept, partial ones removed", interrupt
            )
        if isinstance(interrupt, KeyboardInterrupt):
            return fail("interrupted; finished outputs are kept, partial ones removed", interrupt)
        # a bug: one line instead of a traceback, which MZDPD_DEBUG=1 shows
        if os.environ.get("MZDPD_DEBUG"):
            raise
        return fail(
            f"internal error ({type(exc).__name__}: {exc}); please report it with the command "
            "line, and rerun with MZDPD_DEBUG=1 to see the traceback",
            exc,
        )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
