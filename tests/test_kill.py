"""Kill tests (issue #6): ``mzdpd run`` killed with SIGINT or SIGKILL inside the MD
production, the IBI iterations and the DPD run, then rerun, ends with the artifacts of an
uninterrupted run, bit for bit; no stage finished before a kill is touched; a full disk or a
read-only run folder gives a one-line error and loses nothing finished.

Every run is a subprocess ``python -m mzdpd.cli run`` on one tiny scene (the same file, so the
artifacts that record the scene path agree). The kill points are found by polling the run
folder for files the stages write, never by sleeping: the first MD checkpoint record
(``md/work/progress.json``), the first IBI iteration (``ibi/iterations/iteration_000.npz``) and
the temporary DPD trajectory (``dpd/.trajectory.h5md.partial-*``, opened after the engine's
equilibration). Each kill is checked to have landed inside its stage (no manifest yet).

Bit-identical: every dataset and attribute of every HDF5 file, every ``.npz`` array, every
other file byte for byte, and the JSON files without their timings (CPU and wall seconds, run
speeds and the speed-up made of them). That holds on the OpenMM CPU platform too (the MD is
resumed from a checkpoint), because the MD re-creates its context at every checkpoint
(:func:`mzdpd.md.run.run_md`), as a resumed run does.

Numba compiles into its usual cache (``NUMBA_CACHE_DIR`` when set, else the source tree's
``__pycache__``), shared with the rest of the suite, so each subprocess loads the kernels
instead of compiling them.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
import weakref
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

SCENE = """
[scene]
name = "kill"
workflow = "mzdpd"
seed = 5

[md]
system = "star_melt"
dt = 0.005
equilibration_steps = 500
production_steps = 3000
cg_interval = 10
atom_interval = 50
thermo_interval = 50
checkpoint_interval = 500
platform = "CPU"
threads = 1

[md.star_melt]
n_stars = 12
arms = 3
beads_per_arm = 3

[mapping]
cg_cutoff = 2.4

[estimate]
potential = "bi"
compare = ["ibi"]
[estimate.rdf]
bins = 20  # at 40 the MD's g(r) noise hid BI's error and IBI stopped after one iteration
[estimate.ibi]
max_iterations = 3
steps = 10000
equilibration_steps = 100
[estimate.friction]
bins = 6
max_lag_ps = 0.5
plateau = "knee"  # 15 ps of 12 stars: the plateau rule's flat window depends on the trajectory

[dpd]
integrator = "shardlow"
dt = 0.02
steps = 10000
equilibration_steps = 100
thermo_interval = 50
trajectory_interval = 50
trajectory_store = ["position", "velocity", "force"]

[validate]
friction_variants = ["radial+transverse"]
sweep_dt = [0.02]
sweep_ps = 10.0
md_fractions = [0.5, 1.0]
"""

UNTIL = "validate"  # the report only draws the validation's numbers (and takes 2.5 s)
STAGES = ("md", "rdf", "bi", "ibi", "friction", "model", "dpd", "validate")
PRODUCTION_STEPS = 3000
INTERRUPTED = "mzdpd: error: interrupted; finished outputs are kept, partial ones removed"
# JSON keys that hold timings (they differ between any two runs), or records made of timings:
# the speed-up's parts (the plain MD block runs until 1 CPU-s, so even its step count varies)
# and the numba start-up (its cache is cold in one run and warm in the next)
TIMING = re.compile(
    r"(seconds|_s|steps_per_s|speedup|_per_ps|stage_cpu_ratio)$"
    r"|^(plain_stepping|md_plain_stepping|stepping|startup|speedup_parts)$"
)
LEFTOVER = re.compile(r"\.(partial|probe|old)-\d+-[0-9a-f]+$")


def _env(numba_threads: int = 1) -> dict[str, str]:
    env = dict(os.environ)
    env["NUMBA_NUM_THREADS"] = str(numba_threads)
    env["PYTHONWARNINGS"] = "ignore"
    return env


def _command(scene: Path, run: Path, until: str = UNTIL) -> list[str]:
    return [sys.executable, "-m", "mzdpd.cli", "run", str(scene), "--out", str(run)] + (
        ["--until", until] if until else []
    )


def _start(scene: Path, run: Path, until: str = UNTIL, preexec=None) -> subprocess.Popen:
    run.parent.mkdir(parents=True, exist_ok=True)
    log = run.parent / f"{run.name}.{time.monotonic_ns()}"

    def child():
        # a child of a process that ignores SIGINT (a background job of a shell) inherits
        # that, and Python then installs no KeyboardInterrupt handler
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if preexec is not None:
            preexec()

    with open(f"{log}.out", "w") as out, open(f"{log}.err", "w") as err:
        proc = subprocess.Popen(
            _command(scene, run, until), stdout=out, stderr=err, env=_env(), preexec_fn=child
        )
    proc.log = log
    return proc


def _output(proc: subprocess.Popen) -> tuple[str, str]:
    return Path(f"{proc.log}.out").read_text(), Path(f"{proc.log}.err").read_text()


def _finish(scene: Path, run: Path, until: str = UNTIL, preexec=None) -> tuple[int, str, str]:
    proc = _start(scene, run, until, preexec)
    code = proc.wait(timeout=600)
    return (code, *_output(proc))


def _kill_when(proc: subprocess.Popen, ready: Callable[[], bool], sig: int, what: str):
    """Send ``sig`` as soon as ``ready()``; returns (exit code, stdout, stderr)."""
    deadline = time.monotonic() + 600
    while not ready():
        if proc.poll() is not None:
            out, err = _output(proc)
            pytest.fail(f"the run ended (exit {proc.returncode}) before {what}:\n{out}\n{err}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.005)
    proc.send_signal(sig)
    code = proc.wait(timeout=120)
    return (code, *_output(proc))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _finished(run: Path) -> dict[str, tuple[str, dict[str, str]]]:
    """Each stage with a manifest: the manifest's text and the SHA-256 of every file."""
    out = {}
    for folder in sorted(p for p in run.iterdir() if p.is_dir()):
        manifest = folder / "manifest.json"
        if manifest.is_file():
            files = {
                p.relative_to(folder).as_posix(): _sha256(p)
                for p in sorted(folder.rglob("*"))
                if p.is_file()
            }
            out[folder.name] = (manifest.read_text(), files)
    return out


def _assert_intact(run: Path, before: dict[str, tuple[str, dict[str, str]]]) -> None:
    """Every stage of ``before`` has the same manifest and files, and its files are those its
    manifest records (name, size, SHA-256)."""
    now = _finished(run)
    for stage, (manifest, files) in before.items():
        assert stage in now, f"finished stage {stage} lost its manifest"
        assert now[stage][0] == manifest, f"finished stage {stage}: its manifest changed"
        assert now[stage][1] == files, f"finished stage {stage}: its files changed"
        recorded = json.loads(manifest)["files"]
        listed = {name for name in files if name != "manifest.json"}
        assert listed == set(recorded), f"{stage}: files {listed} != manifest {set(recorded)}"
        for name, record in recorded.items():
            assert record["sha256"] == files[name], f"{stage}/{name} differs from its manifest"


def _leftovers(run: Path) -> list[str]:
    return [str(p.relative_to(run)) for p in run.rglob("*") if LEFTOVER.search(p.name)]


# ---- comparing two runs ---------------------------------------------------------------------


def _without_timings(value, ignore: re.Pattern = TIMING):
    if isinstance(value, dict):
        return {k: _without_timings(v, ignore) for k, v in value.items() if not ignore.search(k)}
    if isinstance(value, list):
        return [_without_timings(v, ignore) for v in value]
    return value


def _h5_items(path: Path) -> dict[str, object]:
    items: dict[str, object] = {}
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                items[name] = obj[()]
            for key, value in obj.attrs.items():
                items[f"{name}@{key}"] = value

        visit("/", f)
        f.visititems(visit)
    return items


def _differences(a: Path, b: Path, ignore: re.Pattern = TIMING) -> list[str]:
    """What differs between the same artifact of two runs (empty if bit-identical)."""
    if a.suffix in (".h5", ".h5md"):
        x, y = _h5_items(a), _h5_items(b)
    elif a.suffix == ".npz":
        with np.load(a) as fa, np.load(b) as fb:
            x, y = dict(fa), dict(fb)
    elif a.suffix == ".json":
        x, y = (
            _without_timings(json.loads(a.read_text()), ignore),
            _without_timings(json.loads(b.read_text()), ignore),
        )
        return [] if x == y else [f"{a.name}: JSON differs beyond timings"]
    else:
        return [] if a.read_bytes() == b.read_bytes() else [f"{a.name}: bytes differ"]
    # timings stored as arrays (an IBI iteration's wall_s): the last name of the key decides
    x, y = (
        {k: v for k, v in d.items() if not ignore.search(re.split(r"[/@]", k)[-1])} for d in (x, y)
    )
    out = [f"{a.name}: {k} only in one run" for k in sorted(set(x) ^ set(y))]
    for key in sorted(set(x) & set(y)):
        u, v = np.asarray(x[key]), np.asarray(y[key])
        if u.shape != v.shape or u.dtype != v.dtype:
            out.append(f"{a.name}:{key}: shape/dtype {u.shape} {u.dtype} != {v.shape} {v.dtype}")
        elif not np.array_equal(u, v, equal_nan=u.dtype.kind in "fc"):
            if u.dtype.kind in "fc":
                out.append(f"{a.name}:{key}: max |diff| {np.nanmax(np.abs(u - v)):.3g}")
            else:
                out.append(f"{a.name}:{key}: differs")
    return out


def _assert_same_artifacts(
    reference: Path, run: Path, stages=STAGES, ignore: re.Pattern = TIMING
) -> None:
    problems = []
    for stage in stages:
        manifest = json.loads((reference / stage / "manifest.json").read_text())
        theirs = json.loads((run / stage / "manifest.json").read_text())
        assert set(theirs["files"]) == set(manifest["files"]), f"{stage}: other files"
        assert theirs["key"] == manifest["key"], f"{stage}: other cache key"
        for name in manifest["files"]:
            problems += [
                f"{stage}/{p}"
                for p in _differences(reference / stage / name, run / stage / name, ignore)
            ]
    assert not problems, "not bit-identical to the uninterrupted run:\n" + "\n".join(problems)


# ---- the runs -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("kill") / "kill.toml"
    path.write_text(SCENE)
    return path


@pytest.fixture(scope="module")
def reference(scene) -> Path:
    """One uninterrupted run of the scene."""
    run = scene.parent / "reference"
    code, out, err = _finish(scene, run)
    assert code == 0, out + err
    return run


def _check_interrupted(sig: int, code: int, err: str, run: Path) -> None:
    if sig == signal.SIGINT:
        assert code == 130, err
        assert "Traceback" not in err, err
        errors = [line for line in err.splitlines() if line.startswith("mzdpd: error")]
        assert errors == [INTERRUPTED] and err.rstrip().endswith(INTERRUPTED), err
        # a clean stop removes its temporary files
        assert _leftovers(run) == [], _leftovers(run)
    else:
        assert code == -signal.SIGKILL


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_killed_in_md_ibi_and_dpd_then_rerun_equals_an_uninterrupted_run(
    scene, reference, tmp_path, sig
):
    ibi = json.loads((reference / "ibi" / "manifest.json").read_text())["summary"]
    assert ibi["iterations"] >= 2, (
        "the scene's IBI stops after one iteration, so no kill can land between two: give it "
        "a harder start (the kill point is the first iteration's checkpoint)"
    )
    run = tmp_path / "run"
    # (a) inside the MD production: after its first checkpoint
    progress = run / "md" / "work" / "progress.json"
    code, _, err = _kill_when(_start(scene, run), progress.is_file, sig, "the first MD checkpoint")
    _check_interrupted(sig, code, err, run)
    assert not (run / "md" / "manifest.json").exists(), "the kill missed the MD stage"
    step = json.loads(progress.read_text())["production_step"]
    assert 0 < step < PRODUCTION_STEPS, f"killed at MD step {step}"

    # (b) inside the IBI iterations: after the first one
    first = run / "ibi" / "iterations" / "iteration_000.npz"
    code, _, err = _kill_when(_start(scene, run), first.is_file, sig, "the first IBI iteration")
    _check_interrupted(sig, code, err, run)
    assert not (run / "ibi" / "manifest.json").exists(), "the kill missed the IBI stage"
    assert len(list(first.parent.glob("iteration_*.npz"))) < 3
    finished = _finished(run)
    assert {"md", "rdf", "bi"} <= set(finished) and "ibi" not in finished
    _assert_intact(run, finished)

    # (c) inside the DPD production: once its trajectory is being written
    dpd = run / "dpd"
    code, _, err = _kill_when(_start(scene, run), _dpd_running(dpd), sig, "the DPD production")
    _check_interrupted(sig, code, err, run)
    assert not (dpd / "manifest.json").exists(), "the kill missed the DPD stage"
    _assert_intact(run, finished)
    finished = _finished(run)
    assert {"ibi", "friction", "model"} <= set(finished) and "dpd" not in finished

    # the rerun finishes what was left, touches nothing finished, leaves no temporary file
    code, out, err = _finish(scene, run)
    assert code == 0, out + err
    assert "[ibi] done, cached" in out and "[dpd] running (incomplete" in out, out
    _assert_intact(run, finished)
    assert _leftovers(run) == []
    assert not (run / "md" / "work").exists()
    _assert_same_artifacts(reference, run)


KILLED_IN_CLEANUP = """
import os, shutil, signal, sys
from pathlib import Path

real = shutil.rmtree


def rmtree(path, *args, **kwargs):
    path = Path(path)
    if path.name == "work" and path.parent.name == "md":
        if os.environ["KILL_WHEN"] == "removing":  # one segment is gone already
            sorted(path.glob("cg.*.h5md"))[0].unlink()
        else:  # "removed": the work folder is gone, the stage's manifest not yet written
            real(path, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGKILL)
    return real(path, *args, **kwargs)


shutil.rmtree = rmtree
from mzdpd.cli import main

sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("when", ["removing", "removed"])
def test_killed_when_the_md_removes_its_work_folder(scene, reference, tmp_path, when):
    """The window after the MD's final files are written, while and after its checkpoints are
    deleted: the rerun keeps the finished MD (it ran the whole MD again, or, killed while the
    checkpoints were deleted, took the one at the last step and joined the segments left:
    250 of 300 frames)."""
    run = tmp_path / "run"
    arguments = _command(scene, run, "md")[3:]  # after "python -m mzdpd.cli"
    done = subprocess.run(
        [sys.executable, "-c", KILLED_IN_CLEANUP, *arguments],
        env={**_env(), "KILL_WHEN": when},
        capture_output=True,
    )
    assert done.returncode == -signal.SIGKILL, done.stderr[-2000:]
    assert not (run / "md" / "manifest.json").exists()
    code, out, err = _finish(scene, run, "md")
    assert code == 0, out + err
    assert "the MD had finished before the last run stopped; its outputs are kept" in out, out
    _assert_same_artifacts(reference, run, ("md",))


def interrupted_in_a_finalizer(context) -> dict:
    """A stage that gets a SIGINT while a weakref callback runs, then works on for 5 s."""

    class Box:
        pass

    def callback(_):
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):  # the KeyboardInterrupt is raised here, where Python drops it
            pass

    box = Box()
    ref = weakref.ref(box, callback)  # noqa: F841 (the callback runs when box goes)
    del box
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        pass
    (context.folder / "out.txt").write_text("not interrupted")
    return {}


def test_an_interrupt_landing_in_a_finalizer_still_stops_the_run(tmp_path, monkeypatch):
    """Python drops a KeyboardInterrupt raised in a finalizer (h5py and numba run many); the
    runner delivers it again (seen: a SIGINT in the DPD production ignored, the run went on)."""
    import tomllib

    from mzdpd.config import parse_scene
    from mzdpd.pipeline.graph import Stage, Workflow
    from mzdpd.pipeline.runner import Pipeline

    workflow = Workflow(
        name="finalizer",
        description="one stage interrupted in a finalizer",
        stages=(Stage("a", f"{__name__}:interrupted_in_a_finalizer"),),
        default_outputs=("a",),
    )
    monkeypatch.setattr(sys, "unraisablehook", lambda unraisable: None)  # quiet
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        pipeline = Pipeline(parse_scene(tomllib.loads(SCENE)), tmp_path / "run", workflow=workflow)
        started = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            pipeline.run(echo=lambda *_: None)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert time.monotonic() - started < 4.0
    assert not (tmp_path / "run" / "a" / "out.txt").exists()
    assert not (tmp_path / "run" / "a" / "manifest.json").exists()


# ---- a full disk and a read-only run folder -------------------------------------------------


def test_sigterm_stops_as_cleanly_as_sigint_and_the_rerun_equals_the_reference(
    scene, reference, tmp_path
):
    """SIGTERM (what a batch system sends at its time limit) in the DPD production: exit 143
    with one line, no temporary left, the finished stages intact; the rerun equals the
    uninterrupted run."""
    run = tmp_path / "run"
    _copy_finished(reference, run, ("md", "rdf", "bi", "ibi", "friction", "model"))
    before = _finished(run)
    dpd = run / "dpd"
    proc = _start(scene, run, until="dpd")
    code, _, err = _kill_when(proc, _dpd_running(dpd), signal.SIGTERM, "the DPD production")
    assert code == 143, err
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if line.startswith("mzdpd: error")]
    assert errors == [
        "mzdpd: error: terminated (SIGTERM); finished outputs are kept, partial ones removed"
    ], err
    assert not (dpd / "manifest.json").exists(), "the SIGTERM missed the DPD stage"
    assert _leftovers(run) == [], _leftovers(run)
    _dpd_rerun_equals_the_reference(scene, reference, run, before)


def _dpd_running(dpd: Path) -> Callable[[], bool]:
    """True once the DPD stage writes its trajectory (after the engine's equilibration)."""
    return lambda: dpd.is_dir() and any(dpd.glob(".trajectory.h5md.partial-*"))


def _dpd_rerun_equals_the_reference(scene: Path, reference: Path, run: Path, before) -> None:
    """The finished stages are intact; a rerun up to dpd touches none and its dpd equals the
    uninterrupted run's."""
    _assert_intact(run, before)
    code, out, err = _finish(scene, run, until="dpd")
    assert code == 0, out + err
    _assert_intact(run, before)
    _assert_same_artifacts(reference, run, ("dpd",))


def _copy_finished(reference: Path, run: Path, stages) -> None:
    run.mkdir(parents=True)
    for stage in stages:
        shutil.copytree(reference / stage, run / stage)


def test_a_full_disk_gives_a_clear_error_and_loses_nothing(scene, reference, tmp_path):
    """A file-size limit (RLIMIT_FSIZE: writes past it fail with EFBIG, as on a full disk, and
    it binds root too) below the size of the DPD trajectory."""
    run = tmp_path / "run"
    _copy_finished(reference, run, ("md", "rdf", "bi", "ibi", "friction", "model"))
    before = _finished(run)
    size = (reference / "dpd" / "trajectory.h5md").stat().st_size
    others = [
        p.stat().st_size
        for p in (reference / "dpd").iterdir()
        if p.name not in ("trajectory.h5md", "manifest.json")
    ]
    limit = size // 2
    assert limit > 2 * max(others)  # only the trajectory outgrows it

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    code, out, err = _finish(scene, run, until="dpd", preexec=limited)
    assert code == 2, out + err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mzdpd: error: "), err
    message = f"mzdpd: error: stage dpd: cannot write {run / 'dpd' / 'trajectory.h5md'}: "
    assert lines[0].startswith(message) and "the disk is full" in lines[0], lines[0]
    assert not (run / "dpd").exists()  # a stage that cannot resume gives its space back
    assert _leftovers(run) == [], _leftovers(run)
    # with room again, the run finishes as if nothing had happened
    _dpd_rerun_equals_the_reference(scene, reference, run, before)


def test_a_full_disk_while_the_md_joins_its_segments_keeps_the_checkpoints(
    scene, reference, tmp_path
):
    """The limit between the sizes of the final atoms.h5md and cg.h5md: the production and its
    checkpoints are done, the join into cg.h5md fails; the rerun joins again."""
    run = tmp_path / "run"
    cg, atoms = ((reference / "md" / n).stat().st_size for n in ("cg.h5md", "atoms.h5md"))
    limit = (cg + atoms) // 2
    assert atoms < limit < cg

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    code, out, err = _finish(scene, run, until="md", preexec=limited)
    assert code == 2, out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"mzdpd: error: stage md: cannot write {run / 'md' / 'cg.h5md'}")
    assert "its checkpoints are kept" in lines[0], lines[0]
    assert _leftovers(run) == [], _leftovers(run)
    code, out, err = _finish(scene, run, until="md")
    assert code == 0, out + err
    _assert_same_artifacts(reference, run, ("md",))


def _drop_file_capabilities() -> None:
    """For a root child: take CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH and CAP_FOWNER out of its
    capability bounding set (prctl PR_CAPBSET_DROP), so that after exec file modes bind it
    as they bind any user."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2, 3):
        if libc.prctl(24, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def _writable_by_child(folder: Path, preexec) -> bool:
    probe = folder / "probe"
    try:
        done = subprocess.run(
            [sys.executable, "-c", f"open({str(probe)!r}, 'w').close()"],
            preexec_fn=preexec,
            capture_output=True,
        )
    except subprocess.SubprocessError:  # prctl refused (no CAP_SETPCAP)
        return True
    finally:
        probe.unlink(missing_ok=True)
    return done.returncode == 0


@pytest.mark.parametrize("what", ["folders", "everything"])
def test_a_read_only_run_folder_gives_a_clear_error_and_loses_nothing(
    scene, reference, tmp_path, what
):
    """A run finished up to the DPD stage, asked for the validation, in a run folder made
    read-only: its folders (chmod 0o555), or its files as well (0o444; then even the log cannot
    be opened). A root child gives up the capabilities that ignore file modes."""
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    shutil.rmtree(run / "validate")
    before = _finished(run)
    preexec = _drop_file_capabilities if os.geteuid() == 0 else None
    paths = [run, *run.rglob("*")]
    if what == "folders":
        paths = [p for p in paths if p.is_dir()]
    modes = {p: p.stat().st_mode for p in paths}
    for path in paths:
        path.chmod(0o555 if path.is_dir() else 0o444)
    try:
        if _writable_by_child(run, preexec):
            pytest.skip(
                "a folder of mode 0o555 stays writable here (a root that cannot drop "
                "CAP_DAC_OVERRIDE)"
            )
        code, out, err = _finish(scene, run, preexec=preexec)
    finally:
        for path, mode in modes.items():
            path.chmod(mode)
    assert code == 2, out + err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mzdpd: error: "), err
    if what == "folders":
        assert lines[0].startswith(f"mzdpd: error: stage validate: cannot write {run}"), lines[0]
    else:
        assert lines[0].startswith(f"mzdpd: error: cannot write the run folder {run}"), lines[0]
    assert "not writable" in lines[0], lines[0]
    _assert_intact(run, before)
    assert not (run / "validate").exists()


def test_a_fresh_run_in_another_process_with_other_thread_counts_is_bit_identical(
    scene, reference, tmp_path
):
    """The README's reproducibility promise, on this machine: the same scene and seed run from
    scratch in another process, with numba on 2 threads instead of 1 (the DPD engine, the
    mapping and the estimators) and another string-hash seed, give every artifact of every
    stage bit for bit (MD included: the scene pins ``md.threads = 1`` on the CPU platform,
    the condition under which OpenMM's CPU platform sums its forces in a fixed order)."""
    run = tmp_path / "run"
    env = {**_env(numba_threads=2), "PYTHONHASHSEED": "12345"}
    done = subprocess.run(
        _command(scene, run), env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout + done.stderr
    # the JSON records its timings and the thread count it ran with: run metadata, not results
    _assert_same_artifacts(reference, run, ignore=re.compile(rf"{TIMING.pattern}|^threads$"))
