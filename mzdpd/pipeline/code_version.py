"""A stage's code version: a hash of the mzdpd code its entry function can use (docs/design.md §8).

A stage's cache key holds the SHA-256 of the source of the code its ``run`` function needs, so
a fix there reruns the stage and a change anywhere else does not. The code is found
statically, by parsing the source with :mod:`ast` (nothing is imported, so the result is the
same whatever else the process has loaded):

* :func:`import_closure`: every module importing an entry point's module can run (each
  ``import`` and ``from ... import``, in function bodies too, followed transitively within the
  ``mzdpd`` package, with the parent packages whose ``__init__`` an import runs);
* :func:`code_slice`: the part of that closure the entry *function* can use, per top-level
  definition: the definitions its names lead to, through the imports binding them, and the
  scene schema's derived quantities; :func:`code_hash` hashes its source lines.

So importing a module for a type name or through a package's re-exports does not make a stage
depend on the rest of it, and the stages sharing a module (``rdf``, ``bi``, ``fm``, ``ibi``,
``friction`` and ``model`` in :mod:`mzdpd.pipeline.stages.estimate`) each hash their own part.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
from dataclasses import dataclass
from pathlib import Path

PACKAGE = "mzdpd"


def package_root() -> Path:
    """The folder of the installed (or source) ``mzdpd`` package."""
    spec = importlib.util.find_spec(PACKAGE)
    assert spec is not None and spec.origin is not None
    return Path(spec.origin).resolve().parent


def _candidates(name: str, root: Path) -> list[Path]:
    """Where module ``name`` of the ``mzdpd`` namespace may be under ``root`` (the package
    folder): ``mzdpd.workflows`` is the top-level ``workflows/`` folder of a source tree."""
    parts = name.split(".")[1:]
    bases = [root]
    if parts[:1] == ["workflows"]:
        bases = [root.parent / "workflows", root / "workflows"]
        parts = parts[1:]
    out = []
    for base in bases:
        here = base.joinpath(*parts)
        out += [here / "__init__.py", here.with_suffix(".py")] if parts else [here / "__init__.py"]
    return out


@functools.cache
def module_file(name: str, root: Path) -> Path | None:
    """The source file of mzdpd module ``name`` under ``root``, or None if there is none."""
    return next((p for p in _candidates(name, root) if p.is_file()), None)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


#: The fields that hold statement lists (a match statement's cases hold them in turn): an
#: import is a statement, so only these need walking, not the expressions that make up most of
#: a syntax tree (walking every node cost ~0.5 CPU-s of each run's cache keys).
_STATEMENT_FIELDS = ("body", "orelse", "finalbody", "handlers", "cases")


def _imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement of ``tree`` (nested ones too), except under ``if TYPE_CHECKING``,
    which never runs."""
    out: list[ast.Import | ast.ImportFrom] = []
    todo: list[ast.AST] = [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            out.append(node)
            continue
        for field in _STATEMENT_FIELDS:
            todo.extend(getattr(node, field, ()))
    return out


@functools.cache
def imported_names(name: str, path: Path) -> frozenset[str]:
    """The modules the source file ``path`` of module ``name`` may import: for ``from m import
    x``, ``m`` and the candidate submodule ``m.x`` (the caller keeps those that exist)."""
    tree = ast.parse(path.read_bytes(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in _imports(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
            continue
        if node.level:
            base = package.split(".")
            base = base[: len(base) - node.level + 1]
            module = ".".join(base + ([node.module] if node.module else []))
        else:
            module = node.module or ""
        out.add(module)
        out.update(f"{module}.{alias.name}" for alias in node.names if alias.name != "*")
    return frozenset(out)


def _with_parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[: i + 1]) for i in range(len(parts))]


@functools.cache
def import_closure(entry: str, root: Path | None = None) -> dict[str, Path]:
    """Every module (with its source file) that importing module ``entry`` and calling its
    functions can import from the ``mzdpd`` package under ``root`` (default: the installed
    one), ``entry`` itself included, which may lie outside ``mzdpd`` (a test's stage)."""
    root = package_root() if root is None else Path(root)
    if entry == PACKAGE or entry.startswith(PACKAGE + "."):
        start = module_file(entry, root)
    else:
        spec = importlib.util.find_spec(entry)
        start = Path(spec.origin) if spec is not None and spec.origin else None
    if start is None:
        raise ValueError(f"stage entry point module {entry!r}: no such module")
    found: dict[str, Path] = {entry: start}
    todo = [entry]
    # importing the entry runs its packages' __init__ modules first
    for module in _with_parents(entry)[:-1]:
        if module.split(".")[0] == PACKAGE and module not in found:
            path = module_file(module, root)
            if path is not None:
                found[module] = path
                todo.append(module)
    while todo:
        name = todo.pop()
        for imported in sorted(imported_names(name, found[name])):
            for module in _with_parents(imported):
                if module in found or module.split(".")[0] != PACKAGE:
                    continue
                path = module_file(module, root)
                if path is not None:
                    found[module] = path
                    todo.append(module)
    return dict(sorted(found.items()))


# --------------------------------------------------------------------------------------------
# The code a stage uses: a slice of its import closure, per top-level definition


#: Decorators that only wrap or transform the function or class they decorate (none registers
#: it anywhere): a definition decorated by these runs nothing at import but its own binding.
#: tests/test_stage_cache.py checks that no module uses another at its top level.
PURE_DECORATORS = frozenset(
    {
        "dataclass",
        "dataclasses.dataclass",
        "nb.njit",
        "numba.njit",
        "njit",
        "functools.cache",
        "functools.lru_cache",
        "contextmanager",
        "contextlib.contextmanager",
    }
)

#: The scene schema: the stages read their config as validated values (the slices that enter
#: the key), so of this module only the code that derives quantities from those values (the
#: properties and methods of the table classes, e.g. ``SystemTable.kT``) is hashed for every
#: stage; its validators (``field_validator``, ``model_validator`` and the private methods only
#: they call) only accept, reject or normalise values, and what they produce is in the slice.
SCENE_SCHEMA = "mzdpd.config.schema"
DERIVED = "<derived quantities>"


@dataclass(frozen=True)
class _Unit:
    """One piece of a module's top level: a definition, an assignment, one name of an import
    statement, or a statement that always runs on import. ``lines`` is its 1-based inclusive
    line range (decorators included), ``refs`` the names it uses, ``requests`` the mzdpd
    imports it makes when it runs (module, name or None for the whole module)."""

    lines: tuple[int, int]
    binds: frozenset[str]
    refs: frozenset[str]
    requests: tuple[tuple[str, str | None], ...]


@dataclass(frozen=True)
class _Module:
    name: str
    lines: tuple[str, ...]
    units: tuple[_Unit, ...]
    always: tuple[int, ...]  # units that run on import and bind nothing for others to ask for
    bindings: dict[str, tuple[int, ...]]


def _decorator_name(node: ast.expr) -> str:
    target = node.func if isinstance(node, ast.Call) else node
    return ast.unparse(target)


def _resolve(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


@dataclass
class _Uses:
    """The names a piece of code uses (``attributes``: the attribute names it reads) and the
    mzdpd imports it makes."""

    names: set[str]
    attributes: set[str]
    requests: list[tuple[str, str | None]]
    globals: set[str]


_FUNCTIONS = (ast.FunctionDef, ast.AsyncFunctionDef)


def _uses(node: ast.AST, info: tuple[str, bool, bool]) -> _Uses:
    """What ``node`` uses, skipping what never runs: ``if TYPE_CHECKING`` blocks and, under
    ``from __future__ import annotations``, the annotations of function arguments and returns
    (a class's field annotations do run: pydantic and dataclasses read them)."""
    module, is_package, lazy = info
    out = _Uses(set(), set(), [], set())
    todo: list[ast.AST] = [node]
    while todo:  # a loop, not an ast.NodeVisitor: it is 3x faster, and every run hashes
        here = todo.pop()
        kind = type(here)
        if kind is ast.Name:
            out.names.add(here.id)  # type: ignore[attr-defined]
            continue
        if kind is ast.Constant:
            continue
        if kind is ast.Attribute:
            out.attributes.add(here.attr)  # type: ignore[attr-defined]
        elif kind is ast.If and _is_type_checking(here.test):  # type: ignore[attr-defined]
            todo.extend(here.orelse)  # type: ignore[attr-defined]
            continue
        elif kind in _FUNCTIONS and lazy:
            arguments = here.args  # type: ignore[attr-defined]
            todo.extend(here.decorator_list)  # type: ignore[attr-defined]
            todo.extend(d for d in (*arguments.defaults, *arguments.kw_defaults) if d)
            todo.extend(here.body)  # type: ignore[attr-defined]
            continue
        elif kind is ast.Import:
            out.requests += [(alias.name, None) for alias in here.names]  # type: ignore[attr-defined]
            continue
        elif kind is ast.ImportFrom:
            base = _resolve(module, here, is_package)  # type: ignore[arg-type]
            out.requests += [
                (base, None if a.name == "*" else a.name)
                for a in here.names  # type: ignore[attr-defined]
            ]
            continue
        elif kind is ast.Global:
            out.globals.update(here.names)  # type: ignore[attr-defined]
            continue
        todo.extend(ast.iter_child_nodes(here))
    return out


def _span(node: ast.stmt) -> tuple[int, int]:
    first = min([node.lineno, *(d.lineno for d in getattr(node, "decorator_list", ()))])
    return first, node.end_lineno or node.lineno


def _is_docstring(node: ast.stmt) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)


def _simple_assignment(node: ast.stmt) -> list[str] | None:
    """The names a top-level ``x = ...`` / ``x: T = ...`` binds, or None for other statements."""
    if isinstance(node, ast.Assign):
        targets: list[ast.expr] = []
        for target in node.targets:
            targets += target.elts if isinstance(target, ast.Tuple) else [target]
    elif isinstance(node, ast.AnnAssign):
        targets = [node.target]
    else:
        return None
    if not all(isinstance(t, ast.Name) for t in targets):
        return None
    return [t.id for t in targets]  # type: ignore[attr-defined]


def _derived_units(
    tree: ast.Module, info: tuple[str, bool, bool]
) -> list[tuple[tuple[int, int], _Uses]]:
    """The methods of a schema's pydantic table classes that derive quantities from the
    validated values: every method but the validators and the private methods only they use."""
    models = {"BaseModel"}
    classes = [n for n in tree.body if isinstance(n, ast.ClassDef)]
    for node in classes:  # bases come before their subclasses in a module
        if any(ast.unparse(b).split(".")[-1] in models for b in node.bases):
            models.add(node.name)
    methods: dict[str, list[ast.FunctionDef | ast.AsyncFunctionDef]] = {}
    for node in classes:
        if node.name not in models:
            continue
        for item in node.body:
            if not isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            if any("validator" in _decorator_name(d) for d in item.decorator_list):
                continue
            methods.setdefault(item.name, []).append(item)
    chosen = {n for n in methods if not n.startswith("_") or n.startswith("__")}
    out: dict[str, list[tuple[tuple[int, int], _Uses]]] = {}
    todo = sorted(chosen)
    while todo:
        name = todo.pop()
        for method in methods[name]:
            uses = _uses(method, info)
            out.setdefault(name, []).append((_span(method), uses))
            for called in uses.attributes & set(methods):
                if called not in chosen:
                    chosen.add(called)
                    todo.append(called)
    return [unit for name in sorted(out) for unit in out[name]]


def _parse(name: str, path: Path) -> _Module:
    """The top-level pieces of module ``name`` at ``path``, parsed once per file version."""
    stat = path.stat()
    return _parse_version(name, path, stat.st_mtime_ns, stat.st_size)


@functools.cache
def _parse_version(name: str, path: Path, mtime_ns: int, size: int) -> _Module:
    source = path.read_bytes()
    tree = ast.parse(source, filename=str(path))
    is_package = path.name == "__init__.py"
    lazy = any(
        isinstance(n, ast.ImportFrom)
        and n.module == "__future__"
        and any(a.name == "annotations" for a in n.names)
        for n in tree.body
    )
    info = (name, is_package, lazy)
    units: list[_Unit] = []
    always: list[int] = []

    def add(lines, binds, uses: _Uses | None, requests=None, runs_on_import=False) -> None:
        index = len(units)
        units.append(
            _Unit(
                lines,
                frozenset(binds) | frozenset(uses.globals if uses else ()),
                frozenset(uses.names if uses else ()),
                tuple(requests if requests is not None else (uses.requests if uses else ())),
            )
        )
        if runs_on_import:
            always.append(index)

    for node in tree.body:
        lines = _span(node)
        if _is_docstring(node):
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test) and not node.orelse:
            continue
        if isinstance(node, ast.ImportFrom) and node.module == "__future__":
            add(lines, (), None, [], runs_on_import=True)  # it changes how the module compiles
            continue
        if isinstance(node, ast.ImportFrom):
            module = _resolve(name, node, is_package)
            for alias in node.names:
                if alias.name == "*":
                    add(lines, (), None, [(module, None)], runs_on_import=True)
                else:
                    add(lines, {alias.asname or alias.name}, None, [(module, alias.name)])
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                bound = alias.asname or alias.name.split(".")[0]
                add(lines, {bound}, None, [(alias.name, None)])
            continue
        targets = _simple_assignment(node)
        if targets is not None and set(targets) <= {"__all__"}:
            continue  # the public names of a module: nothing uses them at run time
        if isinstance(node, ast.AugAssign) and ast.unparse(node.target) == "__all__":
            continue
        uses = _uses(node, info)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            pure = all(_decorator_name(d) in PURE_DECORATORS for d in node.decorator_list)
            add(lines, {node.name}, uses, runs_on_import=not pure)
        elif targets is not None:
            add(lines, targets, uses)
        else:  # if/try/for/with/expressions at the top level: they run on every import
            add(lines, (), uses, runs_on_import=True)
    if name == SCENE_SCHEMA:
        for lines, uses in _derived_units(tree, info):
            add(lines, {DERIVED}, uses)
    bindings: dict[str, list[int]] = {}
    for index, unit in enumerate(units):
        for bound in unit.binds:
            bindings.setdefault(bound, []).append(index)
    return _Module(
        name,
        tuple(source.decode().splitlines()),
        tuple(units),
        tuple(always),
        {k: tuple(v) for k, v in bindings.items()},
    )


def _entry_file(module: str, root: Path) -> Path | None:
    if module == PACKAGE or module.startswith(PACKAGE + "."):
        return module_file(module, root)
    spec = importlib.util.find_spec(module)
    return Path(spec.origin) if spec is not None and spec.origin else None


@functools.cache
def code_slice(run: str, root: Path | None = None) -> dict[str, tuple[tuple[int, int], ...]]:
    """The code a stage's entry point ``run`` (``"module:function"``, or a module for all of
    it) can use, as {module: line ranges of its top-level pieces} (docs/design.md §8).

    From the entry function, every name it uses is followed to its definition: within a module
    to the top-level statements binding it, through ``from m import x`` to ``x`` of ``m`` (to
    all of module ``m.x`` if that is a module, through a re-exporting package ``__init__`` to
    where it binds ``x``), and through ``import m`` to all of ``m``. A definition counts
    whole (a class with all its methods), with the names it uses, the imports in its body
    and, for every module reached, the statements its import always runs (those of its parent
    packages too). Unlike :func:`import_closure`, a module imported only for names never used
    at run time (annotations, re-exports) or a definition of a used module that nothing
    reached uses, is not part of the slice. The table classes' derived quantities of the
    scene schema (:data:`SCENE_SCHEMA`) are part of every slice: every stage reads a scene."""
    root = package_root() if root is None else Path(root)
    entry, _, function = run.partition(":")
    start = _entry_file(entry, root)
    if start is None:
        raise ValueError(f"stage entry point module {entry!r}: no such module")
    files: dict[str, Path] = {entry: start}
    chosen: dict[str, set[int]] = {}
    whole: set[str] = set()
    todo: list[tuple[str, str | None]] = [(entry, function or None)]
    if (root / "config" / "schema.py").is_file():
        todo.append((SCENE_SCHEMA, DERIVED))

    parsed: dict[str, _Module | None] = {}

    def find(module: str) -> _Module | None:
        if module not in parsed:
            path = files.get(module)
            if path is None and module.split(".")[0] == PACKAGE:
                path = module_file(module, root)
            if path is not None:
                files[module] = path
            parsed[module] = None if path is None else _parse(module, path)
        return parsed[module]

    def take(module: _Module, indices) -> None:
        have = chosen.setdefault(module.name, set())
        for index in indices:
            if index in have:
                continue
            have.add(index)
            unit = module.units[index]
            todo.extend(unit.requests)
            for ref in sorted(unit.refs):
                for bound in module.bindings.get(ref, ()):
                    if bound not in have:
                        todo.append((module.name, ref))
                        break

    def touch(name: str) -> None:
        # importing a module runs its parent packages and the statements it always runs
        for parent in _with_parents(name):
            module = find(parent)
            if module is not None and parent not in chosen:
                chosen[parent] = set()
                take(module, module.always)

    seen: set[tuple[str, str | None]] = set()
    while todo:
        request = todo.pop()
        if request in seen:
            continue
        seen.add(request)
        name, attribute = request
        if name.split(".")[0] != PACKAGE and name != entry:
            continue
        if attribute is not None and find(f"{name}.{attribute}") is not None:
            name, attribute = f"{name}.{attribute}", None
        module = find(name)
        if module is None:
            continue
        touch(name)
        if attribute is None or attribute not in module.bindings:
            if name not in whole:
                whole.add(name)
                take(module, range(len(module.units)))
        else:
            take(module, module.bindings[attribute])
    return {
        name: tuple(sorted({_parse(name, files[name]).units[i].lines for i in chosen[name]}))
        for name in sorted(chosen)
    }


@functools.cache
def code_hash(run: str, root: Path | None = None) -> str:
    """SHA-256 of the names and source lines of :func:`code_slice` of ``run``."""
    h = hashlib.sha256()
    for name, ranges in code_slice(run, root).items():
        lines = _parse(name, _module_path(name, run, root)).lines
        h.update(name.encode() + b"\0")
        for first, last in ranges:
            h.update("\n".join(lines[first - 1 : last]).encode() + b"\0")
    return h.hexdigest()


def _module_path(name: str, run: str, root: Path | None) -> Path:
    root = package_root() if root is None else Path(root)
    path = module_file(name, root) if name.split(".")[0] == PACKAGE else None
    if path is None:
        path = _entry_file(run.partition(":")[0], root)
    assert path is not None
    return path


def clear_caches() -> None:
    """Forget the closures, slices and hashes computed so far (after editing a source file;
    the parsed files are kept by file version, so only edited files are parsed again)."""
    imported_names.cache_clear()
    module_file.cache_clear()
    import_closure.cache_clear()
    code_slice.cache_clear()
    code_hash.cache_clear()
