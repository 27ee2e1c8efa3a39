"""Start-up of a CG run: numba compilation with a cold cache against loading a warm one (issue
#16 item 1: the speed-up excludes it, so it is stated apart).

Each measurement is a fresh Python process that imports the engine, builds it on the CG model
of a finished run folder (``model/model.h5``, from the last frame of ``md/cg.h5md``) and times
its first one-step run (compilation or cache load; what the ``dpd`` stage's ``engine_startup``
times) and a second one (the stepping alone), with the process CPU time of each. ``cold`` runs
with an empty ``NUMBA_CACHE_DIR``, then ``warm`` with the cache that run left.

Reproduce (after ``mzdpd run configs/star_melt_small.toml --out RUN``):
    nice -n 5 env NUMBA_NUM_THREADS=1 python benchmarks/cg_startup.py RUN --integrator shardlow
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, sys, time
t0, c0 = time.perf_counter(), time.process_time()
from mzdpd.dpd.engine import DPDEngine
from mzdpd.dpd.initial_state import state_from_h5md
from mzdpd.model import CGModel
from mzdpd.pipeline.dpd_scene import engine_startup
run, integrator, dt = sys.argv[1], sys.argv[2], float(sys.argv[3])
model = CGModel.load(f"{run}/model/model.h5")
state = state_from_h5md(f"{run}/md/cg.h5md", group="trajectory", wrap=True)
engine = DPDEngine(model, integrator=integrator, dt=dt, kT=1.0, seed=1)
imported = {"wall_seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0}
first = engine_startup(engine, state)
second = engine_startup(engine, state)
print(json.dumps({"import_and_build": imported, "first_step": first, "second_step": second}))
"""


def measure(run: Path, integrator: str, dt: float, cache: str) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(run), integrator, str(dt)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="run folder with model/ and md/")
    parser.add_argument("--integrator", default="shardlow")
    parser.add_argument("--dt", type=float, default=0.02)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="numba-cold-") as cache:
        out = {
            "cold": measure(args.run, args.integrator, args.dt, cache),
            "warm": measure(args.run, args.integrator, args.dt, cache),
        }
    out["integrator"], out["dt_ps"] = args.integrator, args.dt
    out["numba_threads"] = os.environ.get("NUMBA_NUM_THREADS", "default")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
