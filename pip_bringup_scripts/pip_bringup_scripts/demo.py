"""``pip-demo`` (``make demo``): run the three PIP nodes as processes and push a synthetic IMU stream through them.

What it does now (the node shells only forward headers; later issues turn this into the full demo):

1. picks one ROS domain for the run (``ROS_DOMAIN_ID`` from the environment, else ``1 + pid % 100``) with
   ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (see :mod:`pip_bringup_scripts.processes`);
2. starts ``imu_ingest``, ``kinematics`` and ``physics`` as separate processes (each its own process group, logs in
   ``<output-dir>/logs/``) and waits until each reports ``/pip/<node>/ready``;
3. sends warm-up frames until one comes out of ``physics`` (node-to-node links discover in ~0.1-3 s and reliable
   topics drop what is sent before they match), then publishes ``--frames`` frames (default 120 at 60 Hz) on the six ``/pip/imu/<site>`` topics: a body at rest,
   orientation identity, specific force (0, 0, 9.81) m/s^2 (REP 145: gravity included);
4. counts what arrives (stamped at or after the first counted frame) on ``/pip/imu_frame``, ``/pip/body_kinematics`` and ``/pip/joint_states``;
5. stops the nodes with SIGINT (SIGKILL after a timeout) and prints each node's own final counts and exit code.

Exit status 0 when every counted frame reached ``/pip/joint_states`` and every node exited 0.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pip_bringup_scripts.processes import ManagedProcess, apply_ros_env, start_node, stop_all

NODES = (("pip_kinematics", "imu_ingest"), ("pip_kinematics", "kinematics"), ("pip_physics", "physics"))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="pip-demo", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120, help="synthetic IMU frames to publish (default 120)")
    ap.add_argument("--rate", type=float, default=60.0, help="publish rate, Hz (default 60)")
    ap.add_argument("--output-dir", default="demo_output", help="where node logs go (default demo_output/)")
    ap.add_argument("--timeout", type=float, default=30.0, help="bound of each wait, s (default 30)")
    args = ap.parse_args(argv)
    if args.frames < 1 or args.rate <= 0 or args.timeout <= 0:
        ap.error("--frames must be >= 1, --rate and --timeout > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    env = apply_ros_env()  # before rclpy.init: this process and the nodes share the domain
    log_dir = Path(args.output_dir) / "logs"
    print(f"[demo] ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; logs in {log_dir}/",
          flush=True)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Imu, JointState
    from pip_msgs.msg import BodyKinematics, ImuFrame

    from pip_bringup_scripts.ros_wait import ReadyWatcher, spin_until, wait_for_matches
    from pip_kinematics.core.skeleton import IMU_SITES
    from pip_kinematics.ros.node_common import STREAM_QOS

    procs: list[ManagedProcess] = []
    codes: dict[str, int] = {}
    received = {"/pip/imu_frame": 0, "/pip/body_kinematics": 0, "/pip/joint_states": 0}
    ok = False
    rclpy.init()
    node = rclpy.create_node("pip_demo")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        for package, exe in NODES:
            procs.append(start_node(package, exe, env=env, log_dir=log_dir))
            print(f"[demo] started {package}/{exe} (pid {procs[-1].pid})", flush=True)

        counted_from_ns = [None]  # frames stamped before this are warm-up frames

        def counter(topic):
            def cb(msg):
                stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                if counted_from_ns[0] is None:
                    warmup[topic] += 1
                elif stamp_ns >= counted_from_ns[0]:
                    received[topic] += 1
            return cb

        warmup = dict.fromkeys(received, 0)
        subs = [node.create_subscription(ImuFrame, "/pip/imu_frame", counter("/pip/imu_frame"), STREAM_QOS),
                node.create_subscription(BodyKinematics, "/pip/body_kinematics", counter("/pip/body_kinematics"),
                                         STREAM_QOS),
                node.create_subscription(JointState, "/pip/joint_states", counter("/pip/joint_states"), 10)]
        pubs = [node.create_publisher(Imu, f"/pip/imu/{site}", 10) for site in IMU_SITES]
        ready = ReadyWatcher(node, [exe for _pkg, exe in NODES])

        def publish_frame():
            stamp = node.get_clock().now().to_msg()
            for site, pub in zip(IMU_SITES, pubs):
                msg = Imu()
                msg.header.stamp = stamp
                msg.header.frame_id = f"imu_{site}_link"
                msg.orientation.w = 1.0  # identity: sensor frame = its reference frame
                msg.linear_acceleration.z = 9.81  # specific force of a sensor at rest, m/s^2
                pub.publish(msg)
            return stamp

        t0 = time.monotonic()
        if not spin_until(executor, lambda: ready.all_ready or any(p.poll() is not None for p in procs),
                          args.timeout) or not ready.all_ready:
            dead = [p.name for p in procs if p.poll() is not None]
            print(f"[demo] nodes not ready after {args.timeout:.0f} s: {ready.not_ready()} (exited: {dead})",
                  flush=True)
            return 1
        if not wait_for_matches(executor, pubs + subs, args.timeout):
            print("[demo] discovery did not complete in time", flush=True)
            return 1
        # Each node is subscribed, but node-to-node links may still be discovering (reliable volatile topics drop
        # what is sent before they match): send warm-up frames until one comes out of physics.
        n_warmup = 0
        deadline = time.monotonic() + args.timeout
        while warmup["/pip/joint_states"] == 0 and time.monotonic() < deadline:
            publish_frame()
            n_warmup += 1
            spin_until(executor, lambda: warmup["/pip/joint_states"] > 0, 0.1)
        if warmup["/pip/joint_states"] == 0:
            print(f"[demo] no frame came through the pipeline in {args.timeout:.0f} s", flush=True)
            return 1
        print(f"[demo] nodes ready after {time.monotonic() - t0:.1f} s (pipeline answered after {n_warmup} warm-up "
              f"frame(s)); publishing {args.frames} frames at {args.rate:g} Hz", flush=True)

        period = 1.0 / args.rate
        start = time.monotonic()
        counted_from_ns[0] = node.get_clock().now().nanoseconds
        for i in range(args.frames):
            publish_frame()
            next_t = start + (i + 1) * period
            while (left := next_t - time.monotonic()) > 0:
                executor.spin_once(timeout_sec=left)
        # wait for the tail: until every frame is in, or nothing new arrives for 2 s (bounded by --timeout)
        deadline = time.monotonic() + args.timeout
        last, last_change = -1, time.monotonic()
        while received["/pip/joint_states"] < args.frames and time.monotonic() < deadline:
            if received["/pip/joint_states"] != last:
                last, last_change = received["/pip/joint_states"], time.monotonic()
            elif time.monotonic() - last_change > 2.0:
                break
            executor.spin_once(timeout_sec=0.05)
        for topic, n in received.items():
            print(f"[demo] received on {topic}: {n}/{args.frames}", flush=True)
        ok = received["/pip/joint_states"] == args.frames
    except KeyboardInterrupt:
        print("[demo] interrupted", flush=True)
    finally:
        codes = stop_all(procs, timeout=10.0, kill_timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        for p in procs:
            final = [line for line in p.read_log().splitlines() if "final counts:" in line and line.startswith("[")]
            print(f"[demo] {p.name}: exit code {codes.get(p.name)}; {final[-1] if final else 'no final counts'}",
                  flush=True)
    ok = ok and all(code == 0 for code in codes.values())
    print("[demo] OK: the stream went imu -> imu_ingest -> kinematics -> physics (node shells: headers only, "
          "no estimate yet)" if ok else "[demo] FAILED", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
