"""The code's shape: import circles, imports up a floor, long modules and long functions.

    python tools/shape.py            # report; exit 1 when a bar is broken
    python tools/shape.py --graph    # also print every module's imports inside the project

Every import counts, the ones inside functions too (a lazy import still ties two modules). The
floors of ``semmap_core`` are listed in ``FLOORS``, lowest first: a module may import its own floor
and the ones below it, never one above.
"""
from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"semmap_core": ROOT / "semmap_core", "semmap_app": ROOT / "app", "semmap_recordings": ROOT / "recordings"}
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 60
FUNCTION_CHECKED = ("semmap_core.mapping", "semmap_core.segmentation")

# Lowest first; a module belongs to the first floor whose prefix it starts with (longest prefix wins).
FLOORS = [
    ["semmap_core.errors", "semmap_core.frame", "semmap_core.classes", "semmap_core.geometry", "semmap_core.kernels",
     "semmap_core.io_utils"],
    ["semmap_core.config", "semmap_core.persistence", "semmap_core.results", "semmap_core.truth",
     "semmap_core.map_io"],
    ["semmap_core.sources", "semmap_core.sim", "semmap_core.odometry", "semmap_core.recording", "semmap_core.detectors",
     "semmap_core.fusion", "semmap_core.tracking", "semmap_core.segmentation", "semmap_core.semantics", "semmap_core.mapping",
     "semmap_core.layers", "semmap_core.realism", "semmap_core.evaluation", "semmap_core.models"],
    ["semmap_core.pipeline"],
]
# Inside floor 2 the stages may use each other only in this order (a reader never imports a mapper).
STAGE_ORDER = ["semmap_core.sim", "semmap_core.sources", "semmap_core.odometry", "semmap_core.recording",
               "semmap_core.models",
               "semmap_core.detectors", "semmap_core.fusion", "semmap_core.tracking", "semmap_core.segmentation",
               "semmap_core.semantics", "semmap_core.mapping", "semmap_core.layers", "semmap_core.realism",
               "semmap_core.evaluation"]


def modules() -> dict[str, Path]:
    out = {}
    for pkg, root in PACKAGES.items():
        for path in sorted(root.rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([pkg, *parts])] = path
    return out


def imports_of(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found: set[str] = set()

    def add(mod: str) -> None:
        while mod and mod not in known:
            mod = mod.rpartition(".")[0]
        if mod and mod != name:
            found.add(mod)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                add(a.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                mod = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                full = f"{mod}.{a.name}"
                add(full if full in known else mod)
    return found


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(10000)

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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

    for v in graph:
        if v not in index:
            visit(v)
    return out


def _prefix_rank(name: str, table: list[list[str]] | list[str]) -> int | None:
    best, rank = "", None
    for i, row in enumerate(table):
        for p in (row if isinstance(row, list) else [row]):
            if (name == p or name.startswith(p + ".")) and len(p) > len(best):
                best, rank = p, i
    return rank


def upward(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for a, deps in graph.items():
        if not a.startswith("semmap_core"):
            continue
        for b in deps:
            if b.startswith("semmap_app") or b.startswith("semmap_recordings"):
                bad.append(f"{a} -> {b} (the core imports the app)")
                continue
            fa, fb = _prefix_rank(a, FLOORS), _prefix_rank(b, FLOORS)
            if fa is None or fb is None:
                continue
            if fb > fa:
                bad.append(f"{a} (floor {fa}) -> {b} (floor {fb})")
            elif fa == fb == 2:
                sa, sb = _prefix_rank(a, STAGE_ORDER), _prefix_rank(b, STAGE_ORDER)
                if sa is not None and sb is not None and sb > sa:
                    bad.append(f"{a} -> {b} (a later stage)")
    return sorted(bad)


def long_functions(known: dict[str, Path]) -> list[tuple[str, int]]:
    out = []
    for name, path in known.items():
        if not name.startswith(FUNCTION_CHECKED):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    out.append((f"{name}.{node.name} (line {node.lineno})", n))
    return sorted(out, key=lambda r: -r[1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graph", action="store_true", help="print each module's project imports")
    args = ap.parse_args(argv)
    known = modules()
    graph = {n: imports_of(n, p, known) for n, p in known.items()}
    if args.graph:
        for n in sorted(graph):
            print(n, "->", ", ".join(sorted(graph[n])) or "-")
    cyc = circles(graph)
    up = upward(graph)
    big = sorted(((n, sum(1 for _ in p.open())) for n, p in known.items()), key=lambda r: -r[1])
    big = [(n, k) for n, k in big if k > MAX_MODULE_LINES]
    longf = long_functions(known)
    print(f"modules: {len(known)}")
    print(f"import circles: {len(cyc)}")
    for c in cyc:
        print("  " + " <-> ".join(c))
    print(f"imports up a floor in semmap_core: {len(up)}")
    for u in up:
        print("  " + u)
    print(f"modules over {MAX_MODULE_LINES} lines: {len(big)}")
    for n, k in big:
        print(f"  {n}: {k}")
    print(f"functions over {MAX_FUNCTION_LINES} lines in {', '.join(FUNCTION_CHECKED)}: {len(longf)}")
    for n, k in longf:
        print(f"  {n}: {k}")
    return 1 if (cyc or up or big or longf) else 0


if __name__ == "__main__":
    raise SystemExit(main())
