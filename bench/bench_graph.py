"""Graph benchmarks: DDS round trip, lockstep floor and real-time factor, recorded vs unrecorded
speed, recorder throughput.

Run: ``python bench/bench_graph.py [--only dds floor rtf recorder]`` (a few minutes; prints a
Markdown table).  Every process
it starts runs in its own ROS domain and process group and is ended by its id.
"""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from uw_manipulator.bag import BagWriter
from uw_manipulator.launcher import node_command, node_env, run_graph
from uw_manipulator.paths import config_file

HERE = Path(__file__).resolve().parent
DOMAIN = 60 + os.getpid() % 30


def round_trip_us(spinner: str, n=3000) -> tuple[float, float]:
    """Mean round trip and the sender's CPU per round trip (µs), ``bench/pingpong.py``."""
    env = node_env(DOMAIN)
    script = str(HERE / "pingpong.py")
    b = subprocess.Popen([sys.executable, script, "b", "0", spinner], env=env,
                         start_new_session=True)
    try:
        out = subprocess.run([sys.executable, script, "a", str(n), spinner], env=env,
                             capture_output=True, text=True, timeout=120)
        wall, cpu = out.stdout.strip().splitlines()[-1].split()
        return float(wall), float(cpu)
    finally:
        os.killpg(b.pid, signal.SIGINT)
        b.wait(20)


UDP_ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    d, a = s.recvfrom(100)
    s.sendto(d, a)
"""


def udp_round_trip_us(n=5000) -> float:
    """Round trip of a 40-byte UDP datagram between two Python processes: the OS floor."""
    echo = subprocess.Popen([sys.executable, "-c", UDP_ECHO], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        port = int(echo.stdout.readline())
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for k in range(n + 100):
            if k == 100:
                t0 = time.perf_counter()
            s.sendto(b"x" * 40, ("127.0.0.1", port))
            s.recvfrom(100)
        return (time.perf_counter() - t0) / n * 1e6
    finally:
        os.killpg(echo.pid, signal.SIGKILL)
        echo.wait(10)


def lockstep_floor(order: str, steps=10000) -> dict:
    """``bench/lockstep_floor.py``: the graph's messages per step with no work in the nodes."""
    env = node_env(DOMAIN)
    script = str(HERE / "lockstep_floor.py")
    others = [subprocess.Popen([sys.executable, script, role], env=env, start_new_session=True)
              for role in ("controller", "trajectory")]
    try:
        out = subprocess.run([sys.executable, script, "plant", "--steps", str(steps),
                              "--order", order], env=env, capture_output=True, text=True,
                             timeout=120)
        m = re.search(r"rtf ([0-9.]+) cycle ([0-9.]+)", out.stdout)
        if m is None:
            raise RuntimeError(f"lockstep_floor.py plant: {out.stdout}{out.stderr}")
        return {"rtf": float(m.group(1)), "cycle_us": float(m.group(2))}
    finally:
        for p in others:
            os.killpg(p.pid, signal.SIGINT)
        for p in others:
            p.wait(20)


def lockstep(kind: str, tmp: Path, duration=10.0, record=False, fast=False,
             on_stats=None) -> dict:
    """One lockstep run through ``run_graph``; real-time factor and cycle from the plant's last
    ``~/stats`` (seen by a :class:`RunMonitor`, as ``uw-manipulator run`` sees them), each of
    which is also given to ``on_stats(values)`` if given."""
    from uw_manipulator.nodes.monitor import RunMonitor

    files = [str(config_file("paper.yaml"))] + ([str(config_file("fast.yaml"))] if fast else [])
    run_dir = tmp / f"rtf_{kind}_{'bag' if record else 'nobag'}_{'fast' if fast else '1ms'}"
    last = {}

    def seen(values):
        last.update(values)
        if on_stats is not None:
            on_stats(values)
    out = run_graph(kind, files, run_dir, duration=duration, domain_id=DOMAIN,
                    bag=run_dir / "bag" if record else None,
                    monitor=lambda g: RunMonitor(seen, DOMAIN))
    if out.code:
        raise RuntimeError(out.message)
    steps, sim, wall = int(last["steps"]), float(last["sim_time_s"]), float(last["wall_time_s"])
    return {"rtf": sim / wall, "cycle_us": wall / steps * 1e6, "wall": out.wall, "steps": steps,
            "plant_done": out.plant_done, "all_done": out.all_done}


BLASTER = """
import sys, time, rclpy
from rclpy.duration import Duration
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray
from uw_manipulator.nodes._common import DATA_QOS
n, size, rate = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
rclpy.init(); node = rclpy.create_node('blaster')
pub = node.create_publisher(Float64MultiArray, '/blast', DATA_QOS)
while pub.get_subscription_count() < 1:
    rclpy.spin_once(node, timeout_sec=0.01)
data = serialize_message(Float64MultiArray(data=[0.5] * size))
# The first message, acknowledged before the timed rest: the recorder's reader has matched us
# (a writer may see its reader before the reader sees it; what it sends meanwhile is lost).
pub.publish(data)
pub.wait_for_all_acked(Duration(seconds=30))
t0 = time.perf_counter()
for i in range(1, n):
    if rate > 0:
        # Sleep once ahead by a millisecond (a burst of rate/1000 messages, then a rest), as a
        # real publisher does: a spinning pacer would take a whole core of the two.
        ahead = i / rate - (time.perf_counter() - t0)
        if ahead > 0.001:
            time.sleep(ahead)
    pub.publish(data)
sent = time.perf_counter() - t0
pub.wait_for_all_acked(Duration(seconds=30))
print(f"sent {n - 1} in {sent:.3f} s")
"""


def recorder_throughput(tmp: Path, compression: str, n=20000, size=16, rate=0.0) -> dict:
    """A publisher sends ``n`` messages of ``8 size + 8`` bytes at ``rate`` msg/s (0: as fast
    as it can) to a recorder; what reached the bag, what was lost, at which rate."""
    from uw_manipulator.bag import iter_messages, read_metadata

    env = node_env(DOMAIN)
    bag = tmp / f"blast_{compression}_{size}_{int(rate)}"
    rec = subprocess.Popen(node_command("recorder", [
        "-p", f"bag:={bag}", "-p", f"compression:={compression}", "-p", "discovery_period:=0.0",
        "-p", "subscribe_at_start:=['/blast=std_msgs/msg/Float64MultiArray']"]),
        env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out = subprocess.run([sys.executable, "-c", BLASTER, str(n), str(size), str(rate)],
                             env=env, timeout=300, capture_output=True, text=True)
        sent_s = float(out.stdout.split()[3])      # the n - 1 after the first
    finally:
        os.killpg(rec.pid, signal.SIGINT)
        rec.wait(60)
    recorded = sum(1 for _ in iter_messages(bag, ["/blast"]))
    custom = read_metadata(bag)["custom_data"]
    lost = int(custom["lost_messages_total"])
    # Sent before the first that reached the recorder (its reader matched the writer late).
    early = json.loads(custom.get("missed_before_first", "{}")).get("/blast", 0)
    return {"recorded": recorded, "lost": lost, "early": early, "sent_rate": (n - 1) / sent_s,
            "mb_s": recorded * (8 * size + 8) / 1e6 / sent_s,
            "file_mb": (bag / f"{bag.name}_0.mcap").stat().st_size / 1e6}


def writer_only(tmp: Path, compression: str, n=200000, size=16, batch=0) -> tuple:
    """Messages/s and MB/s of the bag writer alone: ``write`` one message at a time (mcap's
    ``add_message``), or ``write_many`` in batches of ``batch`` (the recorder's way)."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray
    data = serialize_message(Float64MultiArray(data=[0.5] * size))
    w = BagWriter(tmp / f"w_{compression}_{batch}", compression=compression)
    info = w.add_topic("/x", "std_msgs/msg/Float64MultiArray")
    t0 = time.perf_counter()
    if batch:
        for start in range(0, n, batch):
            w.write_many([(info, data, i, i) for i in range(start, min(n, start + batch))])
    else:
        for i in range(n):
            w.write("/x", data, i)
    w.close()
    dt = time.perf_counter() - t0
    return n / dt, n * len(data) / dt / 1e6


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--only", nargs="+", default=["dds", "floor", "rtf", "recorder"],
                    choices=["dds", "floor", "rtf", "recorder"])
    args = ap.parse_args(argv)
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}; domain {DOMAIN}")
    print("\n| measure | value |\n|---|---|")
    rtt = None
    if "dds" in args.only or "floor" in args.only:
        udp = udp_round_trip_us()
        rtt_ex, cpu_ex = round_trip_us("rclpy")
        rtt, cpu = round_trip_us("waitloop")
        print(f"| UDP round trip between two Python processes (the OS floor) | {udp:.0f} µs |")
        print(f"| DDS round trip between two rclpy processes, rclpy.spin (Fast DDS, reliable) | "
              f"{rtt_ex:.0f} µs ({cpu_ex:.0f} µs CPU in the sender) |")
        print(f"| DDS round trip between two rclpy processes, WaitLoop (what the nodes use) | "
              f"{rtt:.0f} µs ({cpu:.0f} µs CPU in the sender) |", flush=True)
    if "floor" in args.only:
        for order in ("clock-first", "state-first"):
            r = lockstep_floor(order)
            print(f"| lockstep message pattern with no work in the nodes ({order}, "
                  f"bench/lockstep_floor.py): real-time factor | {r['rtf']:.2f} "
                  f"(cycle {r['cycle_us']:.0f} µs = {r['cycle_us'] / rtt:.1f} round trips) |",
                  flush=True)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if "rtf" in args.only:
            for kind in ("smc", "fsmc", "bsmc", "ctpd"):
                r = lockstep(kind, tmp)
                print(f"| lockstep {kind.upper()}, dt = 1 ms, 10 s: real-time factor | "
                      f"{r['rtf']:.2f} (cycle {r['cycle_us']:.0f} µs) |", flush=True)
            for fast, dur in ((False, 10.0), (True, 2.0)):
                label = "0.1 ms" if fast else "1 ms"
                free = lockstep("fsmc", tmp, duration=dur, fast=fast)
                rec = lockstep("fsmc", tmp, duration=dur, fast=fast, record=True)
                print(f"| lockstep FSMC, dt = {label}, {dur:g} s: unrecorded / recorded | "
                      f"{free['rtf']:.3f} / {rec['rtf']:.3f} (recorded at "
                      f"{rec['rtf'] / free['rtf']:.2f}× the unrecorded speed; cycle "
                      f"{free['cycle_us']:.0f} / {rec['cycle_us']:.0f} µs) |", flush=True)
                print(f"| ... whole run, start to every process gone: unrecorded / recorded | "
                      f"{free['wall']:.1f} / {rec['wall']:.1f} s (all gone "
                      f"{free['all_done'] - free['plant_done']:.2f} / "
                      f"{rec['all_done'] - rec['plant_done']:.2f} s after the plant) |",
                      flush=True)
        if "recorder" in args.only:
            for comp in ("none", "zstd"):
                for batch in (0, 100):
                    rate, mbs = writer_only(tmp, comp, batch=batch)
                    how = f"write_many of {batch}" if batch else "write one by one"
                    print(f"| bag writer alone, {comp}, 144 B messages, {how} | "
                          f"{rate:,.0f} msg/s, {mbs:.1f} MB/s |", flush=True)
            for size, n, rates in ((16, 60000, (10000, 20000, 30000, 40000, 0)),
                                   (1250, 10000, (5000, 0))):
                for rate in rates:
                    r = recorder_throughput(tmp, "zstd", n=n, size=size, rate=rate)
                    what = f"paced at {rate:,} msg/s" if rate else "as fast as it can"
                    print(f"| recorder, zstd, {8 * size + 8} B messages, publisher {what} | "
                          f"{r['sent_rate']:,.0f} msg/s sent ({r['mb_s']:.1f} MB/s recorded): "
                          f"{r['recorded']} recorded, {r['lost']} lost, {r['early']} sent "
                          "before the first that reached it |", flush=True)


if __name__ == "__main__":
    main()
