"""ROS benchmark (issues 6, 24): the controller node's latency and deadline misses, and the drive,
with the simulator bridge and the controller node as separate processes on loopback, CAN between
them on ``festgp_local`` (Unix sockets), and a busy loop on the second core.

    .venv/bin/python bench/ros_latency.py --minutes 10 --rates 20 50 --out bench/results

The controller node runs in this process, pinned to CPU 0; the bridge and the load on CPU 1.
Reported: compute -> frame (the tick's start, a pose's or the timer's callback, to its CAN frame
sent), pose -> frame (odometry callback -> the first CAN frame sent after it: with ticks on the
poses the compute only, with a fixed timer also the wait for its phase), the tick (compute time
without the RTI preparation that follows the frame), the preparation, each part of the tick
(:attr:`ControllerNode.profile_ms`), what started the ticks; a deadline miss is a tick longer
than the period (``tick_and_prepare_over_period``: the tick and its preparation); a late tick
one that started more than 1.5 periods after the last; and the drive: laps, lap times, cones hit
and track-limit violations (the bridge's metrics).
``--trigger timer`` gives the fixed-timer node to compare against.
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


def run_rate(rate_hz: float, minutes: float, load: bool, track: str, trigger: str) -> dict:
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
            Parameter("trigger", value=trigger),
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
    prep = np.asarray(node.prepare_ms)
    gaps = np.asarray(node.period_ms)
    n = min(len(tick), len(prep))  # every drive tick prepares its next step
    busy = tick[-n:] + prep[-n:] if n else tick
    return {
        "rate_hz": rate_hz,
        "minutes": minutes,
        "trigger": trigger,
        "cpu_load_on_second_core": load,
        "compute_to_frame_ms": percentiles(node.compute_ms, count=True),
        "pose_to_frame_ms": percentiles(node.latency_ms, count=True),
        "tick_ms": percentiles(tick, count=True),
        "prepare_ms": percentiles(prep, count=True),
        "tick_parts_ms": {
            k: percentiles(v, count=True, nan_when_empty=True) for k, v in node.profile_ms.items()
        },
        "triggers": dict(node.triggers),
        "deadline_misses": int((tick > period).sum()),
        "tick_and_prepare_over_period": int((busy > period).sum()),
        "late_ticks": int((gaps > 1.5 * period).sum()),
        "loop_events": dict(node.loop.events),
        "drive": {
            key: status.get(key)
            for key in (
                "laps_completed",
                "lap_times_s",
                "cones_hit",
                "track_limit_violations",
                "max_abs_lateral_error_m",
                "pauses",
            )
        },
        "sim_status": status,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[20.0, 50.0])
    ap.add_argument("--track", default="festgp-trackdrive")
    ap.add_argument("--no-load", action="store_true")
    ap.add_argument("--trigger", default="pose", choices=("pose", "fresher", "timer"))
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args()
    results = []
    for rate in args.rates:
        r = run_rate(rate, args.minutes, not args.no_load, args.track, args.trigger)
        results.append(r)
        c, lat, tk = r["compute_to_frame_ms"], r["pose_to_frame_ms"], r["tick_ms"]
        d = r["drive"]
        print(
            f"{rate:g} Hz, {args.minutes:g} min, tick on {args.trigger}: compute->frame median "
            f"{c['median']:.2f} / p99 {c['p99']:.2f} ms, pose->frame median {lat['median']:.2f} "
            f"/ p99 {lat['p99']:.2f} ms, tick median {tk['median']:.2f} / p99 {tk['p99']:.2f} "
            f"ms, deadline misses {r['deadline_misses']} of {tk['n']}, late ticks "
            f"{r['late_ticks']}, laps {d['laps_completed']}, cones {d['cones_hit']}, "
            f"violations {d['track_limit_violations']}",
            flush=True,
        )
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "ros_latency.json"
    path.write_text(json.dumps(results, indent=1, default=str))
    print(f"written {path}")


if __name__ == "__main__":
    main()
