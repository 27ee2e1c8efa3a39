"""A stage's code version: a hash of every mzdpd module its entry point imports (docs/design.md §8).

A stage's cache key holds the SHA-256 of the source of the modules its ``run`` entry point
needs, so a fix in any of them reruns the stage and a change anywhere else does not. The
modules are found statically: each source file is parsed with :mod:`ast` and every ``import``
and ``from ... import`` in it (in function bodies too, where mzdpd imports its heavier parts
lazily) is followed, transitively, within the ``mzdpd`` package. Nothing is imported, so the
result is the same whatever else the process has loaded, and it is per module: an edit to one
module of a package reruns only the stages whose closure holds that module. Importing
``mzdpd.a.b`` runs ``mzdpd/__init__.py`` and ``mzdpd/a/__init__.py`` as well, so parent
packages are part of the closure.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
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


@functools.cache
def code_hash(entry: str, root: Path | None = None) -> str:
    """SHA-256 of the names and source bytes of :func:`import_closure` of ``entry``."""
    h = hashlib.sha256()
    for name, path in import_closure(entry, root).items():
        h.update(name.encode() + b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def clear_caches() -> None:
    """Forget the closures and hashes computed so far (after editing a source file)."""
    imported_names.cache_clear()
    import_closure.cache_clear()
    code_hash.cache_clear()
