"""Graph benchmarks: DDS round trip, lockstep floor and real-time factor, recorder throughput.

Run: ``python bench/bench_graph.py`` (about 2 min; prints a Markdown table).  Every process
it starts runs in its own ROS domain and process group and is ended by its id.
"""

import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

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


def lockstep(kind: str, tmp: Path, duration=10.0, record=False) -> dict:
    run_dir = tmp / f"rtf_{kind}_{'bag' if record else 'nobag'}"
    out = run_graph(kind, [str(config_file("paper.yaml"))], run_dir, duration=duration,
                    domain_id=DOMAIN, bag=run_dir / "bag" if record else None)
    if out.code:
        raise RuntimeError(out.message)
    text = (run_dir / "plant.log").read_text()
    m = re.search(r"steps=(\d+), sim_time_s=([0-9.]+), wall_time_s=([0-9.]+)", text)
    steps, sim, wall = int(m.group(1)), float(m.group(2)), float(m.group(3))
    return {"rtf": sim / wall, "cycle_us": wall / steps * 1e6}


BLASTER = """
import sys, time, rclpy
from std_msgs.msg import Float64MultiArray
from uw_manipulator.nodes._common import DATA_QOS
n, size = int(sys.argv[1]), int(sys.argv[2])
rclpy.init(); node = rclpy.create_node('blaster')
pub = node.create_publisher(Float64MultiArray, '/blast', DATA_QOS)
while pub.get_subscription_count() < 1: time.sleep(0.05)
time.sleep(1.0)
msg = Float64MultiArray(data=[0.5] * size)
for i in range(n):
    pub.publish(msg)
time.sleep(2.0)
"""


def recorder_throughput(tmp: Path, compression: str, n=20000, size=16) -> tuple:
    env = node_env(DOMAIN)
    bag = tmp / f"blast_{compression}_{size}"
    rec = subprocess.Popen(node_command("recorder", [
        "-p", f"bag:={bag}", "-p", f"compression:={compression}",
        "-p", "subscribe_at_start:=['/blast=std_msgs/msg/Float64MultiArray']"]),
        env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        subprocess.run([sys.executable, "-c", BLASTER, str(n), str(size)], env=env, timeout=300)
    finally:
        os.killpg(rec.pid, signal.SIGINT)
        rec.wait(30)
    from uw_manipulator.bag import iter_messages
    times = [t for _, _, t, _ in iter_messages(bag)]
    span = (times[-1] - times[0]) / 1e9
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    mb = (n * (8 * size + 8)) / 1e6
    size_on_disk = (bag / f"{bag.name}_0.mcap").stat().st_size
    return meta["message_count"], len(times) / span, mb / span, size_on_disk


def writer_only(tmp: Path, compression: str, n=200000, size=16) -> tuple:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray
    data = serialize_message(Float64MultiArray(data=[0.5] * size))
    w = BagWriter(tmp / f"w_{compression}", compression=compression)
    w.add_topic("/x", "std_msgs/msg/Float64MultiArray")
    t0 = time.perf_counter()
    for i in range(n):
        w.write("/x", data, i)
    w.close()
    dt = time.perf_counter() - t0
    return n / dt, n * len(data) / dt / 1e6


def main():
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}; domain {DOMAIN}")
    udp = udp_round_trip_us()
    rtt_ex, cpu_ex = round_trip_us("rclpy")
    rtt, cpu = round_trip_us("waitloop")
    print("\n| measure | value |\n|---|---|")
    print(f"| UDP round trip between two Python processes (the OS floor) | {udp:.0f} µs |")
    print(f"| DDS round trip between two rclpy processes, rclpy.spin (Fast DDS, reliable) | "
          f"{rtt_ex:.0f} µs ({cpu_ex:.0f} µs CPU in the sender) |")
    print(f"| DDS round trip between two rclpy processes, WaitLoop (what the nodes use) | "
          f"{rtt:.0f} µs ({cpu:.0f} µs CPU in the sender) |")
    for order in ("clock-first", "state-first"):
        r = lockstep_floor(order)
        print(f"| lockstep message pattern with no work in the nodes ({order}, "
              f"bench/lockstep_floor.py): real-time factor | {r['rtf']:.2f} "
              f"(cycle {r['cycle_us']:.0f} µs = {r['cycle_us'] / rtt:.1f} round trips) |")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for kind in ("smc", "fsmc", "bsmc", "ctpd"):
            r = lockstep(kind, tmp)
            print(f"| lockstep {kind.upper()}, dt = 1 ms, 10 s: real-time factor | {r['rtf']:.2f} "
                  f"(cycle {r['cycle_us']:.0f} µs = {r['cycle_us'] / rtt:.1f} round trips) |")
        r = lockstep("fsmc", tmp, record=True)
        print(f"| lockstep FSMC with the recorder | {r['rtf']:.2f} "
              f"(cycle {r['cycle_us']:.0f} µs) |")
        for comp in ("none", "lz4", "zstd"):
            rate, mbs = writer_only(tmp, comp)
            print(f"| bag writer alone, {comp}, 144 B messages | {rate:,.0f} msg/s, "
                  f"{mbs:.1f} MB/s |")
        for comp in ("none", "zstd"):
            for size in (16, 1250):
                count, rate, mbs, fsize = recorder_throughput(tmp, comp, size=size,
                                                              n=20000 if size < 100 else 5000)
                print(f"| recorder via raw subscription, {comp}, {8 * size + 8} B messages | "
                      f"{rate:,.0f} msg/s, {mbs:.1f} MB/s, {count} recorded, file "
                      f"{fsize / 1e6:.2f} MB |")


if __name__ == "__main__":
    main()
