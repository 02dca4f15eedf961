"""The package's layers: its modules' imports (module-level and inside functions, read with
`ast` from driver/ and analysis/) form no cycle, and the library under manylights.analysis
never imports the command line (manylights.cli) above it."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# The source folders and the packages setup.cfg maps them to.
PACKAGES = {"manylights": ROOT / "driver", "manylights.analysis": ROOT / "analysis"}


def module_files() -> dict[str, Path]:
    """{module name: file} for every Python file of the package."""
    out = {}
    for package, folder in PACKAGES.items():
        for f in sorted(folder.rglob("*.py")):
            parts = list(f.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join([package, *parts])] = f
    return out


def imports_of(name: str, path: Path, modules) -> set[str]:
    """The package's modules that `name` imports anywhere in its file. `from P import x`
    is an import of module P.x where that is a module, else of P (as import-linter reads
    it); the parent packages Python runs on the way are not counted."""
    is_package = path.name == "__init__.py"
    here = name.split(".") if is_package else name.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in modules else source
                       for a in node.names]
        else:
            continue
        out.update(t for t in targets if t in modules)
    return out


def import_graph() -> dict[str, set[str]]:
    modules = module_files()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module, or one that imports
    itself (Tarjan's algorithm, iterative), each sorted."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    component = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.append(w)
                        if w == v:
                            break
                    if len(component) > 1 or v in graph[v]:
                        found.append(sorted(component))
    return found


def test_the_cycle_finder_finds_cycles():
    # Its own power: a cycle of three, a self-import and a chain without a cycle.
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"d"}, "e": {"a"}, "f": set()}
    assert sorted(cycles(g)) == [["a", "b", "c"], ["d"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_reads_every_kind_of_import(tmp_path):
    pkg = tmp_path / "p"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from . import b\n")
    (pkg / "a.py").write_text("import p.sub.b\n\ndef f():\n    from .sub.b import thing\n")
    (pkg / "sub" / "b.py").write_text("from ..a import g\nfrom p import sub\n")
    modules = {"p": pkg / "__init__.py", "p.a": pkg / "a.py", "p.sub": pkg / "sub/__init__.py",
               "p.sub.b": pkg / "sub" / "b.py"}
    graph = {n: imports_of(n, f, modules) for n, f in modules.items()}
    assert graph == {"p": set(), "p.a": {"p.sub.b"}, "p.sub": {"p.sub.b"},
                     "p.sub.b": {"p.a", "p.sub"}}


def test_the_graph_covers_the_package():
    graph = import_graph()
    assert {"manylights.cli", "manylights.arguments", "manylights.analysis.commands",
            "manylights.renderer.loop"} <= set(graph)
    assert "manylights.arguments" in graph["manylights.analysis.commands"]
    assert "manylights.arguments" in graph["manylights.cli"]


def one_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """A shortest import cycle through the component's first module (breadth first inside
    the component), as the list of modules along it, the first again at the end."""
    start, inside = component[0], set(component)
    back = {start: None}
    todo = [start]
    while todo:
        nxt = []
        for v in todo:
            for w in sorted(graph[v] & inside):
                if w == start:
                    path = [v]
                    while back[path[-1]] is not None:
                        path.append(back[path[-1]])
                    return path[::-1] + [start]
                if w not in back:
                    back[w] = v
                    nxt.append(w)
        todo = nxt
    raise AssertionError(f"{component} is not a cycle")


def test_one_cycle_is_a_path_of_imports():
    g = {"a": {"b", "d"}, "b": {"c"}, "c": {"a"}, "d": {"b"}}
    assert one_cycle(g, ["a", "b", "c", "d"]) == ["a", "b", "c", "a"]
    assert one_cycle({"d": {"d"}}, ["d"]) == ["d", "d"]


def test_no_import_cycles():
    graph = import_graph()
    found = [" -> ".join(one_cycle(graph, c)) + f" (of {len(c)} modules in a cycle)"
             for c in cycles(graph)]
    assert not found, "import cycles: " + "; ".join(found)


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    """Every module that importing `start` can import, directly or through others."""
    seen, todo = set(), [start]
    while todo:
        for w in graph[todo.pop()] - seen:
            seen.add(w)
            todo.append(w)
    return seen


def test_analysis_does_not_import_the_cli():
    graph = import_graph()
    wrong = sorted(m for m in graph if m.startswith("manylights.analysis")
                   and "manylights.cli" in reachable(graph, m))
    assert not wrong, f"these reach manylights.cli through their imports: {wrong}"
    # (the check can fail: the command line reaches the analysis commands)
    assert "manylights.analysis.commands" in reachable(graph, "manylights.cli")
