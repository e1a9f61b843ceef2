"""``make run``: the node answering a real plan request on a bundled warehouse map.

What happens, all in this process but over real ROS 2 transport:

1. ``config/demo_map.yaml`` + ``.pgm`` (a 200 x 200 warehouse at 0.05 m/cell
   with a non-zero origin, made by :func:`demo_grid`) is loaded;
2. the ``illm_planner`` node starts with its own Context and a
   ``MultiThreadedExecutor`` spinning in a thread;
3. a second node publishes the map on ``map`` with the map_server QoS;
4. a client node calls ``/illm_planner/plan_path`` (``nav_msgs/srv/GetPlan``)
   with a timeout, and listens to ``/diagnostics`` and ``~/waypoints``;
5. a summary is printed and ``out/demo.png`` drawn (map, barriers,
   waypoints, path).

No LLM is needed (the coarse planner proposes the waypoints); with
``ILLM_LLM_BASE_URL`` (and ``ILLM_LLM_MODEL``) set, that LLM is used.

Against a real ROS 2 install instead::

    ros2 run nav2_map_server map_server --ros-args -p yaml_filename:=config/demo_map.yaml
    ros2 lifecycle set /map_server configure && ros2 lifecycle set /map_server activate
    ros2 run illm_planner illm_planner_node --ros-args \\
        --params-file $(ros2 pkg prefix illm_planner)/share/illm_planner/config/illm_planner.yaml
    ros2 service call /illm_planner/plan_path nav_msgs/srv/GetPlan \\
        "{start: {header: {frame_id: map}, pose: {position: {x: -3.375, y: -5.725}}},
          goal: {header: {frame_id: map}, pose: {position: {x: 5.125, y: 2.875}, orientation: {w: 1.0}}},
          tolerance: 0.0}"
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np

from ..config import ConfigError, config_from_env
from ..core.errors import PlanningError
from ..core.grid import Frame, Grid

__all__ = ["demo_grid", "write_demo_map", "default_map_path", "add_arguments", "run", "run_demo",
           "DEMO_START", "DEMO_GOAL"]

#: Demo map geometry: 200 x 200 cells of 5 cm, origin not at zero.
DEMO_SIZE = 200
DEMO_RESOLUTION = 0.05
DEMO_ORIGIN = (-4.0, -6.5)
#: What the demo's node plans with unless --param says otherwise: a robot 0.15 m in radius (the
#: lethal band), a soft inflation layer out to 0.5 m and costs weighed, so the path keeps to the
#: middle of the aisles; the taut path is resampled at the map resolution (smooth is the default).
DEMO_PARAMS = {"robot_radius": 0.15, "inflation_radius": 0.5, "cost_scaling_factor": 3.0, "cost_weight": 3.0}
#: Default request, in world metres (map frame): loading bay -> far corner of the staging area.
DEMO_START = (-3.375, -5.725)
DEMO_GOAL = (5.125, 2.875)


def demo_grid() -> Grid:
    """The bundled warehouse: outer walls, two blocks of shelving, a partition wall, pallets.

    Deterministic; ``config/demo_map.yaml``/``.pgm`` are this grid saved
    with :func:`write_demo_map` (a test keeps them equal).
    """
    n = DEMO_SIZE
    v = np.zeros((n, n), dtype=np.int8)
    v[:2, :] = v[-2:, :] = 100               # outer walls
    v[:, :2] = v[:, -2:] = 100
    for x0 in (24, 44, 64, 84, 104):         # shelving: 6-cell racks, aisles between
        v[28:88, x0:x0 + 6] = 100
        v[108:172, x0:x0 + 6] = 100
    v[2:150, 132:135] = 100                  # partition wall, doorway at rows 150..165
    v[166:198, 132:135] = 100
    for x0, y0 in ((150, 30), (168, 30), (150, 60), (175, 95), (150, 125), (160, 160)):
        v[y0:y0 + 10, x0:x0 + 10] = 100      # pallets in the staging area
    v[8:22, 150:185] = -1                    # a patch the map survey missed
    frame = Frame(DEMO_RESOLUTION, DEMO_ORIGIN[0], DEMO_ORIGIN[1], 0.0, "map")
    return Grid(v, frame=frame)


def write_demo_map(yaml_path) -> Path:
    """Save :func:`demo_grid` as map_server YAML + PGM (how the bundled files were made)."""
    from ..core.maps import save_map_server_yaml

    return save_map_server_yaml(demo_grid(), yaml_path)


def _config_dirs() -> List[Path]:
    dirs = [Path(__file__).resolve().parents[2] / "config"]  # source tree / editable install
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory("illm_planner")) / "config")
    except Exception:  # noqa: BLE001 - not installed through colcon: the source tree is enough
        pass
    return dirs


def default_map_path() -> Path:
    """``config/demo_map.yaml`` from the source tree or the installed share directory."""
    for d in _config_dirs():
        p = d / "demo_map.yaml"
        if p.is_file():
            return p
    return _config_dirs()[0] / "demo_map.yaml"


def _parse_param(text: str):
    import yaml

    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"--param wants NAME=VALUE, got {text!r}")
    return name.strip(), yaml.safe_load(value)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``demo`` subcommand."""
    parser.add_argument("--map", type=Path, default=None,
                        help="map_server YAML to plan on (default: the bundled config/demo_map.yaml)")
    parser.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"), default=None,
                        help=f"start position in metres, map frame (default {DEMO_START[0]} {DEMO_START[1]})")
    parser.add_argument("--goal", type=float, nargs=2, metavar=("X", "Y"), default=None,
                        help=f"goal position in metres, map frame (default {DEMO_GOAL[0]} {DEMO_GOAL[1]})")
    parser.add_argument("--goal-yaw", type=float, default=0.0, help="goal heading in radians (default 0)")
    parser.add_argument("--tolerance", type=float, default=0.0, help="goal tolerance in metres (default 0)")
    parser.add_argument("--param", type=_parse_param, action="append", default=[], metavar="NAME=VALUE",
                        help="node parameter override (repeatable), e.g. --param waypoint_source=none")
    parser.add_argument("--out", type=Path, default=Path("out/demo.png"),
                        help="picture to write (default out/demo.png); '-' for none")
    parser.add_argument("--timeout", type=float, default=120.0,
                        help="seconds to wait for the map and the service answer (default 120)")


def run_demo(argv: Optional[Sequence[str]] = None) -> int:
    """``illm-planner demo`` as a function: parse ``argv`` and :func:`run`."""
    parser = argparse.ArgumentParser(prog="illm-planner demo", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


def _pose(x: float, y: float, yaw: float = 0.0):
    from geometry_msgs.msg import PoseStamped

    from msg_adapters import quaternion_from_yaw

    p = PoseStamped()
    p.header.frame_id = "map"
    p.pose.position.x = float(x)
    p.pose.position.y = float(y)
    p.pose.orientation = quaternion_from_yaw(yaw)
    return p


class _Latest:
    """Last message of a topic matching a predicate, waited for with a timeout."""

    def __init__(self, pred=lambda m: True):
        self._pred = pred
        self._msg = None
        self._cond = threading.Condition()

    def __call__(self, msg):
        if self._pred(msg):
            with self._cond:
                self._msg = msg
                self._cond.notify_all()

    def wait(self, timeout: float):
        with self._cond:
            self._cond.wait_for(lambda: self._msg is not None, timeout)
            return self._msg


def run(args: argparse.Namespace) -> int:
    """Run the demo; exit code 0 when a path was planned, 1 when not, 2 on bad input."""
    try:
        import rclpy  # noqa: F401 - fail early with a clear message
    except ImportError as exc:
        print(f"demo: rclpy is not available ({exc}); install ros-jazzy-rclpy or source ROS 2 Jazzy",
              file=sys.stderr)
        return 2
    from ..core.maps import load_map_server_yaml

    map_path = args.map or default_map_path()
    try:
        grid = load_map_server_yaml(map_path)
    except PlanningError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2
    overrides = dict(DEMO_PARAMS, **dict(args.param))
    try:
        env_cfg = config_from_env()
    except ConfigError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2
    for key in ("llm_base_url", "llm_model"):
        if getattr(env_cfg, key) and key not in overrides:
            overrides[key] = getattr(env_cfg, key)
    start = tuple(args.start) if args.start else DEMO_START
    goal = tuple(args.goal) if args.goal else DEMO_GOAL
    return _run_ros(grid, map_path, start, goal, args, overrides)


def _run_ros(grid: Grid, map_path, start, goal, args, overrides) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import OccupancyGrid
    from nav_msgs.srv import GetPlan
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from visualization_msgs.msg import MarkerArray

    from msg_adapters import DIAGNOSTIC_NAME, occupancy_grid_from_grid

    from .node import LATCHED_QOS, MAP_QOS, IllmPlannerNode

    ctx = Context()
    rclpy.init(context=ctx, args=[])
    nodes = []
    executor = MultiThreadedExecutor(num_threads=4, context=ctx)
    spinner = None
    try:
        t_start = time.perf_counter()
        try:
            planner_node = IllmPlannerNode(
                context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        except ConfigError as exc:
            print(f"demo: node refused to start: {exc}", file=sys.stderr)
            return 2
        nodes.append(planner_node)
        cfg = planner_node.config
        map_node = rclpy.create_node("demo_map_publisher", context=ctx)
        nodes.append(map_node)
        map_pub = map_node.create_publisher(OccupancyGrid, cfg.map_topic, MAP_QOS)
        client_node = rclpy.create_node("demo_client", context=ctx)
        nodes.append(client_node)
        client = client_node.create_client(GetPlan, "/illm_planner/plan_path")
        diag = _Latest(lambda m: bool(m.status) and m.status[0].name == DIAGNOSTIC_NAME)
        client_node.create_subscription(DiagnosticArray, "/diagnostics", diag, 10)
        markers = _Latest(lambda m: len(m.markers) >= 4)
        client_node.create_subscription(MarkerArray, "/illm_planner/waypoints", markers, LATCHED_QOS)
        for n in nodes:
            executor.add_node(n)
        spinner = threading.Thread(target=executor.spin, name="demo-executor", daemon=True)
        spinner.start()

        print(f"map: {map_path} ({grid.width} x {grid.height} cells at {grid.frame.resolution:g} m, "
              f"origin ({grid.frame.origin_x:g}, {grid.frame.origin_y:g}))")
        print(f"waypoint source: {cfg.resolved_source}"
              + (f" ({cfg.llm_base_url}, model {cfg.llm_model or 'default'})" if cfg.llm_base_url else ""))
        map_pub.publish(occupancy_grid_from_grid(grid, planner_node.get_clock().now()))
        if not client.wait_for_service(timeout_sec=args.timeout):
            print("demo: /illm_planner/plan_path did not appear", file=sys.stderr)
            return 1
        if not planner_node.wait_for_maps(1, args.timeout) or planner_node.map_state is None:
            print("demo: the node did not accept the map", file=sys.stderr)
            return 1
        ready_s = time.perf_counter() - t_start

        req = GetPlan.Request()
        req.start = _pose(*start)
        req.goal = _pose(goal[0], goal[1], args.goal_yaw)
        req.tolerance = float(args.tolerance)
        t0 = time.perf_counter()
        future = client.call_async(req)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(args.timeout):
            print(f"demo: no answer from plan_path within {args.timeout:g} s", file=sys.stderr)
            return 1
        round_trip_ms = (time.perf_counter() - t0) * 1e3
        path = future.result().plan
        if not path.poses:
            d = diag.wait(5.0)
            why = d.status[0].message if d is not None else "see the node's log"
            print(f"demo: no path from {start} to {goal}: {why}", file=sys.stderr)
            return 1
        d = diag.wait(10.0)
        kv = {v.key: v.value for v in d.status[0].values} if d is not None else {}
        m = markers.wait(10.0)
        _print_summary(kv, path, round_trip_ms, ready_s, start, goal)
        if str(args.out) != "-":
            out = _draw(planner_node.map_state.grid, path, m, args.out, kv)
            print(f"picture: {out}")
        return 0
    except KeyboardInterrupt:
        print("demo: interrupted", file=sys.stderr)
        return 130
    finally:
        executor.shutdown(timeout_sec=10.0)
        # The spin thread must be gone before the nodes: a wait set built from a destroyed
        # node raised InvalidHandle in it.
        if spinner is not None:
            spinner.join(10.0)
        for n in reversed(nodes):
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _print_summary(kv: dict, path, round_trip_ms: float, ready_s: float, start, goal) -> None:
    def get(key, default="n/a"):
        return kv.get(key) or default

    fallback = kv.get("fallback") or ""
    print(f"request: ({start[0]:g}, {start[1]:g}) -> ({goal[0]:g}, {goal[1]:g}) in frame 'map'")
    print(f"source: {get('source')}" + (f" (fallback: {fallback})" if fallback else ""))
    print(f"waypoints: raw {get('waypoints_raw')}, valid {get('waypoints_valid')}, "
          f"selected {get('waypoints_selected')}")
    print(f"path: {len(path.poses)} poses, length {get('length_m')} m ({get('length_cells')} cells)")
    print(f"times: llm {get('llm_ms')} ms, search {get('search_ms')} ms, "
          f"service round trip {round_trip_ms:.1f} ms; node ready after {ready_s:.2f} s")
    print(f"expansions: {get('expansions')}")
    print(f"cost: {get('cost')}; clearance (m to the nearest blocked cell): min {get('min_clearance')}, "
          f"mean {get('mean_clearance')}")


def _draw(grid: Grid, path, markers, out: Path, kv: dict) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from ..guidance.barriers import barriers_from_grid

    f = grid.frame
    c, s = math.cos(f.origin_yaw), math.sin(f.origin_yaw)

    def to_cells(wx, wy):
        """World -> continuous cell coordinates (cell (x, y) spans [x, x+1) x [y, y+1))."""
        dx, dy = np.asarray(wx) - f.origin_x, np.asarray(wy) - f.origin_y
        return (c * dx + s * dy) / f.resolution, (-s * dx + c * dy) / f.resolution

    def to_plot(cx, cy):
        # Draw in metres along the map's own axes (= world metres when yaw is 0).
        return f.origin_x + np.asarray(cx) * f.resolution, f.origin_y + np.asarray(cy) * f.resolution

    # White free space, orange for traversal cost (darker = costlier), grey for the lethal band
    # around obstacles (robot radius), near-black obstacles, mid-grey unknown.
    from ..core.grid import LETHAL_COST

    free = ~grid.blocked
    level = np.where(free, grid.costs.astype(float) / LETHAL_COST, 0.0)
    rgb = np.ones(grid.shape + (3,))
    orange = np.array([0.95, 0.45, 0.05])
    rgb[free] = 1.0 - level[free][:, None] * (1.0 - orange) * 1.4
    rgb = np.clip(rgb, 0.0, 1.0)
    rgb[grid.blocked] = 0.55
    rgb[grid.values >= grid.occupied_threshold] = 0.12
    rgb[grid.unknown] = 0.7
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    x0, y0 = to_plot(0, 0)
    x1, y1 = to_plot(grid.width, grid.height)
    ax.imshow(rgb, origin="lower", extent=(x0, x1, y0, y1), interpolation="nearest")
    bar = barriers_from_grid(grid.blocked)
    segs = []
    for yy, xa, xb in bar.horizontal.tolist():
        segs.append(list(zip(*to_plot([xa + 0.5, xb + 0.5], [yy + 0.5, yy + 0.5]))))
    for xx, ya, yb in bar.vertical.tolist():
        segs.append(list(zip(*to_plot([xx + 0.5, xx + 0.5], [ya + 0.5, yb + 0.5]))))
    ax.add_collection(LineCollection(segs, colors="tab:red", linewidths=0.6, alpha=0.6,
                                     label=f"barriers ({len(bar)})"))
    pxs = [p.pose.position.x for p in path.poses]
    pys = [p.pose.position.y for p in path.poses]
    px, py = to_plot(*to_cells(pxs, pys))
    ax.plot(px, py, color="tab:blue", linewidth=2.0, label=f"path ({len(path.poses)} poses)")
    ax.plot(px[:1], py[:1], "o", color="tab:blue", markersize=8)
    ax.plot(px[-1:], py[-1:], "*", color="tab:blue", markersize=14)
    # Often the three sets coincide: valid as rings around selected diamonds, raw crosses on top.
    styles = {"raw": dict(marker="x", c="0.2", s=30, zorder=7),
              "valid": dict(marker="o", facecolors="none", edgecolors="tab:cyan", s=140, linewidths=1.5,
                            zorder=5),
              "selected": dict(marker="D", c="tab:green", s=50, zorder=6)}
    if markers is not None:
        for mk in markers.markers[1:]:
            if mk.ns in styles and mk.points:
                wx, wy = to_plot(*to_cells([p.x for p in mk.points], [p.y for p in mk.points]))
                ax.scatter(wx, wy, label=f"{mk.ns} waypoints ({len(mk.points)})", **styles[mk.ns])
    title = f"illm_planner demo: source {kv.get('source', '?')}"
    if kv.get("length_m"):
        title += f", {kv['length_m']} m, {kv.get('expansions', '?')} expansions"
    if kv.get("mean_clearance"):
        title += (f"\nclearance min {float(kv['min_clearance']):.2f} m, "
                  f"mean {float(kv['mean_clearance']):.2f} m; orange: traversal cost, "
                  "grey: robot radius")
    ax.set_title(title)
    ax.set_xlabel("x [m]" if f.origin_yaw == 0 else "map x [m]")
    ax.set_ylabel("y [m]" if f.origin_yaw == 0 else "map y [m]")
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    return run_demo(argv)


if __name__ == "__main__":
    raise SystemExit(main())
