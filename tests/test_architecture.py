"""The package graph and the project's structural rules, checked statically (ast, no imports).

Rules (see ARCHITECTURE.md); each has its own test, whose failure lists every offender:

* onboard (the flight computer's runtime) imports nothing of offline_synth, sitl, study,
  scipy or cvxpy: it must install and run without the design-time stack;
* offline_synth imports nothing of sitl or study, and of onboard only the shared formats:
  onboard.gain_file, onboard.errors, onboard.records, onboard.sources, onboard.mavlink (and
  their submodules);
* sitl imports nothing of study;
* no import cycle between the modules of one package;
* no module of onboard, offline_synth, sitl or study is longer than 700 lines, unless its
  module docstring has a line starting with the marker ``Longer than 700 lines because``
  followed by the reason (e.g. "Longer than 700 lines because the frame table is one
  literal that reads best whole.");
* every ``*.md`` document named in a package module's text exists in the repository
  (documents are named in capitals, ``README.md``, ``docs/FORMATS.md``: lower-case names
  such as ``report.md`` are files the code writes), at the root or beside the module.

What counts as an import: every ``import`` / ``from ... import`` statement anywhere in the
module (at the top, inside functions, under ``try`` or ``if``), relative ones resolved, and
``importlib.import_module("...")`` / ``__import__("...")`` with a literal name. Imports under
``if TYPE_CHECKING:`` count for the cycle rule too: they never run, but two modules that name
each other's types know each other both ways, which is what the rule is about (break such a
cycle with a Protocol or a types module below both). Left out is the implicit import of a
package's ``__init__`` when one of its submodules is imported:
a package ``__init__`` re-exporting its submodules is not a cycle; ``from pkg import name``
of a name defined by (not a submodule of) ``pkg`` is an edge to ``pkg/__init__``.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("onboard", "offline_synth", "sitl", "study")
MAX_LINES = 700
LONG_MODULE_MARKER = "Longer than 700 lines because"

ONBOARD_FORBIDDEN = ("offline_synth", "sitl", "study", "scipy", "cvxpy")
OFFLINE_SYNTH_FORBIDDEN = ("sitl", "study")
OFFLINE_SYNTH_ONBOARD_ALLOWED = (
    "onboard.gain_file", "onboard.errors", "onboard.records", "onboard.sources", "onboard.mavlink",
)  # fmt: skip
SITL_FORBIDDEN = ("study",)


@dataclass(frozen=True)
class Import:
    """One imported module, as `module` (dotted, resolved), at `line` of the importer."""

    module: str
    line: int
    type_checking: bool


@dataclass(frozen=True)
class Module:
    name: str  # dotted: onboard.mavlink.decode; a package's __init__ is the package's name
    path: Path
    text: str
    tree: ast.Module

    @property
    def package(self) -> str:
        """The top-level package (onboard, offline_synth, sitl, study)."""
        return self.name.split(".")[0]

    @property
    def rel(self) -> str:
        return self.path.relative_to(REPO).as_posix()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@cache
def modules() -> dict[str, Module]:
    """Every .py file of the packages, parsed once."""
    out: dict[str, Module] = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            text = path.read_text(encoding="utf-8")
            name = _module_name(path)
            out[name] = Module(name, path, text, ast.parse(text, filename=str(path)))
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _walk(tree: ast.AST) -> Iterator[tuple[ast.AST, bool]]:
    """Every node under `tree`, with whether it sits in an `if TYPE_CHECKING:` body."""
    todo: list[tuple[ast.AST, bool]] = [(tree, False)]
    while todo:
        node, tc = todo.pop()
        yield node, tc
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo += [(n, True) for n in node.body] + [(n, tc) for n in node.orelse]
        else:
            todo += [(n, tc) for n in ast.iter_child_nodes(node)]


def _from_base(mod: Module, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    is_package = mod.path.name == "__init__.py"
    parts = mod.name.split(".") if is_package else mod.name.split(".")[:-1]
    parts = parts[: len(parts) - (node.level - 1)]
    return ".".join([*parts, node.module] if node.module else parts)


@cache
def imports(name: str) -> tuple[Import, ...]:
    """What module `name` imports (see the module docstring for what counts)."""
    mod, known = modules()[name], modules()
    out: list[Import] = []
    for node, tc in _walk(mod.tree):
        line = getattr(node, "lineno", 0)
        if isinstance(node, ast.Import):
            out += [Import(a.name, line, tc) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _from_base(mod, node)
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append(Import(sub if sub in known else base, line, tc))
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and (
                (isinstance(node.func, ast.Name) and node.func.id == "__import__")
                or (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
            )
        ):
            out.append(Import(node.args[0].value, line, tc))
    return tuple(out)


def _under(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def _offenders(package: str, bad: Callable[[str], bool]) -> list[str]:
    """`file:line imports module` for every import of `package` that `bad` rejects."""
    found = {
        (m.rel, imp.line, imp.module)
        for m in modules().values()
        if m.package == package
        for imp in imports(m.name)
        if bad(imp.module)
    }
    return [f"{rel}:{line} imports {module}" for rel, line, module in sorted(found)]


def _listing(offenders: list[str]) -> str:
    return "\n  " + "\n  ".join(offenders)


def test_onboard_imports_no_design_time_code() -> None:
    bad = _offenders("onboard", lambda m: _under(m, ONBOARD_FORBIDDEN))
    assert not bad, f"onboard must not import {', '.join(ONBOARD_FORBIDDEN)}:" + _listing(bad)


def test_offline_synth_imports_only_the_shared_formats_of_onboard() -> None:
    def bad_import(m: str) -> bool:
        if _under(m, OFFLINE_SYNTH_FORBIDDEN):
            return True
        return _under(m, ("onboard",)) and not _under(m, OFFLINE_SYNTH_ONBOARD_ALLOWED)

    bad = _offenders("offline_synth", bad_import)
    assert not bad, (
        f"offline_synth must not import {', '.join(OFFLINE_SYNTH_FORBIDDEN)}, and of onboard only "
        f"{', '.join(OFFLINE_SYNTH_ONBOARD_ALLOWED)}:" + _listing(bad)
    )


def test_sitl_imports_nothing_of_study() -> None:
    bad = _offenders("sitl", lambda m: _under(m, SITL_FORBIDDEN))
    assert not bad, "sitl must not import study:" + _listing(bad)


def _edges() -> dict[str, set[str]]:
    """Module -> the modules of its own package it imports (at run time or for type checking)."""
    known = modules()
    graph: dict[str, set[str]] = {name: set() for name in known}
    for name, mod in known.items():
        for imp in imports(name):
            target = imp.module
            if target == name or target not in known:
                continue
            if known[target].package == mod.package:
                graph[name].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle_within_a_package() -> None:
    graph = _edges()
    cycles = _cycles(graph)
    described = []
    for comp in cycles:
        members = set(comp)
        links = sorted({
            f"{a} -> {b} ({modules()[a].rel}:{imp.line})"
            for a in comp
            for imp in imports(a)
            if (b := imp.module) in members and b != a
        })  # fmt: skip
        described.append(" <-> ".join(comp) + ": " + "; ".join(links))
    assert not cycles, "import cycles between modules of one package:" + _listing(described)


def _docstring_reason(mod: Module) -> str | None:
    doc = ast.get_docstring(mod.tree) or ""
    for line in doc.splitlines():
        s = line.strip()
        if s.startswith(LONG_MODULE_MARKER):
            reason = s[len(LONG_MODULE_MARKER):].strip(" .:")
            return reason or None
    return None


def test_no_module_over_700_lines_without_a_reason() -> None:
    bad = [
        f"{m.rel}: {n} lines"
        for m in modules().values()
        if (n := len(m.text.splitlines())) > MAX_LINES and _docstring_reason(m) is None
    ]
    assert not bad, (
        f"modules longer than {MAX_LINES} lines whose docstring has no line "
        f"'{LONG_MODULE_MARKER} <reason>':" + _listing(bad)
    )


_URL = re.compile(r"\w+://\S+")
# A document is named as the repository names its documents, in capitals, optionally with
# its directory: README.md, ARCHITECTURE.md, docs/FORMATS.md. Lower-case names (report.md)
# are files the code writes, not documents it cites.
_MD_NAME = re.compile(r"(?<![\w./-])((?:[\w.-]+/)*[A-Z][A-Z0-9_-]*\.md)\b")


def test_cited_markdown_documents_exist() -> None:
    bad = []
    for m in modules().values():
        text = _URL.sub(" ", m.text)
        for lineno, line in enumerate(text.splitlines(), 1):
            for name in _MD_NAME.findall(line):
                if not ((REPO / name).is_file() or (m.path.parent / name).is_file()):
                    bad.append(f"{m.rel}:{lineno} names {name}")
    assert not bad, "documents named in package modules but absent from the repository:" + _listing(bad)


def test_the_rules_see_the_packages() -> None:
    """Guards against a vacuous pass: the walk found the packages and their imports."""
    found = {m.package for m in modules().values()}
    assert {"onboard", "offline_synth", "sitl"} <= found
    assert any(imp.module == "sitl.scenario" for imp in imports("sitl"))
    assert _under("onboard.mavlink.decode", OFFLINE_SYNTH_ONBOARD_ALLOWED)
    assert not _under("onboard.mavlinkx", OFFLINE_SYNTH_ONBOARD_ALLOWED)
