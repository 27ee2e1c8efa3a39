"""The ``mzdpd`` command line: ``mzdpd run SCENE``, ``mzdpd check SCENE``, ``mzdpd map TRAJ``.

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


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from mzdpd.config import ConfigError, load_scene
    from mzdpd.dpd.engine import EngineError, SimulationBlowUp
    from mzdpd.io.errors import MzdpdIOError
    from mzdpd.model import ModelError

    def fail(message: str, code: int) -> int:
        print(f"mzdpd: error: {message}", file=sys.stderr)
        return code

    from mzdpd.mapping import MappingError
    from mzdpd.md.errors import MDError

    try:
        if args.command == "map":
            return _map(args)
        scene = load_scene(args.scene)
        if args.command == "check":
            print(f"{scene.source}: ok ({scene.scene.workflow} workflow, tables {scene.tables})")
            return 0
        out_dir = args.out if args.out is not None else Path(scene.scene.output_dir)
        progress = not args.quiet and sys.stderr.isatty()
        log = (lambda *a, **k: None) if args.quiet else (lambda *a: print(*a, flush=True))
        if scene.scene.workflow == "md":
            from mzdpd.pipeline.md_scene import format_md_summary, run_md_scene

            summary = run_md_scene(scene, out_dir, progress=progress, log=log)
            if not args.quiet:
                print(format_md_summary(summary))
                print(f"outputs in {out_dir / 'md'}")
            return 0
        from mzdpd.pipeline.dpd_scene import format_summary, run_dpd_scene

        result = run_dpd_scene(scene, out_dir, progress=progress, log=log)
        if not args.quiet:
            print(format_summary(result.summary))
            print(f"outputs in {result.out_dir}")
        return 0
    except ConfigError as exc:
        return fail(str(exc), EXIT_BAD_INPUT)
    except (MzdpdIOError, ModelError, EngineError, MappingError, MDError) as exc:
        return fail(str(exc), EXIT_BAD_INPUT)
    except SimulationBlowUp as exc:
        return fail(f"{exc} (no output of the failed run was kept)", EXIT_BLOW_UP)
    except KeyboardInterrupt:
        return fail(
            "interrupted; finished outputs are kept, partial ones removed", EXIT_INTERRUPTED
        )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
