"""The layers point one way, and no module imports itself round a circle.

    netsusp_core (maths) <- protocol, canbus (the wire, bus physics) <- prediction
        <- netsusp_nodes (framework, the four nodes) <- run, watch <- commands (the CLI)

Every import is read from the source (lazy ones inside functions too), so a layer cannot
be crossed by importing late.  docs/nodes.md, *Layers*.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: package name -> folder
PACKAGES = {"netsusp_core": ROOT / "netsusp_core", "netsusp_nodes": ROOT / "nodes",
            "netsusp_dbc": ROOT / "dbc"}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] in ("__init__", "__main__"):
                parts = parts[:-1] if parts[-1] == "__init__" else parts
            out[".".join([pkg, *parts])] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The netsusp modules ``name`` imports (resolved to modules that exist)."""
    is_pkg = path.name == "__init__.py"
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = here[: len(here) - (node.level - 1)]
                base = ".".join([*up, *([base] if base else [])])
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        for t in targets:
            while t and t not in MODULES:  # a name inside a module: the module
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str) -> tuple[int, str]:
    """(rank, layer name): a module may import only modules of its rank or lower."""
    if module == "netsusp_dbc" or module in ("netsusp_core.errors", "netsusp_core.types",
                                             "netsusp_core"):
        return 0, "data and errors"
    if module.startswith(("netsusp_core.protocol", "netsusp_core.canbus")):
        return 2, "the wire and bus physics"
    if module == "netsusp_core.prediction":
        return 3, "the offline bus run"
    if module.startswith("netsusp_core."):
        return 1, "the maths"
    if module.startswith("netsusp_nodes.commands"):
        return 6, "the command line"
    if module.startswith(("netsusp_nodes.run", "netsusp_nodes.watch")):
        return 5, "running and watching a run"
    return 4, "the node framework and the nodes"


def test_every_import_points_down_the_layers() -> None:
    wrong = [f"{m} ({_layer(m)[1]}) imports {t} ({_layer(t)[1]})"
             for m, targets in sorted(GRAPH.items()) for t in sorted(targets)
             if _layer(t)[0] > _layer(m)[0]]
    assert not wrong, "\n".join(wrong)


def test_the_protocol_imports_nothing_of_the_loop() -> None:
    allowed = ("netsusp_core.protocol", "netsusp_core.errors", "netsusp_core.types", "netsusp_dbc")
    wrong = [f"{m} imports {t}" for m, targets in GRAPH.items()
             if m.startswith("netsusp_core.protocol") for t in targets
             if not t.startswith(allowed)]
    assert not wrong, wrong


def test_watching_a_run_does_not_import_running_one() -> None:
    wrong = [f"{m} imports {t}" for m, targets in GRAPH.items()
             if m.startswith("netsusp_nodes.watch") for t in targets
             if t.startswith("netsusp_nodes.run")]
    assert not wrong, wrong


def _cycles() -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH.get(v, ()):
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


def test_no_import_circle() -> None:
    # a package's __init__ re-exporting its modules is not a circle of the code
    cycles = [c for c in _cycles()
              if not all(m == c[0] or m.startswith(c[0] + ".") for m in c)]
    assert not cycles, cycles


@pytest.mark.parametrize("node", ["sensor", "controller", "plant", "injector"])
def test_a_node_is_at_most_150_lines(node: str) -> None:
    lines = (ROOT / "nodes" / f"{node}.py").read_text().count("\n")
    assert lines <= 150, f"nodes/{node}.py has {lines} lines (the house limit is 150)"


#: Issue 16 asks for at most 1,300 lines.  Everything that is not the wire has moved out
#: (key storage, the nodes' counts, receive filters, bus physics: 3,200 -> 1,512 lines), the
#: signals are cantools' own objects (1,463) and what is left is the DBC model and its
#: load-time checks, the codec, the records, SecOC and E2E
#: (docs/protocol.md, *What the wire package holds*); below that only by squeezing code or
#: dropping checks.  The target is missed; this limit keeps the package from growing.
WIRE_LINES = 1470


def test_the_wire_does_not_grow_past_its_measured_size() -> None:
    lines = sum(p.read_text().count("\n") for p in (ROOT / "netsusp_core" / "protocol").glob("*.py"))
    assert lines <= WIRE_LINES, (f"netsusp_core/protocol/*.py: {lines} lines (at most "
                                 f"{WIRE_LINES:,}; issue 16 asked 1,300)")


#: what a node process never imports: each costs it seconds of start-up under the VM's
#: emulation (docs/vm.md: scipy.stats 19.9 s of a node's 34.6 s import)
HEAVY = ("scipy.stats", "scipy.optimize", "scipy.signal", "matplotlib", "pandas")


def test_a_node_imports_nothing_heavy() -> None:
    import subprocess
    import sys

    code = ("import sys\n"
            "import netsusp_nodes.plant, netsusp_nodes.sensor, netsusp_nodes.controller\n"
            "import netsusp_nodes.injector\n"
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, timeout=120)
    assert done.stdout.strip() == "[]"


def test_the_sensor_and_the_injector_never_load_scipy_in_a_run(tmp_path: Path) -> None:
    """A udp-tier lockstep run with every import logged (``-X importtime`` through
    PYTHONPROFILEIMPORTTIME, inherited by the nodes; each node's stderr in its log): the
    two nodes that need no design load no scipy module, at start or while they run; the
    controller and the plant do (so the log would show it)."""
    import os
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario",
         str(ROOT / "tests" / "data" / "scenarios_valid" / "fd_faults.toml"),
         "--transport", "udp", "--results", str(tmp_path), "--run-id", "imports"],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
        env={**os.environ, "PYTHONPROFILEIMPORTTIME": "1"})
    assert done.returncode == 0, done.stderr[-2000:]
    run = tmp_path / "imports"

    def scipy_modules(node: str) -> list[str]:
        lines = (run / f"{node}.log").read_text().splitlines()
        return [ln for ln in lines
                if ln.startswith("import time:") and ln.rsplit("|", 1)[-1].strip().startswith("scipy")]

    assert scipy_modules("plant") and scipy_modules("controller")
    assert scipy_modules("sensor") == [] and scipy_modules("injector") == []
