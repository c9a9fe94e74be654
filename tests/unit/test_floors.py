"""The floors of the code base (ARCHITECTURE.md), checked on every import,
the ones inside functions included: nothing imports a floor above its own,
no import loop, nothing imports the CLI, the world imports no service."""
from __future__ import annotations

import ast
import pathlib

import networkx as nx

ROOT = pathlib.Path(__file__).resolve().parents[2]
PACKAGES = ("schemas", "services", "sim")
AGENTS = ("coordinator", "communicator", "pilot", "vision", "visual_memory", "map_manager", "target_tracker",
          "risk_manager", "rescuer", "teleop", "ros2_bridge")
# services that build on another one's class: the Communicator is the navigation-level Coordinator
SHARED = {("communicator", "coordinator")}


def floor(module: str) -> tuple[int, str]:
    """The floor of a module and its part's name."""
    parts = module.split(".")
    if parts[0] == "schemas":
        return 0, "schemas"
    if parts[0] == "sim":
        return 3, "sim"
    sub = parts[1] if len(parts) > 1 else ""
    if sub in ("core",) or module == "services.runtime.errors":
        return 1, "core"
    if sub == "runtime":
        return 2, "runtime"
    if sub in AGENTS:
        return 3, f"services.{sub}"
    if sub == "launch":
        return 4, "launch"
    if sub in ("lab", "tools"):
        return 5, sub
    if sub == "cli":
        return 6, "cli"
    return 2, "services"  # services/__init__.py


def modules() -> dict[str, pathlib.Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            rel = path.relative_to(ROOT).with_suffix("")
            name = ".".join(rel.parts)
            out[name.removesuffix(".__init__")] = path
    return out


def imports(path: pathlib.Path, module: str) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    found = set()
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = module.split(".")
                base = base if is_pkg else base[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{a.name}" for a in node.names)
    return {m for m in found if m.split(".")[0] in PACKAGES}


def graph() -> nx.DiGraph:
    mods = modules()
    g = nx.DiGraph()
    for name, path in mods.items():
        g.add_node(name)
        for m in imports(path, name):
            while m and m not in mods:  # "from services.launch import registry" names a module or an attribute
                m = m.rpartition(".")[0]
            if m and m != name:
                g.add_edge(name, m)
    return g


def test_no_module_imports_a_floor_above_its_own():
    bad = []
    for a, b in graph().edges:
        fa, pa = floor(a)
        fb, pb = floor(b)
        if fb > fa:
            bad.append(f"{a} ({pa}) imports {b} ({pb})")
    assert not bad, "\n".join(bad)


def test_the_world_imports_no_service_and_services_import_no_world():
    bad = []
    for a, b in graph().edges:
        pa, pb = floor(a)[1], floor(b)[1]
        if pa == "sim" and pb.startswith("services."):
            bad.append(f"the world's {a} imports the service {b}")
        if pa.startswith("services.") and pb == "sim":
            bad.append(f"the service {a} imports the world's {b}")
        if pa.startswith("services.") and pb.startswith("services.") and pa != pb \
                and (pa.split(".")[1], pb.split(".")[1]) not in SHARED:
            bad.append(f"the service {a} imports another service, {b}")
    assert not bad, "\n".join(bad)


def test_pure_core_has_no_transport_and_nothing_imports_the_cli():
    g = graph()
    for a, b in g.edges:
        assert floor(a)[1] != "core" or floor(b)[1] in ("core", "schemas"), f"{a} imports {b}"
        assert b != "services.cli", f"{a} imports the CLI"


def test_no_import_loop():
    cycles = list(nx.simple_cycles(graph()))
    # a package's __init__ re-exporting its own modules is not a loop between parts
    cycles = [c for c in cycles if len({floor(m)[1] for m in c}) > 1 or len({m.split(".")[1] if "." in m else m
                                                                                for m in c}) > 1]
    assert not cycles, cycles


def test_every_service_keeps_its_class_in_service_py_and_init_only_reexports():
    for agent in AGENTS:
        init = ROOT / "services" / agent / "__init__.py"
        assert (ROOT / "services" / agent / "service.py").exists(), agent
        tree = ast.parse(init.read_text())
        defs = [n.name for n in tree.body if isinstance(n, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))]
        assert not defs, f"services/{agent}/__init__.py defines {defs}: it should only re-export"
