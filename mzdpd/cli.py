"""The ``mzdpd`` command line: ``mzdpd run SCENE``, ``mzdpd status SCENE``, ``mzdpd estimate
SCENE``, ``mzdpd report RUN``, ``mzdpd check SCENE``, ``mzdpd map TRAJ``.

Exit status: 0 success, 2 bad input (config, files), 3 the simulation blew up, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mzdpd import __version__

EXIT_BAD_INPUT = 2
EXIT_BLOW_UP = 3
EXIT_INTERRUPTED = 130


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
    mapping.add_argument("--cg-cutoff", type=float, required=True, help="bead pair cutoff, nm")
    mapping.add_argument("--stride", type=int, default=1, help="map every n-th frame")
    mapping.add_argument("--out", type=Path, required=True, help="the CG H5MD file to write")
    mapping.add_argument("--quiet", action="store_true")
    return parser


def _map(args) -> int:
    from mzdpd.mapping import map_trajectory

    result = map_trajectory(
        args.trajectory,
        args.topology,
        args.scheme,
        args.out,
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


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from mzdpd.config import ConfigError, load_scene
    from mzdpd.dpd.engine import EngineError, SimulationBlowUp
    from mzdpd.io.errors import MzdpdIOError
    from mzdpd.model import ModelError

    def fail(message: str, code: int) -> int:
        print(f"mzdpd: error: {message}", file=sys.stderr)
        return code

    from mzdpd.estimators.rdf import EstimatorError
    from mzdpd.mapping import MappingError
    from mzdpd.md.errors import MDError

    try:
        if args.command == "map":
            return _map(args)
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
            names = ", ".join(s.name for s in pipeline.stages)
            print(f"{scene.source}: ok ({scene.scene.workflow} workflow; stages {names})")
            return 0
        if args.command == "status":
            pipeline = Pipeline(scene, out_dir)
            print(f"{scene.source}: workflow {pipeline.workflow.name}, run folder {out_dir}")
            for status in pipeline.status():
                print("  " + status.line())
            return 0
        until = args.until if args.command == "run" else "model"
        pipeline = Pipeline(scene, out_dir, until=until)
        progress = not args.quiet and sys.stderr.isatty()
        echo = (lambda *a, **k: None) if args.quiet else (lambda *a: print(*a, flush=True))
        rows = pipeline.run(force=tuple(args.force), progress=progress, echo=echo)
        if not args.quiet:
            print(_final_summary(pipeline, rows, out_dir))
        return 0
    except ConfigError as exc:
        return fail(str(exc), EXIT_BAD_INPUT)
    except (MzdpdIOError, ModelError, EngineError, MappingError, MDError, EstimatorError) as exc:
        return fail(str(exc), EXIT_BAD_INPUT)
    except SimulationBlowUp as exc:
        return fail(f"{exc} (no output of the failed run was kept)", EXIT_BLOW_UP)
    except KeyboardInterrupt:
        return fail(
            "interrupted; finished outputs are kept, partial ones removed", EXIT_INTERRUPTED
        )
    except BrokenPipeError:
        # the reader of our output went away (``mzdpd run ... | head``): stop quietly; stdout
        # is pointed at devnull so the interpreter's final flush does not raise again
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
