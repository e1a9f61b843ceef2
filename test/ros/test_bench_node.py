"""bench_node's verdict lines and its client-side decode figure (issue 17 item 4)."""

from geometry_msgs.msg import PoseStamped
from nav_msgs.srv import GetPlan
from rclpy.task import Future

from illm_planner.benchmarks import bench_node


def test_verdicts_say_met_or_miss_against_the_target():
    assert bench_node._verdict("round trip 1000x1000", 40.0, 40.0, "ms") == \
        "MET  round trip 1000x1000: 40.0 ms (target <= 40 ms)"
    line = bench_node._verdict("round trip 1000x1000", 72.3, 40.0, "ms", "the client's decode alone 43.0 ms")
    assert line.startswith("MISS round trip 1000x1000: 72.3 ms (target <= 40 ms)")
    assert line.endswith("; the client's decode alone 43.0 ms")


def test_a_timed_call_reports_the_client_decode_of_the_answer_it_got(monkeypatch):
    """The decode is timed on the bytes of the very response the call returned."""
    import rclpy.serialization as serialization

    decoded = []
    real = serialization.deserialize_message

    def recording(data, msg_type):
        decoded.append(bytes(data))
        return real(data, msg_type)

    monkeypatch.setattr(serialization, "deserialize_message", recording)
    answers = []
    class AnsweredClient:
        def call_async(self, request):
            response = GetPlan.Response()
            response.plan.poses = [PoseStamped() for _ in range(2000)]
            response.plan.poses[7].pose.position.x = 1.5
            answers.append(response)
            future = Future()
            future.set_result(response)
            return future

    ms, poses, decode_ms = bench_node._timed_call(AnsweredClient(), GetPlan.Request())
    assert poses == 2000
    # The bytes, not compared as bytes: CDR's padding is whatever memory held.
    assert len(decoded) == 1 and real(decoded[0], GetPlan.Response) == answers[0]
    assert 0.0 < decode_ms and 0.0 < ms


def test_the_node_share_prelude_finds_every_function_it_wraps():
    """The prelude wraps the node's functions by name: a renamed one made bench_node's node exit at start."""
    import subprocess
    import sys

    code = bench_node.NODE_SHARE_PRELUDE.replace("raise SystemExit(main())", "print('WRAPPED')")
    assert code != bench_node.NODE_SHARE_PRELUDE
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "WRAPPED" in done.stdout, done.stderr[-2000:]
