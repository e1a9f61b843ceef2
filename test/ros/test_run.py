"""run_node's guards: a process without a usable stderr still starts; an rclpy without the work tracker is said."""

import subprocess
import sys
from pathlib import Path

import pytest

from illm_planner.ros import run

REPO = Path(__file__).resolve().parents[2]
TIMEOUT = 60.0

# make_node refuses its parameters: exit 2 once run_node got that far. Before, faulthandler.enable
# raised first (no stderr file descriptor to write crashes to), and the node would never start.
_NO_STDERR = """
import io, sys
from illm_planner.config import ConfigError
from illm_planner.ros.run import run_node

def make_node():
    raise ConfigError("planted")

sys.stderr = {stderr}
sys.exit(run_node(make_node, logger_name="no_stderr", grace=1.0))
"""


@pytest.mark.parametrize("stderr", ["None", "io.StringIO()"])
def test_a_process_without_a_stderr_file_still_runs_the_node(stderr):
    proc = subprocess.run([sys.executable, "-c", _NO_STDERR.format(stderr=stderr)], cwd=REPO,
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 2, proc.stdout + proc.stderr


def test_an_executor_without_the_work_tracker_is_said_once(monkeypatch):
    monkeypatch.setattr(run, "_untracked_logged", [False])
    said = []

    class OtherExecutor:
        pass

    assert run._wait_for_callbacks(OtherExecutor(), 0.1, said.append) is True
    assert run._wait_for_callbacks(OtherExecutor(), 0.1, said.append) is True
    assert len(said) == 1 and "OtherExecutor has no _work_tracker" in said[0], said
