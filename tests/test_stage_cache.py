"""A stage's code hash covers every mzdpd module its entry point can import, and nothing else.

The hash inputs (:func:`mzdpd.pipeline.code_version.import_closure`, an ``ast`` walk) are
checked against two independent views of what the entry point imports: the standard library's
:class:`modulefinder.ModuleFinder` (bytecode, function bodies included) and ``sys.modules`` of
a fresh interpreter after importing the entry point.
"""

from __future__ import annotations

import json
import modulefinder
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mzdpd.config import WORKFLOW_NAMES
from mzdpd.pipeline.code_version import clear_caches, code_hash, import_closure, package_root
from mzdpd.pipeline.graph import load_workflow

WORKFLOWS = WORKFLOW_NAMES
ROOT = package_root()


def _stages():
    return [(w, stage) for w in WORKFLOWS for stage in load_workflow(w).stages]


ENTRY_MODULES = sorted({stage.module for _, stage in _stages()})


class _MzdpdFinder(modulefinder.ModuleFinder):
    """A ModuleFinder that follows imports only inside the mzdpd package."""

    def find_module(self, name, path, parent=None):
        full = f"{parent.__name__}.{name}" if parent else name
        if name != "__init__" and full.split(".")[0] != "mzdpd":
            raise ImportError(full)
        return super().find_module(name, path, parent)


def _modulefinder_view(entry: str) -> set[str]:
    finder = _MzdpdFinder(path=[str(ROOT.parent)])
    finder.import_hook(entry)
    return {name for name in finder.modules if name.split(".")[0] == "mzdpd"}


def _missing(entry: str) -> set[str]:
    """Modules ModuleFinder sees the entry point import that are not among its hash inputs."""
    return _modulefinder_view(entry) - set(import_closure(entry))


@pytest.mark.parametrize("entry", ENTRY_MODULES)
def test_every_module_an_entry_point_imports_is_hashed(entry):
    assert _missing(entry) == set()
    assert entry in import_closure(entry)


def test_the_check_fails_when_a_module_is_left_out(monkeypatch):
    entry = "mzdpd.pipeline.stages.md"
    full = import_closure(entry)
    dropped = "mzdpd.kernels.mapping"
    assert dropped in full  # the MD stage's mapping evaluates the mapped pair forces

    def without(name, root=None):
        return {k: v for k, v in full.items() if k != dropped}

    monkeypatch.setitem(globals(), "import_closure", without)
    assert _missing(entry) == {dropped}


def test_hash_inputs_cover_what_a_fresh_interpreter_imports():
    script = (
        "import importlib, json, sys\n"
        "importlib.import_module(sys.argv[1])\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] == 'mzdpd')))\n"
    )
    for entry in ENTRY_MODULES:
        done = subprocess.run(
            [sys.executable, "-c", script, entry], capture_output=True, text=True, timeout=600
        )
        assert done.returncode == 0, done.stderr[-2000:]
        loaded = set(json.loads(done.stdout))
        assert loaded - set(import_closure(entry)) == set(), entry


@pytest.fixture
def tree_copy(tmp_path):
    """A copy of the mzdpd source package to edit."""
    copy = tmp_path / "mzdpd"
    shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    yield copy
    clear_caches()


def _hashes(root: Path) -> dict[str, str]:
    clear_caches()
    return {f"{w}:{stage.name}": code_hash(stage.module, root) for w, stage in _stages()}


def _edit(path: Path) -> None:
    path.write_text(path.read_text() + "\n# an edit\n")


def test_editing_the_lammps_exporter_reruns_only_the_stages_that_import_it(tree_copy):
    exporter = tree_copy / "export" / "lammps" / "input_script.py"
    module = "mzdpd." + ".".join(exporter.relative_to(tree_copy).with_suffix("").parts)
    before = _hashes(tree_copy)
    importers = {
        key
        for key, (w, stage) in zip(before, _stages(), strict=True)
        if module in import_closure(stage.module, tree_copy)
    }
    _edit(exporter)
    after = _hashes(tree_copy)
    changed = {key for key in before if before[key] != after[key]}
    assert changed == importers
    for w in ("mzdpd", "static", "md"):
        assert f"{w}:md" not in changed
    assert "from_trajectory:map" not in changed


def test_editing_the_pair_force_kernels_reruns_the_md_stage(tree_copy):
    before = _hashes(tree_copy)
    _edit(tree_copy / "kernels" / "mapping.py")  # the bead pair forces F_IJ of the mapping
    after = _hashes(tree_copy)
    for w in ("mzdpd", "static", "md"):
        assert before[f"{w}:md"] != after[f"{w}:md"]


def test_the_hash_does_not_depend_on_the_tree_location(tree_copy):
    assert _hashes(tree_copy) == _hashes(ROOT)


@pytest.mark.parametrize("stage", ["md", "map"])
def test_the_md_and_map_stages_do_not_hash_the_later_layers(stage):
    """The MD stage is the expensive one: its code hash must cover the MD, mapping and what
    they import, never the estimators, engine, validation or exporters that read its outputs
    (through the shared stage helpers it once did, and an edit of an estimator reran a
    12-minute MD)."""
    closure = import_closure(f"mzdpd.pipeline.stages.{stage}")
    later = ("estimators", "dpd", "model", "validation", "export", "workflows")
    leaked = sorted(m for m in closure if m.split(".")[1:2] and m.split(".")[1] in later)
    assert not leaked, leaked
    if stage == "md":
        assert "mzdpd.md.run" in closure and "mzdpd.kernels.mapping" in closure
