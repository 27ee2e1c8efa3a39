"""A stage's code hash covers the code its entry function can use, and nothing else.

The hash inputs are :func:`mzdpd.pipeline.code_version.code_slice` of the stage's ``run``:
the top-level definitions its entry function reaches, through the names they use and the
imports that bind them (docs/design.md §8). They are checked against a run: every mzdpd
function that executes while a stage of a small pipeline runs lies inside its slice. The
modules a slice reaches lie in :func:`~mzdpd.pipeline.code_version.import_closure`, which is
checked against the standard library's :class:`modulefinder.ModuleFinder` (bytecode, function
bodies included) and ``sys.modules`` of a fresh interpreter after importing the entry point.
Editing code a stage uses changes its hash; editing the validation of the config, the report or
anything the stage reaches only through an import it does not use, does not.
"""

from __future__ import annotations

import ast
import json
import modulefinder
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_pipeline import TINY

from mzdpd.config import WORKFLOW_NAMES
from mzdpd.pipeline.code_version import (
    PURE_DECORATORS,
    clear_caches,
    code_hash,
    code_slice,
    import_closure,
    package_root,
)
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


@pytest.fixture(scope="module")
def _pristine_copy(tmp_path_factory):
    copy = tmp_path_factory.mktemp("tree") / "mzdpd"
    shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    return copy


@pytest.fixture
def tree_copy(_pristine_copy):
    """A copy of the mzdpd source package to edit (restored after each test: the parsed
    files are kept by file version, so a test parses only what it edits)."""
    yield _pristine_copy
    for path in _pristine_copy.rglob("*.py"):
        original = ROOT / path.relative_to(_pristine_copy)
        if path.read_bytes() != original.read_bytes():
            shutil.copyfile(original, path)
    clear_caches()


def _hashes(root: Path) -> dict[str, str]:
    clear_caches()
    return {f"{w}:{stage.name}": code_hash(stage.run, root) for w, stage in _stages()}


def _changed(root: Path, edit) -> set[str]:
    before = _hashes(root)
    edit()
    after = _hashes(root)
    return {key for key in before if before[key] != after[key]}


def _insert(root: Path, relpath: str, qualname: str, text: str = "pass  # an edit") -> None:
    """Insert the statement ``text`` into the body of the definition ``qualname`` (``Class``,
    ``function`` or ``Class.method``) of the module at ``relpath``, after its docstring."""
    path = root / relpath
    source = path.read_text()
    node: ast.AST = ast.parse(source)
    for part in qualname.split("."):
        node = next(
            n
            for n in node.body  # type: ignore[attr-defined]
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)
            and n.name == part
        )
    body = node.body  # type: ignore[attr-defined]
    docstring = isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
    first = body[1] if docstring and len(body) > 1 else body[0]
    line = min([first.lineno, *(d.lineno for d in getattr(first, "decorator_list", ()))])
    lines = source.splitlines(keepends=True)
    lines.insert(line - 1, " " * first.col_offset + text + "\n")
    path.write_text("".join(lines))


EXPENSIVE = ("md", "rdf", "fm", "friction", "model")


@pytest.mark.parametrize(
    ("relpath", "qualname"),
    [
        ("kernels/mapping.py", "bead_pair_forces"),  # the bead pair forces F_IJ of the mapping
        ("mapping/mapper.py", "Mapper.map_frame"),
        ("md/run.py", "run_md"),
        ("md/systems.py", "build_star_melt"),
        ("analysis/statistics.py", "blocking_average"),  # the MD pressure and its error
        ("pipeline/md_scene.py", "run_md_into"),
        ("units.py", None),
    ],
)
def test_editing_code_the_md_stage_uses_reruns_it(tree_copy, relpath, qualname):
    def edit():
        if qualname is None:
            path = tree_copy / relpath
            path.write_text(path.read_text().replace("K = ", "K = 1.0 * ", 1))  # k_B
        else:
            _insert(tree_copy, relpath, qualname)

    changed = _changed(tree_copy, edit)
    for w in ("mzdpd", "static", "md"):
        assert f"{w}:md" in changed


@pytest.mark.parametrize(
    ("relpath", "qualname", "text"),
    [
        # the validation of the config: what it accepts, rejects or fills in is in the slices
        ("config/schema.py", "MdTable._system_table", None),
        ("config/schema.py", "Scene._cross_checks", None),
        ("config/schema.py", "DpdTable", "new_key: int = 1"),  # a new key, with its default
        ("config/loader.py", "parse_scene", None),
        # the report and the validation
        ("validation/figures.py", "rdf_figure", None),
        ("validation/report.py", "rows_table", None),
        ("validation/verdict.py", None, None),
        ("pipeline/stages/report.py", "run", None),
        ("pipeline/stages/run_report.py", "md_run_report", None),
        ("pipeline/stages/validate.py", "run", None),
        ("analysis/compressibility.py", "isothermal_compressibility", None),
        # what only the exporters use
        ("export/lammps/input_script.py", None, None),
    ],
)
def test_editing_validation_or_report_code_reruns_none_of_the_expensive_stages(
    tree_copy, relpath, qualname, text
):
    def edit():
        if qualname is None:  # every definition of the module
            source = (tree_copy / relpath).read_text()
            for node in ast.parse(source).body:
                if isinstance(node, ast.FunctionDef | ast.ClassDef):
                    _insert(tree_copy, relpath, node.name)
        else:
            _insert(tree_copy, relpath, qualname, *([text] if text else []))

    changed = _changed(tree_copy, edit)
    for w in ("mzdpd", "static", "md", "from_trajectory"):
        for stage in (*EXPENSIVE, "map", "bi", "ibi", "potential"):
            assert f"{w}:{stage}" not in changed, (relpath, qualname)


def test_an_edit_the_report_uses_reruns_the_report(tree_copy):
    """The other direction of the test above: the same kind of edit does rerun a stage that
    uses the code."""
    changed = _changed(tree_copy, lambda: _insert(tree_copy, "validation/figures.py", "rdf_figure"))
    assert "mzdpd:report" in changed and "mzdpd:md" not in changed


def test_a_derived_quantity_of_the_scene_is_in_every_stage_hash(tree_copy):
    """Stages read the scene's values through its properties (``system.kT`` from a
    temperature): the code deriving them is part of every slice."""
    changed = _changed(tree_copy, lambda: _insert(tree_copy, "config/schema.py", "SystemTable.kT"))
    assert changed == set(_hashes(tree_copy))


def test_editing_one_estimator_stage_reruns_only_the_stages_using_it(tree_copy):
    """rdf, bi, fm, ibi and friction run from one module: each hashes the part it uses."""
    changed = _changed(
        tree_copy, lambda: _insert(tree_copy, "pipeline/stages/estimate.py", "run_ibi")
    )
    assert "mzdpd:ibi" in changed
    for stage in ("md", "rdf", "bi", "fm", "friction", "model", "dpd"):
        assert f"mzdpd:{stage}" not in changed
    changed = _changed(tree_copy, lambda: _insert(tree_copy, "estimators/rdf.py", "rdf_from_h5md"))
    assert "mzdpd:rdf" in changed  # bi reads the rdf stage's file: its input key reruns it
    assert not {"mzdpd:md", "mzdpd:fm", "mzdpd:friction"} & changed


def test_editing_the_memory_modes_reruns_the_stages_using_them_only(tree_copy):
    changed = _changed(
        tree_copy, lambda: _insert(tree_copy, "model/memory_modes.py", "PairMemoryModes")
    )
    assert {"mzdpd:dpd", "mzdpd:model", "mzdpd:friction"} <= changed
    for stage in ("md", "rdf", "bi", "fm"):
        assert f"mzdpd:{stage}" not in changed


def test_editing_the_lammps_exporter_reruns_only_the_stages_that_use_it(tree_copy):
    exporter = tree_copy / "export" / "lammps" / "input_script.py"
    module = "mzdpd." + ".".join(exporter.relative_to(tree_copy).with_suffix("").parts)
    users = {
        f"{w}:{stage.name}" for w, stage in _stages() if module in code_slice(stage.run, tree_copy)
    }
    changed = _changed(tree_copy, lambda: exporter.write_text(exporter.read_text() + "\nX = 1\n"))
    assert changed == users == set()  # the stages never export: `mzdpd export` does


def test_the_hash_does_not_depend_on_the_tree_location(tree_copy):
    assert _hashes(tree_copy) == _hashes(ROOT)


@pytest.mark.parametrize("stage", ["md", "map"])
def test_the_md_and_map_stages_do_not_hash_the_later_layers(stage):
    """The MD stage is the expensive one: its code hash must cover the MD, mapping and what
    they use, never the estimators, engine, validation or exporters that read its outputs
    (through the shared stage helpers it once did, and an edit of an estimator reran a
    12-minute MD), nor the analysis it does not use."""
    hashed = code_slice(f"mzdpd.pipeline.stages.{stage}:run")
    later = ("estimators", "dpd", "model", "validation", "export", "workflows")
    leaked = sorted(m for m in hashed if m.split(".")[1:2] and m.split(".")[1] in later)
    assert not leaked, leaked
    assert not {"mzdpd.analysis.rdf", "mzdpd.config.loader"} & set(hashed)
    if stage == "md":
        assert "mzdpd.md.run" in hashed and "mzdpd.kernels.mapping" in hashed


# --------------------------------------------------------------------------------------------
# The slice against a run


_ALLOWED_STATEMENTS = {
    # (module, first line of the statement): statements at a module's top level that are not
    # definitions, imports or assignments to names; each binds only names of its own module
    ("mzdpd", "try"),  # __version__ from the installed distribution
    ("mzdpd.cli", "if"),  # if __name__ == "__main__"
    # os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE"): how numba's threads wait at a
    # barrier (speed only, no result changes); it binds no name of any module
    ("mzdpd", "expr"),
}


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(("mzdpd", *parts[: -1 if parts[-1] == "__init__" else None]))
        yield name, path


def test_importing_a_module_binds_only_its_own_names():
    """The slice leaves out the definitions nothing uses, and the modules imported only for
    names nothing uses: sound only if importing a module changes nothing but its own names.
    So at every module's top level: definitions (decorated only by decorators that register
    nothing), imports and assignments to names; no ``globals()``, ``eval`` or ``exec``."""
    problems = []
    for name, path in _modules():
        tree = ast.parse(path.read_text())
        for node in tree.body:
            where = f"{path.relative_to(ROOT.parent)}:{node.lineno}"
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                for decorator in node.decorator_list:
                    target = decorator.func if isinstance(decorator, ast.Call) else decorator
                    if ast.unparse(target) not in PURE_DECORATORS:
                        problems.append(f"{where}: decorator {ast.unparse(target)}")
                continue
            if isinstance(node, ast.Import | ast.ImportFrom):
                continue
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
                continue
            if isinstance(node, ast.Assign | ast.AnnAssign):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                flat = [e for t in targets for e in (t.elts if isinstance(t, ast.Tuple) else [t])]
                if all(isinstance(t, ast.Name) for t in flat):
                    continue
            if isinstance(node, ast.AugAssign) and ast.unparse(node.target) == "__all__":
                continue
            if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING":
                continue
            kind = type(node).__name__.lower()
            if (name, kind) not in _ALLOWED_STATEMENTS:
                problems.append(f"{where}: {ast.unparse(node).splitlines()[0]}")
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                if node.func.id in ("globals", "vars", "eval", "exec", "__import__"):
                    problems.append(
                        f"{path.relative_to(ROOT.parent)}:{node.lineno}: {node.func.id}"
                    )
    assert not problems, problems


TRACE = """
import inspect, json, sys, threading
from mzdpd.pipeline import graph
from mzdpd.pipeline.code_version import package_root

root = str(package_root())
current = [None]
seen = {}

def hook(frame, event, arg):
    if event == "call" and current[0] is not None:
        code = frame.f_code
        if code.co_flags & inspect.CO_OPTIMIZED and code.co_filename.startswith(root):
            seen[current[0]].add((code.co_filename, code.co_firstlineno, code.co_name))

original = graph.Stage.function

def function(self):
    run = original(self)
    def traced(context):
        current[0] = self.run
        seen.setdefault(self.run, set())
        try:
            return run(context)
        finally:
            current[0] = None
    return traced

graph.Stage.function = function
from numba.core import dispatcher

def unprofiled(method):
    # numba's compiler is Python: profiled, a cold cache takes many times as long
    def call(self, *args, **kws):
        sys.setprofile(None)
        try:
            return method(self, *args, **kws)
        finally:
            sys.setprofile(hook)
    return call

for cls, name in ((dispatcher._DispatcherBase, "_compile_for_args"),
                  (dispatcher.Dispatcher, "compile")):
    setattr(cls, name, unprofiled(getattr(cls, name)))
from mzdpd.cli import main

threading.setprofile(hook)
sys.setprofile(hook)
code = main(["run", sys.argv[1], "--out", sys.argv[2], "--quiet"])
sys.setprofile(None)
json.dump({k: sorted(v) for k, v in seen.items()}, open(sys.argv[3], "w"))
sys.exit(code)
"""

#: Functions a stage runs that are not its own code: the StageContext the runner hands it (its
#: folder, its inputs' folders, log and progress) and the CLI's echo and warning display.
_MACHINERY = ("mzdpd.pipeline.runner", "mzdpd.cli")


@pytest.fixture(scope="module")
def traced_run(tmp_path_factory):
    """The functions (file, first line, name) each stage of the tiny mzdpd pipeline of
    tests/test_pipeline.py ran, from a profile hook on every Python call of a fresh process
    (about 6 minutes on a loaded 2-core machine)."""
    folder = tmp_path_factory.mktemp("traced")
    # fm among the compared routes, so the fm stage runs too
    scene = TINY.replace('compare = ["ibi"]', 'compare = ["ibi", "fm"]')
    assert scene != TINY
    (folder / "tiny.toml").write_text(scene)
    (folder / "trace.py").write_text(TRACE)
    done = subprocess.run(
        [
            sys.executable,
            str(folder / "trace.py"),
            str(folder / "tiny.toml"),
            str(folder / "run"),
            str(folder / "trace.json"),
        ],
        capture_output=True,
        text=True,
        timeout=1800,
        env={**os.environ, "PYTHONHASHSEED": "0"},
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((folder / "trace.json").read_text())


def _module_of(filename: str) -> str:
    parts = Path(filename).resolve().relative_to(ROOT).with_suffix("").parts
    return ".".join(("mzdpd", *parts[: -1 if parts[-1] == "__init__" else None]))


def _outside(trace: dict, slice_of) -> dict[str, list[str]]:
    """Per stage, the functions it ran that lie outside its slice."""
    out = {}
    for run, functions in trace.items():
        hashed = slice_of(run)
        outside = []
        for filename, line, name in functions:
            module = _module_of(filename)
            if module in _MACHINERY:
                continue
            if not any(first <= line <= last for first, last in hashed.get(module, ())):
                outside.append(f"{module}:{line} {name}")
        if outside:
            out[run] = outside
    return out


def test_every_function_a_stage_runs_is_in_its_code_hash(traced_run):
    ran = set(traced_run)
    # every stage of the workflow but the time-step choice (the tiny scene gives dpd.dt)
    assert ran == {s.run for s in load_workflow("mzdpd").stages if s.name != "timestep"}
    assert _outside(traced_run, code_slice) == {}


def test_the_run_check_fails_when_a_definition_is_left_out(traced_run):
    run = "mzdpd.pipeline.stages.md:run"
    ran = {(_module_of(f), line) for f, line, _ in traced_run[run]}
    module = "mzdpd.analysis.statistics"
    full = code_slice(run)
    line = min(line for m, line in ran if m == module)  # a function the MD stage ran
    dropped = next(r for r in full[module] if r[0] <= line <= r[1])

    def without(name):
        hashed = dict(code_slice(name))
        if name == run:
            hashed[module] = tuple(r for r in hashed[module] if r != dropped)
        return hashed

    assert list(_outside(traced_run, without)) == [run]
