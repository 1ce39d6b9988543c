"""The package's import graph, counting function-level imports and lazy (PEP 562) maps.

``python tools/imports.py`` prints every import cycle (strongly connected component of
more than one module) and exits 1 if there is one; ``--edges MODULE`` prints what a
module imports. ``tests/unit/test_architecture.py`` runs :func:`cycles` on the package.

An edge ``a -> b`` is recorded for every ``import``/``from ... import`` statement
anywhere in ``a`` (module level, inside functions, under ``TYPE_CHECKING``) that resolves
to module ``b`` of the package, and for every string value of a module-level ``_LAZY``
dict (the PEP 562 maps that import a submodule on first attribute access).
``from P import name`` resolves to ``P.name`` when that is a module, else to the module
``P``'s lazy map names for ``name``, else to ``P`` itself.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "zihdesign"


def modules(root: Path = ROOT, package: str = PACKAGE) -> dict[str, Path]:
    """Map each module's dotted name to its file."""
    out: dict[str, Path] = {}
    for path in sorted((root / package).rglob("*.py")):
        rel = path.relative_to(root).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _is_package(name: str, mods: dict[str, Path]) -> bool:
    return mods[name].name == "__init__.py"


def _lazy_map(tree: ast.Module, here: str, is_pkg: bool) -> dict[str, str]:
    """A module-level ``_LAZY = {"name": ".module", ...}`` resolved to absolute names."""
    base = here if is_pkg else here.rpartition(".")[0]
    out: dict[str, str] = {}
    for node in tree.body:
        if (
            isinstance(node, ast.Assign)
            and any(isinstance(t, ast.Name) and t.id == "_LAZY" for t in node.targets)
            and isinstance(node.value, ast.Dict)
        ):
            for k, v in zip(node.value.keys, node.value.values, strict=True):
                if isinstance(k, ast.Constant) and isinstance(v, ast.Constant):
                    target = str(v.value)
                    if target.startswith("."):
                        stripped = target.lstrip(".")
                        up = len(target) - len(stripped) - 1
                        parts = base.split(".")
                        anchor = ".".join(parts[: len(parts) - up]) if up else base
                        target = f"{anchor}.{stripped}" if stripped else anchor
                    out[str(k.value)] = target
    return out


def graph(root: Path = ROOT, package: str = PACKAGE) -> dict[str, set[str]]:
    """Map each module to the set of package modules it imports."""
    mods = modules(root, package)
    trees = {name: ast.parse(path.read_text(encoding="utf-8")) for name, path in mods.items()}
    lazy = {name: _lazy_map(trees[name], name, _is_package(name, mods)) for name in mods}
    edges: dict[str, set[str]] = {name: set() for name in mods}

    def resolve_from(base: str, names: list[str]) -> set[str]:
        found: set[str] = set()
        for n in names:
            sub = f"{base}.{n}"
            if sub in mods:
                found.add(sub)
            elif base in mods and n in lazy.get(base, {}):
                found.add(lazy[base][n])
            elif base in mods:
                found.add(base)
        return found

    for name, tree in trees.items():
        is_pkg = _is_package(name, mods)
        pkg = name if is_pkg else name.rpartition(".")[0]
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    target = alias.name
                    while target and target not in mods:
                        target = target.rpartition(".")[0]
                    if target:
                        edges[name].add(target)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = pkg.split(".")
                    anchor = ".".join(parts[: len(parts) - (node.level - 1)])
                    base = f"{anchor}.{node.module}" if node.module else anchor
                else:
                    base = node.module or ""
                if not (base == package or base.startswith(package + ".")):
                    continue
                edges[name] |= resolve_from(base, [a.name for a in node.names])
        edges[name] |= {t for t in lazy[name].values() if t in mods}
        edges[name].discard(name)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, it = work[-1]
            advanced = False
            for nxt in it:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(edges.get(nxt, ())))))
                    advanced = True
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    comp.append(m)
                    if m == node:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return sorted(out)


#: Third-party packages slow enough to import that a function-level import may defer them.
HEAVY = (
    "casadi",
    "control",
    "cvxpy",
    "dask",
    "distributed",
    "jinja2",
    "matplotlib",
    "mpmath",
    "networkx",
    "numba",
    "pandas",
    "pyamg",
    "pyarrow",
    "rich",
    "scipy.io",
    "scipy.optimize",
    "scipy.stats",
    "sympy",
    "weasyprint",
    "xarray",
)


def _is_type_checking(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")
    )


def _module_level(tree: ast.Module) -> list[ast.stmt]:
    """Statements executed at import: the body, into if/try blocks, not TYPE_CHECKING."""
    out: list[ast.stmt] = []
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if _is_type_checking(node):
            continue
        if isinstance(node, (ast.If, ast.Try)):
            for part in ("body", "orelse", "finalbody"):
                todo.extend(getattr(node, part, []))
            for h in getattr(node, "handlers", []):
                todo.extend(h.body)
            continue
        out.append(node)
    return out


def deferred_imports(root: Path = ROOT, package: str = PACKAGE) -> list[tuple[str, int, str]]:
    """Imports inside functions: ``(module, line, imported name)``, package or third-party."""
    mods = modules(root, package)
    trees = {name: ast.parse(path.read_text(encoding="utf-8")) for name, path in mods.items()}
    lazy = {name: _lazy_map(trees[name], name, _is_package(name, mods)) for name in mods}
    out: list[tuple[str, int, str]] = []
    for name, path in mods.items():
        tree = trees[name]
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.Import):
                    out.extend((name, node.lineno, a.name) for a in node.names)
                elif isinstance(node, ast.ImportFrom):
                    if node.level:
                        is_pkg = path.name == "__init__.py"
                        parts = (name if is_pkg else name.rpartition(".")[0]).split(".")
                        anchor = ".".join(parts[: len(parts) - (node.level - 1)])
                        base = f"{anchor}.{node.module}" if node.module else anchor
                    else:
                        base = node.module or ""
                    for a in node.names:
                        sub = f"{base}.{a.name}"
                        if sub in mods:
                            out.append((name, node.lineno, sub))
                        elif a.name in lazy.get(base, {}):
                            out.append((name, node.lineno, lazy[base][a.name]))
                        else:
                            out.append((name, node.lineno, base))
    return sorted(set(out))


def eager_externals(root: Path = ROOT, package: str = PACKAGE) -> dict[str, set[str]]:
    """For each module, the third-party modules its import (module level, transitively
    through the package's own module-level imports) loads."""
    mods = modules(root, package)
    direct: dict[str, set[str]] = {}
    internal: dict[str, set[str]] = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        is_pkg = path.name == "__init__.py"
        pkg = name if is_pkg else name.rpartition(".")[0]
        ext: set[str] = set()
        inn: set[str] = set()
        for node in _module_level(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = pkg.split(".")
                    anchor = ".".join(parts[: len(parts) - (node.level - 1)])
                    base = f"{anchor}.{node.module}" if node.module else anchor
                else:
                    base = node.module or ""
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                           for a in node.names]
            for tgt in targets:
                if tgt == package or tgt.startswith(package + "."):
                    while tgt and tgt not in mods:
                        tgt = tgt.rpartition(".")[0]
                    if tgt:
                        inn.add(tgt)
                        # importing a.b.c imports the packages a.b and a first
                        parent = tgt.rpartition(".")[0]
                        while parent:
                            if parent in mods:
                                inn.add(parent)
                            parent = parent.rpartition(".")[0]
                else:
                    ext.add(tgt)
        direct[name], internal[name] = ext, inn
    closure: dict[str, set[str]] = {}
    for name in mods:
        seen, todo, ext = {name}, [name], set()
        while todo:
            m = todo.pop()
            ext |= direct[m]
            for n in internal[m] - seen:
                seen.add(n)
                todo.append(n)
        closure[name] = ext
    return closure


def loads_heavy(externals: set[str]) -> bool:
    return any(e == h or e.startswith(h + ".") for e in externals for h in HEAVY)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--edges", metavar="MODULE", help="print what MODULE imports")
    args = ap.parse_args(argv)
    edges = graph()
    if args.edges and args.edges not in edges:
        ap.error(f"--edges {args.edges}: no such module of {PACKAGE} (e.g. {PACKAGE}.sim._linear)")
    if args.edges:
        for target in sorted(edges.get(args.edges, ())):
            print(target)
        return 0
    found = cycles(edges)
    for comp in found:
        print(f"cycle of {len(comp)}: " + ", ".join(comp))
    if not found:
        print(f"no import cycle among {len(edges)} modules")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
