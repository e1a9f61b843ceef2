"""The package builds with colcon (PyPI's colcon-core/-ros/-python-setup-py) and installs what ROS needs.

Runs colcon on this source tree with every output (build, install, log,
colcon home) under ``tmp_path``, so the source tree is never written to.
"""

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
COLCON = "import sys; from colcon_core.command import main; sys.exit(main())"


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    pytest.importorskip("colcon_core", reason="colcon-core is a test requirement (pip install colcon-core)")
    tmp = tmp_path_factory.mktemp("colcon")
    env = dict(os.environ)
    # No user colcon config or mixins, and no other workspace underlaid.
    env["COLCON_HOME"] = str(tmp / "colcon_home")
    for var in ("COLCON_PREFIX_PATH", "AMENT_PREFIX_PATH", "COLCON_DEFAULTS_FILE"):
        env.pop(var, None)
    # colcon's python builder runs setup.py with this interpreter; put it first on PATH too.
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    cmd = [sys.executable, "-c", COLCON, "--log-base", str(tmp / "log"), "build",
           "--base-paths", str(REPO), "--build-base", str(tmp / "build"),
           "--install-base", str(tmp / "install"),
           "--event-handlers", "console_direct-"]
    proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout}\n{proc.stderr}"
    return tmp / "install" / "illm_planner"


def test_installs_node_executable_config_and_manifest(install):
    node = install / "lib" / "illm_planner" / "illm_planner_node"
    assert node.is_file() and node.stat().st_mode & stat.S_IXUSR
    share = install / "share" / "illm_planner"
    assert (share / "package.xml").read_text() == (REPO / "package.xml").read_text()
    for name in ("illm_planner.yaml", "nav2_costmap.yaml", "demo_map.yaml", "demo_map.pgm"):
        assert (share / "config" / name).read_bytes() == (REPO / "config" / name).read_bytes(), name
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "illm_planner").is_file()
    site = next((install / "lib").glob("python3*/site-packages"))
    assert (site / "illm_planner" / "ros" / "node.py").is_file()
    assert (site / "msg_adapters" / "occupancy.py").is_file()


def test_installed_node_runs(install):
    """The installed entry point imports the installed package and reaches main()."""
    site = next((install / "lib").glob("python3*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site))
    node = install / "lib" / "illm_planner" / "illm_planner_node"
    code = ("import runpy, sys; sys.argv = [sys.argv[1]] + sys.argv[2:]; "
            "import illm_planner; assert illm_planner.__file__.startswith(%r), illm_planner.__file__; "
            "runpy.run_path(sys.argv[0], run_name='__main__')" % str(site))
    # An invalid parameter makes main() return 2 right after start-up: proof that it ran.
    proc = subprocess.run([sys.executable, "-c", code, str(node), "--ros-args", "-p", "connectivity:=6"],
                          env=env, capture_output=True, text=True, timeout=120, cwd=install)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "connectivity" in proc.stdout + proc.stderr


# Every compiled kernel of the installed package, and whether numba had to compile it.
_CACHE_REPORT = """
import importlib, pkgutil
from numba.core.registry import CPUDispatcher
import illm_planner.core.kernels as kernels
from illm_planner.core.search import warmup
warmup()
loaded, compiled = 0, []
for info in pkgutil.iter_modules(kernels.__path__):
    mod = importlib.import_module("illm_planner.core.kernels." + info.name)
    for name, obj in vars(mod).items():
        if isinstance(obj, CPUDispatcher) and obj.__module__ == mod.__name__ and obj.signatures:
            stats = obj.stats
            loaded += sum(stats.cache_hits.values())
            if sum(stats.cache_misses.values()):
                compiled.append(info.name + "." + name)
import numpy as np
from illm_planner.core.grid import Grid
from illm_planner.guidance import route_guard
route_guard.free_components(Grid(np.zeros((2, 2), np.int8)))  # the node labels every map it takes
loaded += sum(route_guard._label4.stats.cache_hits.values())
if sum(route_guard._label4.stats.cache_misses.values()):
    compiled.append("route_guard._label4")
print("loaded", loaded, "compiled", compiled)
"""


def test_installed_kernels_load_from_the_cache_the_build_made(install):
    """The build compiled the kernels beside the installed sources: a fresh process compiles none of them."""
    site = next((install / "lib").glob("python3*/site-packages"))
    assert list((site / "illm_planner" / "core" / "kernels" / "__pycache__").glob("*.nbi"))
    env = dict(os.environ, PYTHONPATH=str(site))
    env.pop("NUMBA_CACHE_DIR", None)  # numba would look there instead of beside the sources
    proc = subprocess.run([sys.executable, "-c", _CACHE_REPORT], env=env, capture_output=True, text=True,
                          timeout=600, cwd=install)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    loaded, compiled = proc.stdout.split("loaded ")[1].split(" compiled ")
    assert compiled.strip() == "[]"
    assert int(loaded) >= 10
