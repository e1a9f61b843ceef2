"""The package's layers import one way only, and nothing imports in a cycle.

Layers, bottom first (README "Layout"):

=============  ==================================================  =========================
layer          modules                                             may import
=============  ==================================================  =========================
core           ``illm_planner.core.*``                             core
guidance       ``illm_planner.guidance.*``                         + core
facade         ``illm_planner.config``, ``.planner``, ``.train``   + guidance
adapters       ``msg_adapters.*``                                  core (and ROS messages)
ros            ``illm_planner.ros.*``                              + facade, adapters
evaluation     ``illm_planner.evaluation.*``                       + facade (never ros)
benchmarks     ``illm_planner.benchmarks.*``                       + ros, evaluation
cli            ``illm_planner.cli``                                anything
=============  ==================================================  =========================

rclpy (and every ROS package) is imported only in ``ros``, ``msg_adapters`` and
``benchmarks`` (whose node benchmarks are ROS clients).
Every import counts, also one inside a function: a lazy import still ties the
layers together. The walk reads the source with :mod:`ast`; nothing is imported.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, List, Set, Tuple

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("illm_planner", "msg_adapters")

ALLOWED = {
    "core": {"core"},
    "guidance": {"core", "guidance"},
    "facade": {"core", "guidance", "facade"},
    "adapters": {"core", "adapters"},
    "ros": {"core", "guidance", "facade", "adapters", "ros"},
    "evaluation": {"core", "guidance", "facade", "evaluation"},
    "benchmarks": {"core", "guidance", "facade", "adapters", "ros", "evaluation", "benchmarks"},
    "cli": {"core", "guidance", "facade", "adapters", "ros", "evaluation", "benchmarks", "cli"},
}
ROS_ALLOWED = {"ros", "adapters", "benchmarks"}
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "ament_index_python", "rosidl_runtime_py",
                "launch", "launch_ros"}


def layer_of(module: str) -> str:
    parts = module.split(".")
    if parts[0] == "msg_adapters":
        return "adapters"
    if len(parts) >= 2 and parts[1] in ("core", "guidance", "ros", "evaluation", "benchmarks"):
        return parts[1]
    if module == "illm_planner.cli":
        return "cli"
    return "facade"  # illm_planner.config, .planner, .train, and the package itself


def is_ros_package(top: str) -> bool:
    return top in ROS_PACKAGES or top.endswith("_msgs") or top.endswith("_srvs")


def collect_modules(repo: Path, roots=ROOTS) -> Dict[str, Path]:
    """Dotted module name -> file, for every module under the given top-level packages."""
    mods = {}
    for root in roots:
        for path in sorted((repo / root).rglob("*.py")):
            rel = path.relative_to(repo).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def imports_of(module: str, path: Path, modules: Dict[str, Path]) -> List[Tuple[str, int]]:
    """(imported module, line) for every import in the file; a package import names its ``__init__``."""
    is_pkg = path.name == "__init__.py"
    package = module if is_pkg else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.append((sub if sub in modules else base, node.lineno))
    return found


def import_graph(repo: Path, roots=ROOTS):
    modules = collect_modules(repo, roots)
    edges: Dict[str, Set[str]] = {m: set() for m in modules}
    external: Dict[str, List[Tuple[str, int]]] = {m: [] for m in modules}
    lines: Dict[Tuple[str, str], int] = {}
    for mod, path in modules.items():
        for target, line in imports_of(mod, path, modules):
            if target.split(".")[0] in roots:
                # A package's __init__ is run by any import below it; only name it when imported itself.
                while target not in modules and "." in target:
                    target = target.rpartition(".")[0]
                if target != mod and target in modules:
                    edges[mod].add(target)
                    lines.setdefault((mod, target), line)
            else:
                external[mod].append((target, line))
    return modules, edges, external, lines


def layer_violations(repo: Path, roots=ROOTS) -> List[str]:
    modules, edges, external, lines = import_graph(repo, roots)
    bad = []
    for mod, targets in edges.items():
        for target in sorted(targets):
            if target in roots:  # a top-level package __init__ (version string, docstring)
                continue
            src, dst = layer_of(mod), layer_of(target)
            if dst not in ALLOWED[src]:
                bad.append(f"{modules[mod].relative_to(repo)}:{lines[(mod, target)]}: {mod} ({src}) "
                           f"imports {target} ({dst})")
    for mod, ext in external.items():
        for target, line in ext:
            if is_ros_package(target.split(".")[0]) and layer_of(mod) not in ROS_ALLOWED:
                bad.append(f"{modules[mod].relative_to(repo)}:{line}: {mod} ({layer_of(mod)}) imports ROS "
                           f"package {target}")
    return bad


def import_cycles(repo: Path, roots=ROOTS) -> List[List[str]]:
    """Strongly connected components of more than one module (Tarjan), plus self-loops."""
    _, edges, _, _ = import_graph(repo, roots)
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on_stack: Set[str] = set()
    cycles = []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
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
                cycles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return cycles


# -- the package itself -------------------------------------------------------------

def test_the_package_has_every_layer():
    layers = {layer_of(m) for m in collect_modules(REPO)}
    assert layers == set(ALLOWED)


def test_no_import_goes_up_a_layer():
    assert layer_violations(REPO) == []


def test_no_import_cycles():
    assert import_cycles(REPO) == []


def test_no_module_is_over_800_lines():
    long = {str(p.relative_to(REPO)): n for p in (REPO / "illm_planner").rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 800}
    assert long == {}


def test_config_error_lives_in_the_layer_that_raises_it():
    """ConfigError is the facade's (config.py): core and guidance refuse a bad argument with InputError."""
    def names_it(node):
        return (isinstance(node, ast.Name) and node.id == "ConfigError") or \
            (isinstance(node, (ast.alias, ast.ClassDef)) and node.name == "ConfigError")
    named = [f"{path.relative_to(REPO)}:{node.lineno}" for layer in ("core", "guidance")
             for path in sorted((REPO / "illm_planner" / layer).rglob("*.py"))
             for node in ast.walk(ast.parse(path.read_text())) if names_it(node)]
    assert named == []
    assert "class ConfigError(InputError)" in (REPO / "illm_planner" / "config.py").read_text()


# -- the checker catches what it should (so a pass above means something) ---------------

def _tree(tmp_path: Path, files: Dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


def test_checker_finds_an_upward_import_a_lazy_one_and_rclpy_in_core(tmp_path):
    repo = _tree(tmp_path, {
        "illm_planner/__init__.py": "",
        "illm_planner/core/__init__.py": "",
        "illm_planner/core/grid.py": "from ..guidance import prompt\n",
        "illm_planner/core/search.py": "def f():\n    import rclpy\n    from ..evaluation.evaluate import x\n",
        "illm_planner/guidance/__init__.py": "",
        "illm_planner/guidance/prompt.py": "from ..core.grid import Grid\n",
        "illm_planner/evaluation/__init__.py": "",
        "illm_planner/evaluation/evaluate.py": "import rclpy\nfrom ..ros import node\n",
        "illm_planner/benchmarks/__init__.py": "",
        "illm_planner/benchmarks/bench_node.py": "import rclpy\nfrom ..ros import node\n"
                                                 "from ..evaluation import evaluate\n",
        "illm_planner/ros/__init__.py": "",
        "illm_planner/ros/node.py": "import rclpy\nfrom msg_adapters import poses\n",
        "illm_planner/cli.py": "from .evaluation import evaluate\nfrom .benchmarks import bench_node\n",
        "msg_adapters/__init__.py": "",
        "msg_adapters/poses.py": "from illm_planner.core.grid import Grid\nimport geometry_msgs.msg\n",
    })
    bad = "\n".join(layer_violations(repo))
    assert "illm_planner.core.grid (core) imports illm_planner.guidance.prompt (guidance)" in bad
    assert "illm_planner.core.search (core) imports illm_planner.evaluation.evaluate (evaluation)" in bad
    assert "illm_planner.core.search (core) imports ROS package rclpy" in bad
    assert "illm_planner.evaluation.evaluate (evaluation) imports illm_planner.ros.node (ros)" in bad
    assert "illm_planner.evaluation.evaluate (evaluation) imports ROS package rclpy" in bad
    assert len(bad.splitlines()) == 5  # the ROS node, the adapters, the benchmarks and the CLI are allowed theirs
    assert import_cycles(repo) == [["illm_planner.core.grid", "illm_planner.guidance.prompt"]]
