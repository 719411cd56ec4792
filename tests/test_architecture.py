"""The layout as a tested property: no import circles among the source files, and every import
between the parts of `hil` points down the layers (`LAYERS`, drawn in docs/architecture.md).

Imports are read from the source with `ast` (module level and inside functions alike: an import
deferred into a function to dodge a circle is still an edge); `if TYPE_CHECKING:` blocks are
left out, since they never run.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hil", "controller", "sim_ecu", "dbc")

# The parts of `hil`, lowest first: a part may import its own layer and the ones below it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("hil.errors", "hil.validate", "hil.progress"),   # one-line errors, input checks, progress bars
    ("hil.protocol",),                                  # DBC, codec, E2E, CAN FD framing
    ("hil.ports", "hil.profiles"),                      # inverters: our port, vendor profiles on a DBC
    ("hil.buses",),                                     # bus specs, the local bus, fault injection
    ("hil.logs",),                                      # log files, the run record
    ("hil.report",),                                    # metrics, plots, the paper's tables
    ("hil.nodes",),                                     # controller, inverter and vehicle nodes
    ("hil.loop",),                                      # config, session, drivers, lockstep, real time, runner
    ("hil.simdevices",),                                # vendor-faithful simulated inverters (nodes on a driver)
    ("hil.bench",),                                     # bench runtime, commissioning record, commissioning
    ("hil.sweep",),                                     # many runs on Dask
    ("hil.cli", "hil.__main__"),                        # the command line
)
MODELS = ("controller", "sim_ecu")  # know no frames: never import hil, can or cantools


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def source_files() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules (of `known`, or top-level names otherwise) that `name` imports."""
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_lines(tree)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in skip:
            continue
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in known else base)
    out = set()
    for mod in found:
        # `import hil.protocol.codec` is an edge to that module (and its package's __init__ runs,
        # but an __init__ that imports nothing adds no circle).
        while mod and mod not in known and "." in mod:
            mod = mod.rpartition(".")[0]
        if mod in known or mod.split(".")[0] in ("can", "cantools"):
            out.add(mod if mod in known else mod.split(".")[0])
    out.discard(name)
    return out


def graph() -> dict[str, set[str]]:
    files = source_files()
    known = set(files)
    return {name: imports_of(name, path, known) for name, path in files.items()}


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in edges:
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

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def layer_of(module: str) -> int | None:
    for level, parts in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in parts):
            return level
    return None


def upward_imports(edges: dict[str, set[str]]) -> list[str]:
    bad = []
    for src, targets in sorted(edges.items()):
        lo = layer_of(src)
        for dst in sorted(targets):
            hi = layer_of(dst)
            if lo is not None and hi is not None and hi > lo:
                bad.append(f"{src} (layer {lo}) imports {dst} (layer {hi})")
    return bad


def test_the_checker_sees_a_circle_and_an_upward_import():
    # The checks themselves, on a made-up graph: they must be able to fail.
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert upward_imports({"hil.protocol.codec": {"hil.loop.runner"}}) == [
        "hil.protocol.codec (layer 1) imports hil.loop.runner (layer 7)"]


def test_the_graph_is_read_from_the_source():
    edges = graph()
    assert "hil.protocol.codec" in edges["hil.loop.runner"] or any(
        d.startswith("hil.protocol") for d in edges["hil.loop.runner"])
    assert "can" in edges["hil.buses.bus"]


def test_no_import_circles():
    assert cycles(graph()) == []


def test_every_hil_module_has_a_layer():
    assert [m for m in graph() if m.startswith("hil.") and layer_of(m) is None] == []


def test_imports_point_down_the_layers():
    assert upward_imports(graph()) == []


def test_models_know_no_frames():
    edges = graph()
    bad = [f"{src} imports {dst}" for src, targets in edges.items() if src.split(".")[0] in MODELS
           for dst in targets if dst.split(".")[0] in ("hil", "can", "cantools")]
    assert bad == []


def test_few_modules_directly_in_hil():
    top = [p.name for p in (ROOT / "hil").glob("*.py") if p.name not in ("__init__.py", "__main__.py")]
    assert len(top) <= 8, top


def test_the_architecture_diagram_is_the_source_graph():
    # docs/architecture.md's diagram is benchmarks/import_graph.py's output on this tree (loaded
    # by path): an import that adds or removes an arrow between parts fails here until the doc
    # is regenerated.
    from tests.benchmark_module import load_benchmark

    mod = load_benchmark("import_graph")
    have = mod.in_doc((ROOT / "docs" / "architecture.md").read_text())
    assert have is not None, "docs/architecture.md has no generated import diagram"
    assert have == mod.block(), "run `python benchmarks/import_graph.py` and paste it into docs/architecture.md"
    assert "hil_loop --> hil_nodes" in have and "hil_protocol --> hil_loop" not in have


# -- long functions -------------------------------------------------------------------------------
# A function of the bridge (`hil/`) over LONG_LINES lines (from its `def` to its last line, the
# docstring included) is split into named steps, or is long for a reason its docstring states.
# LONG_FUNCTIONS lists every one that is over, with that reason; "not yet split" marks the ones
# left to split (each named in the release notes), so the list can only shrink: a new long
# function fails here, and so does an entry that is no longer over the limit (drop it).
LONG_LINES = 60
LONG_FUNCTIONS: dict[str, str] = {
    "hil/cli/run.py::format_metrics": "the flat list of the summary's lines in printed order (docstring)",
    "hil/validate.py::text_nesting": "one character scanner sharing its state across branches (docstring)",
    "hil/profiles/schema.py::_Checker.run": "the checker's order of parts in one place (docstring)",
}


def long_functions(root: Path, limit: int = LONG_LINES, base: Path = ROOT) -> dict[str, int]:
    """`path::Class.function` -> lines (the path from `base`), for every function of the .py files
    under `root` (nested ones too) longer than `limit` lines."""
    out: dict[str, int] = {}

    def visit(node: ast.AST, path: str, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = child.end_lineno - child.lineno + 1
                if n > limit:
                    out[f"{path}::{prefix}{child.name}"] = n
                visit(child, path, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, path, f"{prefix}{child.name}.")
            else:
                visit(child, path, prefix)

    for p in sorted(root.rglob("*.py")):
        visit(ast.parse(p.read_text(), str(p)), p.relative_to(base).as_posix(), "")
    return out


def test_the_long_function_finder_finds_one(tmp_path):
    # The finder itself, on made-up source (must be able to fail): a method of 62 lines, a nested
    # function of 61, a short one.
    body = "\n".join(f"        x{i} = {i}" for i in range(61))
    inner = "\n".join(f"            y{i} = {i}" for i in range(60))
    (tmp_path / "m.py").write_text(f"class A:\n    def long(self):\n{body}\n\n    def short(self):\n        pass\n\n"
                                   f"def outer():\n    def inner():\n{inner}\n    return inner\n")
    found = long_functions(tmp_path, base=tmp_path)
    assert found == {"m.py::A.long": 62, "m.py::outer": 63, "m.py::outer.inner": 61}


def test_no_long_function_without_a_reason():
    found = long_functions(ROOT / "hil")
    unlisted = {k: n for k, n in found.items() if k not in LONG_FUNCTIONS}
    assert unlisted == {}, f"split these into named steps, or state why in the docstring and list them: {unlisted}"
    stale = sorted(k for k in LONG_FUNCTIONS if k not in found)
    assert stale == [], f"no longer over {LONG_LINES} lines (or gone): drop from LONG_FUNCTIONS: {stale}"
