"""ROS benchmark (issue 6): end-to-end latency from odometry arrival to the CAN frame, and
deadline misses, with the simulator bridge and the controller node as separate processes on
loopback, CAN between them on ``festgp_local`` (Unix sockets), and a busy loop on the second core.

    .venv/bin/python bench/ros_latency.py --minutes 10 --rates 20 50 --out bench/results

The controller node runs in this process, pinned to CPU 0; the bridge and the load on CPU 1.
Latency = odometry callback -> the first command frame sent after it (includes the wait for the
timer's phase: up to one period); tick = the timer callback's compute time; a deadline miss is a
tick longer than its period; a late tick is one that started more than 1.5 periods after the last.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "42")

import numpy as np

from festgp.stats import percentiles

LOAD = "import os\nos.sched_setaffinity(0, {1})\nwhile True:\n    pass\n"


def _pin(cpu: int):
    def f():
        if hasattr(os, "sched_setaffinity") and os.cpu_count() and os.cpu_count() > cpu:
            os.sched_setaffinity(0, {cpu})

    return f


def run_rate(rate_hz: float, minutes: float, load: bool, track: str) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from festgp.ros.controller_node import ControllerNode
    from festgp.ros.sim_bridge import STATUS_TOPIC

    channel = tempfile.mkdtemp(prefix="fgcan-")
    bridge_bin = Path(sys.executable).with_name("festgp-sim-bridge")
    procs = []
    if load:
        procs.append(subprocess.Popen([sys.executable, "-c", LOAD]))
    bridge_args = ["-p", f"track:={track}", "-p", "can_interface:=festgp_local"]
    bridge_args += ["-p", f"can_channel:={channel}"]
    procs.append(
        subprocess.Popen([str(bridge_bin), "--ros-args", *bridge_args], preexec_fn=_pin(1))
    )
    _pin(0)()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = ControllerNode(
        context=ctx,
        parameter_overrides=[
            Parameter("rate_hz", value=float(rate_hz)),
            Parameter("can_interface", value="festgp_local"),
            Parameter("can_channel", value=channel),
        ],
    )
    status = {}

    def on_status(msg):
        status.update({kv.key: kv.value for kv in msg.status[0].values})

    node.create_subscription(DiagnosticArray, STATUS_TOPIC, on_status, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        node.trigger_configure()
        end = time.monotonic() + 60.0
        while node.loop.track is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        if node.loop.track is None:
            raise RuntimeError("no path from the simulator bridge within 60 s")
        node.trigger_activate()
        t_end = time.monotonic() + 60.0 * minutes
        last = time.monotonic()
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
            if time.monotonic() - last > 30.0:
                last = time.monotonic()
                print(f"  {rate_hz:g} Hz: {status.get('laps_completed', '?')} laps", flush=True)
        node.trigger_deactivate()
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=10)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    period = 1e3 / rate_hz
    tick = np.asarray(node.tick_ms)
    gaps = np.asarray(node.period_ms)
    return {
        "rate_hz": rate_hz,
        "minutes": minutes,
        "cpu_load_on_second_core": load,
        "latency_odom_to_can_ms": percentiles(node.latency_ms, count=True),
        "tick_ms": percentiles(tick, count=True),
        "deadline_misses": int((tick > period).sum()),
        "late_ticks": int((gaps > 1.5 * period).sum()),
        "loop_events": dict(node.loop.events),
        "sim_status": status,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[20.0, 50.0])
    ap.add_argument("--track", default="festgp-trackdrive")
    ap.add_argument("--no-load", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args()
    results = []
    for rate in args.rates:
        r = run_rate(rate, args.minutes, not args.no_load, args.track)
        results.append(r)
        lat, tk = r["latency_odom_to_can_ms"], r["tick_ms"]
        print(
            f"{rate:g} Hz, {args.minutes:g} min: odom->CAN median {lat['median']:.2f} / p99 "
            f"{lat['p99']:.2f} ms, tick median {tk['median']:.2f} / p99 {tk['p99']:.2f} ms, "
            f"deadline misses {r['deadline_misses']} of {tk['n']}, late ticks {r['late_ticks']}, "
            f"laps {r['sim_status'].get('laps_completed')}, "
            f"cones {r['sim_status'].get('cones_hit')}",
            flush=True,
        )
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "ros_latency.json"
    path.write_text(json.dumps(results, indent=1, default=str))
    print(f"written {path}")


if __name__ == "__main__":
    main()
