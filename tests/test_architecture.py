"""The package's import graph has no cycle, function-local imports counted (a cycle hidden
inside a function is still a cycle: the two modules cannot be understood apart)."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "auv_excite"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(name: str, path: Path, modules: dict) -> set[str]:
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package
            for _ in range(max(node.level - 1, 0)):
                base = base.rpartition(".")[0]
            head = (
                (base + "." + node.module if node.module else base)
                if node.level
                else (node.module or "")
            )
            targets = [f"{head}.{a.name}" if f"{head}.{a.name}" in modules else head
                       for a in node.names]  # fmt: skip
        else:
            continue
        found.update(t for t in targets if t in modules and t != name)
    return found


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (iterative Tarjan)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in edges:
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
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
    return out


def test_the_import_graph_has_no_cycle():
    modules = _modules()
    edges = {m: _imports(m, p, modules) for m, p in modules.items()}
    # a package's __init__ that re-exports its own modules is no cycle of concepts
    for m in edges:
        edges[m] = {t for t in edges[m] if not (m.startswith(t + ".") and t in modules)}
    assert _cycles(edges) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def _function_local_imports() -> list[str]:
    out = []
    for name, path in sorted(_modules().items()):
        for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    out.append(f"{name}:{node.lineno} {ast.unparse(node)}")
    return sorted(set(out))


def test_function_local_imports_are_only_the_heavy_ones():
    # rerun-sdk (1.3 s to import) where a review is drawn, matplotlib where figures are,
    # the optional foxglove-sdk where a live view is asked for, rosbags where a bag is read,
    # dask where a cluster is, numba (0.3 s) where the compiled sway kernel is first used
    heavy = ("import rerun", "import rerun.blueprint", "auv_excite.reproduce import figures",
             "auv_excite.reproduce.figures import", "import foxglove",
             "from rosbags", "from dask", "import numba",
             "auv_excite.models import _native_kernels")  # fmt: skip
    found = [line for line in _function_local_imports() if not any(h in line for h in heavy)]
    assert found == []


def test_the_layer_contracts_hold():
    # pyproject.toml's [tool.importlinter] contracts: layers one way, argparse only in cli
    exe = Path(sys.executable).with_name("lint-imports")
    run = subprocess.run([str(exe)], capture_output=True, text=True, cwd=PACKAGE.parent,
                         timeout=300)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert "3 kept, 0 broken" in run.stdout
