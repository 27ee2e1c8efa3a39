"""Run a scene's workflow: cache keys, manifests, reruns of what changed (docs/design.md §8).

Each stage works in ``<run>/<stage>/``. Its cache key is the SHA-256 of the stage name and
code version, the mzdpd version, the config values the stage reads and the keys of its inputs.
The stage's ``manifest.json`` is written last, atomically, and names the key, the config
values, the inputs' keys, the output files (size, and SHA-256 for files under 256 MB), the wall
and CPU time and the stage's summary. A stage is

* **done** when its manifest holds the current key (and its files are there): it is skipped;
* **stale** when its manifest holds another key: the folder is emptied and the stage rerun;
* **incomplete** when the folder has no manifest (a crash or Ctrl-C): it is rerun from an
  empty folder, or, for resumable stages whose ``.in_progress.json`` holds the current key,
  continued (MD checkpoints, IBI iterations);
* **missing** when there is no folder.

Nothing downstream ever reads a folder without a manifest, so a half-written artifact is never
trusted. Every output is written under a temporary name and renamed when complete
(:mod:`mzdpd.io.atomic`); the temporaries a killed run leaves are removed before a resumable
stage continues and never enter a manifest. A stage that cannot write (a full disk, a
read-only folder) stops the run with an :class:`~mzdpd.io.errors.OutputError` naming the path;
its temporaries are removed, the stage stays incomplete and the finished stages are untouched.
Every run appends to ``<run>/mzdpd.log``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mzdpd import __version__
from mzdpd.config.errors import ConfigError
from mzdpd.io.atomic import (
    abandon_h5_temporaries,
    atomic_write_json,
    finite_or_none,
    is_temporary,
    remove_temporaries,
    write_errno,
    write_failure,
)
from mzdpd.io.errors import OutputError
from mzdpd.pipeline.code_version import code_hash
from mzdpd.pipeline.graph import (
    Stage,
    Workflow,
    config_value,
    library_versions,
    load_workflow,
)

MANIFEST = "manifest.json"
IN_PROGRESS = ".in_progress.json"
LOG_FILE = "mzdpd.log"
HASH_LIMIT = 256 * 2**20

log = logging.getLogger("mzdpd.pipeline")


@dataclass
class StageContext:
    """What a stage function gets: its folder (empty, or its own earlier partial work if
    resumable), the scene, the folders of its finished inputs and the run's settings."""

    stage: Stage
    folder: Path
    scene: Any
    run_dir: Path
    inputs: dict[str, Path]
    progress: bool
    log: Callable[[str], None]
    manifests: dict[str, dict[str, Any]] = field(default_factory=dict)

    def input(self, *names: str) -> Path:
        """The folder of the first of ``names`` that is an input of this stage."""
        for name in names:
            if name in self.inputs:
                return self.inputs[name]
        raise KeyError(f"stage {self.stage.name} has none of the inputs {names}")

    def input_summary(self, name: str) -> dict[str, Any]:
        return self.manifests[name].get("summary", {})


@dataclass(frozen=True)
class StageStatus:
    name: str
    state: str  # done | stale | incomplete | missing
    reason: str
    key: str

    def line(self) -> str:
        text = f"{self.name:<10} {self.state}"
        return f"{text}  ({self.reason})" if self.reason else text


def stage_key(stage: Stage, scene, input_keys: dict[str, str]) -> tuple[str, dict[str, Any]]:
    """The cache key of ``stage`` and the record it is the hash of."""
    record = {
        "stage": stage.name,
        "stage_version": stage.version,
        "mzdpd_version": __version__,
        "config": {path: config_value(scene, path) for path in stage.config},
        "inputs": dict(sorted(input_keys.items())),
        "code": code_hash(stage.run),
        "libraries": library_versions(tuple(stage.libraries)),
    }
    text = json.dumps(record, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest(), record


def read_manifest(folder: Path) -> dict[str, Any] | None:
    path = folder / MANIFEST
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _file_record(path: Path) -> dict[str, Any]:
    size = path.stat().st_size
    out: dict[str, Any] = {"size": size}
    if size <= HASH_LIMIT:
        h = hashlib.sha256()
        with path.open("rb") as f:
            for chunk in iter(lambda: f.read(2**20), b""):
                h.update(chunk)
        out["sha256"] = h.hexdigest()
    return out


def _files_intact(folder: Path, manifest: dict[str, Any]) -> str:
    """'' if every file the manifest lists is there with its size, else what is wrong."""
    for name, record in manifest.get("files", {}).items():
        path = folder / name
        if not path.is_file():
            return f"{name} is missing"
        if path.stat().st_size != record.get("size"):
            return f"{name} has changed size"
    return ""


def _diff(old: Any, new: Any, prefix: str) -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            out += _diff(old.get(k), new.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    return [] if old == new else [f"{prefix}: {json.dumps(old)} -> {json.dumps(new)}"]


def _stale_reason(manifest: dict[str, Any], record: dict[str, Any]) -> str:
    old = manifest.get("key_record", {})
    reasons = _diff(old.get("config", {}), record["config"], "")
    for name in sorted(set(old.get("inputs", {})) | set(record["inputs"])):
        if old.get("inputs", {}).get(name) != record["inputs"].get(name):
            reasons.append(f"input {name} changed")
    for item in ("stage_version", "mzdpd_version", "libraries"):
        if old.get(item) != record[item]:
            reasons.append(f"{item} {old.get(item)} -> {record[item]}")
    if old.get("code") != record["code"]:
        reasons.append("the stage's code changed")
    return "; ".join(reasons) or "key changed"


class Pipeline:
    """The stages a scene needs, with their keys and states, in ``run_dir``."""

    def __init__(
        self,
        scene,
        run_dir: Path,
        *,
        until: str | None = None,
        workflow: Workflow | None = None,
    ) -> None:
        self.scene = scene
        self.run_dir = Path(run_dir)
        self.workflow = workflow or load_workflow(scene.scene.workflow)
        outputs = tuple(scene.scene.outputs or self.workflow.default_outputs)
        for name in outputs:
            if name not in self.workflow.stage_names:
                raise ConfigError(
                    f"{scene.source}: scene.outputs: {name!r} is not a stage of workflow "
                    f"{self.workflow.name!r}; its stages: {', '.join(self.workflow.stage_names)}"
                )
        if until is not None:
            self.workflow.stage(until)
            outputs = (until,)
        self.stages = self.workflow.needed(scene, outputs)
        self.keys: dict[str, str] = {}
        self.records: dict[str, dict[str, Any]] = {}
        for stage in self.stages:
            inputs = {name: self.keys[name] for name in stage.inputs(scene)}
            self.keys[stage.name], self.records[stage.name] = stage_key(stage, scene, inputs)

    def status(self) -> list[StageStatus]:
        out = []
        for stage in self.stages:
            folder = self.run_dir / stage.name
            key = self.keys[stage.name]
            manifest = read_manifest(folder)
            if manifest is not None:
                if manifest.get("key") == key:
                    broken = _files_intact(folder, manifest)
                    if broken:
                        out.append(StageStatus(stage.name, "stale", broken, key))
                    else:
                        out.append(StageStatus(stage.name, "done", "", key))
                else:
                    reason = _stale_reason(manifest, self.records[stage.name])
                    out.append(StageStatus(stage.name, "stale", reason, key))
            elif folder.exists():
                out.append(StageStatus(stage.name, "incomplete", "no manifest", key))
            else:
                out.append(StageStatus(stage.name, "missing", "", key))
        return out

    def run(
        self,
        *,
        force: tuple[str, ...] = (),
        progress: bool = False,
        echo: Callable[[str], None] = print,
    ) -> list[dict[str, Any]]:
        """Run what is not done; returns one row per stage (name, action, seconds, summary)."""
        for name in force:
            self.workflow.stage(name)
        forced = self.workflow.descendants(self.scene, set(force), self.stages)
        handler = _open_log(self.run_dir)
        try:
            lock = _lock_run_folder(self.run_dir)
        except BaseException:
            handler.close()
            raise
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
        root = logging.getLogger("mzdpd")
        root.addHandler(handler)
        previous_level = root.level
        root.setLevel(logging.INFO)

        def say(message: str) -> None:
            log.info(message)
            echo(message)

        rows: list[dict[str, Any]] = []
        manifests: dict[str, dict[str, Any]] = {}
        previous_hook = sys.unraisablehook
        sys.unraisablehook = _redeliver_interrupts(previous_hook)
        try:
            say(
                f"mzdpd {__version__}: scene {self.scene.scene.name} ({self.scene.source}), "
                f"workflow {self.workflow.name}, run folder {self.run_dir}"
            )
            for status in self.status():
                stage = self.workflow.stage(status.name)
                folder = self.run_dir / stage.name
                if status.state == "done" and stage.name not in forced:
                    manifests[stage.name] = read_manifest(folder) or {}
                    rows.append({"stage": stage.name, "action": "cached", "seconds": 0.0})
                    say(f"[{stage.name}] done, cached")
                    continue
                why = "forced" if stage.name in forced else status.state
                if status.reason:
                    why += f": {status.reason}"
                say(f"[{stage.name}] running ({why})")
                manifests[stage.name] = self._run_stage(stage, folder, manifests, progress, say)
                seconds = manifests[stage.name]["wall_seconds"]
                rows.append({"stage": stage.name, "action": "ran", "seconds": seconds})
                say(f"[{stage.name}] finished in {seconds:.1f} s")
            for row in rows:
                row["summary"] = manifests[row["stage"]].get("summary", {})
            return rows
        finally:
            sys.unraisablehook = previous_hook
            root.removeHandler(handler)
            root.setLevel(previous_level)
            handler.close()
            lock.close()  # releases the lock (so does the end of the process, even a SIGKILL)

    def _run_stage(
        self,
        stage: Stage,
        folder: Path,
        manifests: dict[str, dict[str, Any]],
        progress: bool,
        say: Callable[[str], None],
    ) -> dict[str, Any]:
        try:
            return self._run_stage_in(stage, folder, manifests, progress, say)
        except (OSError, RuntimeError) as exc:
            reason = write_failure(exc)
            if reason is None:
                remove_temporaries(folder)
                raise
            abandon_h5_temporaries(folder)
            remove_temporaries(folder)
            if stage.resumable:
                kept = "its checkpoints are kept for the next run"
            else:  # nothing in it would be used again: give the space back
                shutil.rmtree(folder, ignore_errors=True)
                kept = "nothing of it was kept"
            code = write_errno(exc)
            todo = "free some space" if "full" in reason else "make the run folder writable"
            raise OutputError(
                f"stage {stage.name}: cannot write {_failed_file(exc) or folder}: {reason} "
                f"({os.strerror(code)}); the stage is not finished ({kept}) and every finished "
                f"stage is intact: {todo} (or choose another --out) and run again"
            ) from exc
        except OutputError as exc:
            remove_temporaries(folder)
            raise OutputError(f"stage {stage.name}: {exc}") from exc
        except BaseException:
            # an interrupt or an error: the writers discarded their temporaries, this catches
            # any that fell between two calls; the stage stays incomplete
            remove_temporaries(folder)
            raise

    def _run_stage_in(
        self,
        stage: Stage,
        folder: Path,
        manifests: dict[str, dict[str, Any]],
        progress: bool,
        say: Callable[[str], None],
    ) -> dict[str, Any]:
        key = self.keys[stage.name]
        keep = False
        if stage.resumable and read_manifest(folder) is None:
            try:
                keep = json.loads((folder / IN_PROGRESS).read_text()).get("key") == key
            except (OSError, json.JSONDecodeError):
                keep = False
        if folder.exists() and not keep:
            # the manifest first: a folder half deleted (an interrupt) is never taken as done
            (folder / MANIFEST).unlink(missing_ok=True)
            shutil.rmtree(folder)
        elif keep:
            # what a killed run was writing when it stopped: never part of the continued work
            for path in remove_temporaries(folder):
                log.info(f"[{stage.name}] removed {path.relative_to(folder)} of a killed run")
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_json(folder / IN_PROGRESS, {"key": key, "started": time.time()})
        inputs = {name: self.run_dir / name for name in stage.inputs(self.scene)}
        context = StageContext(
            stage=stage,
            folder=folder,
            scene=self.scene,
            run_dir=self.run_dir,
            inputs=inputs,
            progress=progress,
            log=lambda message, _n=stage.name: say(f"[{_n}] {message}"),
            manifests={name: manifests[name] for name in inputs},
        )
        wall0, cpu0 = time.perf_counter(), time.process_time()
        summary = stage.function()(context) or {}
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        remove_temporaries(folder)  # the stage is done: nothing of it is still being written
        files = {
            p.relative_to(folder).as_posix(): _file_record(p)
            for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name not in (MANIFEST, IN_PROGRESS) and not is_temporary(p)
        }
        manifest = {
            "stage": stage.name,
            "key": key,
            "key_record": self.records[stage.name],
            "mzdpd_version": __version__,
            "python": sys.version.split()[0],
            "scene": str(self.scene.source),
            "seed": self.scene.scene.seed,
            "wall_seconds": wall,
            "cpu_seconds": cpu,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "files": files,
            "summary": summary,
        }
        atomic_write_json(folder / MANIFEST, finite_or_none(manifest))
        os.unlink(folder / IN_PROGRESS)
        return manifest


def _redeliver_interrupts(previous: Callable[[Any], None]) -> Callable[[Any], None]:
    """An ``sys.unraisablehook`` for the run: a Ctrl-C (SIGINT) that lands while Python runs a
    finalizer (a weakref callback, a ``__del__``: h5py and numba run many) raises its
    KeyboardInterrupt there, where Python prints and drops it, and the run went on (seen in the
    DPD production). The interrupt is delivered again, to the code the finalizer interrupted,
    from a thread a moment later (delivered at once, it would land in this hook)."""

    def hook(unraisable: Any) -> None:
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
            import _thread
            import threading

            from mzdpd.interrupts import signal_of

            signum = signal_of(unraisable.exc_type)  # a SIGTERM is delivered again as one
            again = threading.Timer(0.01, _thread.interrupt_main, args=(signum,))
            again.daemon = True
            again.start()
            return
        previous(unraisable)

    return hook


def _failed_file(exc: BaseException) -> str | None:
    """The file a failed write was for: the OSError's, or the one HDF5 names in its message;
    a temporary is given by its final name."""
    name = getattr(exc, "filename", None)
    if not name:
        match = re.search(r"filename = '([^']+)'", str(exc))
        name = match.group(1) if match else None
    if not name:
        return None
    path = Path(os.fsdecode(name))
    if is_temporary(path):
        path = path.with_name(re.sub(r"\.(partial|probe|old)-\d+-[0-9a-f]+$", "", path.name[1:]))
    return str(path)


class _RunLog(logging.FileHandler):
    """The run's log file; a write that fails (a full disk) is dropped, not printed with a
    traceback: the run's own error says what went wrong."""

    def handleError(self, record: logging.LogRecord) -> None:
        pass


LOCK_FILE = ".mzdpd.lock"


def _lock_run_folder(run_dir: Path):
    """Hold an exclusive lock on the run folder while this run works in it: two runs in one
    folder would write the same stage files at once. The lock (``flock`` on ``.mzdpd.lock``,
    which names the holder's pid) goes with the process, however it ends; a second run is
    refused with an OutputError naming the holder."""
    import fcntl

    path = run_dir / LOCK_FILE
    try:
        fh = open(path, "a+")  # held open (and locked) for the whole run
    except OSError as exc:
        raise OutputError(
            f"cannot write the run folder {run_dir} (its lock {path.name}): "
            f"{exc.strerror or exc}; nothing was run: make it writable or choose another --out"
        ) from exc
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        holder = fh.read().strip() or "a process"
        fh.close()
        raise OutputError(
            f"{run_dir}: another mzdpd run ({holder}) is working in this run folder; nothing "
            "was run: wait for it to finish, or choose another --out"
        ) from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"pid {os.getpid()}\n")
    fh.flush()
    return fh


def _open_log(run_dir: Path) -> logging.Handler:
    """Create the run folder and open its log; an OutputError if either is impossible."""
    path = run_dir / LOG_FILE
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        return _RunLog(path)
    except OSError as exc:
        reason = write_failure(exc) or "it cannot be created or written"
        raise OutputError(
            f"cannot write the run folder {run_dir} (its log {path.name}): {reason} "
            f"({os.strerror(exc.errno) if exc.errno else exc}); nothing was run: make it "
            "writable or choose another --out"
        ) from exc
