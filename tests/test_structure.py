"""The code's shape: no import circle among mosculp's modules, no function over 80 lines (numba
kernels and shader sources aside), and no module reaching into another's ``_private`` names.
Each check prints what it found, so a failure names the place."""
from __future__ import annotations

import ast
import collections
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
MAX_LINES = 80
# underscore names that are public APIs of the standard library
PUBLIC_UNDERSCORE = {"_exit", "_replace", "_asdict", "_fields", "_make", "_getframe", "_current_frames"}
# Anny (pinned, anny==0.6.2) offers no public hook for these: its forward kinematics calls the
# module-level _mm/_apply directly (body/model.py swaps in exact batched matmuls, guarded by
# test_matmul_kinematics_patch_is_exact), and its public phenotype call is deprecated
THIRD_PARTY = {("src/mosculp/body/model.py", name) for name in
               ("kin._mosculp_orig", "kin._mm", "kin._apply", "kin._mosculp_fast",
                "self.m._get_phenotype_blendshape_coefficients")}


def modules() -> dict[str, Path]:
    """{dotted module name: file} of every module under src/."""
    out = {}
    for p in sorted(SRC.rglob("*.py")):
        parts = list(p.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def imported(mod: str, node: ast.ImportFrom, is_pkg: bool) -> str | None:
    """The absolute module an ``from ... import`` names."""
    if not node.level:
        return node.module
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """{module: the mosculp modules it imports anywhere (top level or inside functions)}."""
    graph = collections.defaultdict(set)
    for m, p in mods.items():
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.ImportFrom):
                t = imported(m, n, p.name == "__init__.py")
                for a in n.names:
                    full = f"{t}.{a.name}"
                    graph[m].add(full if full in mods else t)
            elif isinstance(n, ast.Import):
                graph[m].update(a.name for a in n.names if a.name in mods)
    return graph


def cycles(graph: dict[str, set[str]], nodes) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative enough for this size)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in nodes:
                continue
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
    for v in nodes:
        if v not in index:
            visit(v)
    return out


def is_numba(fn: ast.AST) -> bool:
    return any("numba" in ast.unparse(d) or ast.unparse(d).startswith(("njit", "jit")) for d in fn.decorator_list)


def long_functions(files) -> list[tuple[int, str]]:
    """(lines, 'file:function') of functions over MAX_LINES lines; numba kernels (also those a
    factory function defines inside itself) are left out."""
    out = []
    for p in files:
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and not is_numba(n):
                kernels = [k for k in ast.walk(n) if k is not n and isinstance(k, ast.FunctionDef) and is_numba(k)]
                lines = n.end_lineno - n.lineno + 1 - sum(k.end_lineno - k.lineno + 1 for k in kernels)
                if lines > MAX_LINES:
                    out.append((lines, f"{p.relative_to(ROOT)}:{n.name}"))
    return sorted(out, reverse=True)


def private_uses(files, mods: dict[str, Path]) -> list[str]:
    """Places that import another module's ``_name`` or read ``module._name`` / ``obj._name`` of
    an object that is not ``self``/``cls``."""
    out = []
    for p in files:
        tree = ast.parse(p.read_text())
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and (n.level or (n.module or "").startswith("mosculp")):
                out += [f"{p.relative_to(ROOT)}:{n.lineno}: imports {a.name}" for a in n.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
            if (isinstance(n, ast.Attribute) and n.attr.startswith("_") and not n.attr.startswith("__")
                    and n.attr not in PUBLIC_UNDERSCORE and not (isinstance(n.value, ast.Name)
                                                                and n.value.id in ("self", "cls"))):
                if (str(p.relative_to(ROOT)), ast.unparse(n)) not in THIRD_PARTY:
                    out.append(f"{p.relative_to(ROOT)}:{n.lineno}: {ast.unparse(n)}")
    return out


def test_no_import_circle():
    mods = modules()
    found = cycles(import_graph(mods), set(mods))
    print("import circles:", found or "none")
    assert not found


def test_no_long_function():
    files = list(SRC.rglob("*.py")) + list((ROOT / "benchmarks").glob("*.py"))
    found = long_functions(files)
    print(f"functions over {MAX_LINES} lines:", found or "none")
    assert not found


def test_no_private_access_across_modules():
    files = list(SRC.rglob("*.py")) + list((ROOT / "benchmarks").glob("*.py"))
    found = private_uses(files, modules())
    print("private names reached:", *found, sep="\n  ") if found else print("private names reached: none")
    assert not found
