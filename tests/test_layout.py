"""The package's layout: layers import only downward, no import circle, modules a reader can hold.

Every ``import`` and ``from ... import`` in ``rendezvous/`` (module level and
inside functions) is resolved to the package module it names; a module that
imports a package imports its ``__init__``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "rendezvous"
MAX_LINES = 800

LAYERS = ["errors", "limits", "core", "scenario", "policies", "sim", "run", "env", "lab", "viz",
          "cli"]
"""Each top-level part of the package may import only the parts before it (and itself);
the package's own ``__init__`` (version, environment defaults) imports nothing of ours."""


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def imports_of(name: str) -> set[str]:
    path = MODULES[name]
    tree = ast.parse(path.read_text(), filename=str(path))
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        for t in targets:
            while t and t not in MODULES:  # a name imported from a module: the module
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


GRAPH = {m: imports_of(m) for m in MODULES}


def _cycles() -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return out


def test_there_is_no_import_circle():
    assert _cycles() == []


def layer(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_layers_import_only_downward():
    bad = []
    for mod, deps in GRAPH.items():
        lm = layer(mod)
        for dep in deps:
            ld = layer(dep)
            if lm == "__init__":
                bad.append((mod, dep))
            elif ld == "__init__":
                continue  # the package root (__version__)
            elif LAYERS.index(ld) > LAYERS.index(lm):
                bad.append((mod, dep))
    assert bad == []


def test_every_part_is_a_known_layer():
    assert {layer(m) for m in MODULES} - {"__init__"} <= set(LAYERS)


def test_pure_math_and_policies_never_import_mujoco():
    for mod, path in MODULES.items():
        if layer(mod) in ("core", "policies", "scenario", "errors"):
            tree = ast.parse(path.read_text())
            names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
            names |= {n.module for n in ast.walk(tree)
                      if isinstance(n, ast.ImportFrom) and n.module}
            assert not {n for n in names if n.split(".")[0] in ("mujoco", "dm_control")}, mod


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_module_is_short_enough(mod):
    n = len(MODULES[mod].read_text().splitlines())
    assert n <= MAX_LINES, f"{MODULES[mod]} has {n} lines (at most {MAX_LINES})"


def test_the_walker_sees_a_circle(tmp_path, monkeypatch):
    """The check itself: a planted circle is found."""
    g = dict(GRAPH)
    g["rendezvous.core.graph"] = GRAPH["rendezvous.core.graph"] | {"rendezvous.core.sensing"}
    monkeypatch.setattr(__import__(__name__), "GRAPH", g)
    assert ["rendezvous.core.graph", "rendezvous.core.sensing"] in _cycles()
