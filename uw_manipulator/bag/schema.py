"""Message definitions and QoS strings as rosbag2 (Jazzy) writes them into a bag (no rclpy)."""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import yaml

from uw_manipulator.bag import BagError

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
              "int32", "uint32", "int64", "uint64", "string", "wstring"}
_INF_DURATION = {"sec": 2147483647, "nsec": 4294967295}


def msg_search_dirs() -> list[Path]:
    """``share/`` directories that may hold ``<pkg>/msg/<Name>.msg``."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, "/opt/ros/jazzy"]
    return [Path(p) / "share" for p in prefixes if (Path(p) / "share").is_dir()]


def _msg_text(msgtype: str) -> str:
    pkg, _, name = msgtype.partition("/msg/")
    for d in msg_search_dirs():
        f = d / pkg / "msg" / f"{name}.msg"
        if f.exists():
            return f.read_text()
    raise BagError(f"no .msg definition found for {msgtype} (looked under "
                   f"{', '.join(str(d) for d in msg_search_dirs())})")


def _dependencies(msgtype: str, text: str) -> list[str]:
    """Message types a .msg text refers to (constants and defaults have primitive types)."""
    pkg = msgtype.partition("/msg/")[0]
    deps = []
    for line in text.splitlines():
        parts = line.split("#", 1)[0].split()
        if len(parts) < 2:
            continue
        base = re.sub(r"(<=\d+)?(\[[^\]]*\])?$", "", parts[0])
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        if base == "Header":
            deps.append("std_msgs/msg/Header")
        elif "/" in base:
            deps.append(f"{base.split('/')[0]}/msg/{base.split('/')[-1]}")
        else:
            deps.append(f"{pkg}/msg/{base}")
    return deps


def message_definition(msgtype: str) -> str:
    """The full ``ros2msg`` definition: the type's text, then each dependency once, each after
    a line of 80 '=' and ``MSG: pkg/Name`` (the format rosbag2 writes)."""
    main = _msg_text(msgtype)
    out, seen, queue = [main.rstrip("\n")], {msgtype}, _dependencies(msgtype, main)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_text(dep)
        pkg, _, name = dep.partition("/msg/")
        out.append("=" * 80 + f"\nMSG: {pkg}/{name}\n" + text.rstrip("\n"))
        queue += _dependencies(dep, text)
    return "\n".join(out) + "\n"


def qos_yaml(reliable: bool = True, transient_local: bool = False, depth: int = 1000) -> str:
    """``offered_qos_profiles`` as rosbag2 (Jazzy) serialises it: a YAML list in a string."""
    prof = {"history": "keep_last", "depth": depth,
            "reliability": "reliable" if reliable else "best_effort",
            "durability": "transient_local" if transient_local else "volatile",
            "deadline": dict(_INF_DURATION), "lifespan": dict(_INF_DURATION),
            "liveliness": "automatic", "liveliness_lease_duration": dict(_INF_DURATION),
            "avoid_ros_namespace_conventions": False}
    return yaml.safe_dump([prof], sort_keys=False)
