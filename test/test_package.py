"""The installed layout that `ros2 run` relies on, and package metadata."""

import os
import signal
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from uw_manipulator.cli import EXECUTABLES
from conftest import REPO

PREFIX = Path(sys.prefix)


def test_ament_layout_installed_by_pip():
    assert (PREFIX / "share/ament_index/resource_index/packages/uw_manipulator").is_file()
    assert (PREFIX / "share/uw_manipulator/package.xml").is_file()
    assert (PREFIX / "share/uw_manipulator/config/paper.yaml").is_file()
    assert (PREFIX / "share/uw_manipulator/launch/uw_manipulator.launch.py").is_file()
    for exe in EXECUTABLES:
        path = PREFIX / "lib/uw_manipulator" / exe
        assert path.is_file() and os.access(path, os.X_OK), path


@pytest.mark.parametrize("exe", EXECUTABLES)
def test_each_installed_executable_starts_its_node(graph, tmp_path, exe):
    graph.env["PATH"] = f"{PREFIX / 'bin'}{os.pathsep}{graph.env.get('PATH', '')}"
    graph.env["AMENT_PREFIX_PATH"] = str(PREFIX)
    args = ["--ros-args"]
    if exe == "recorder":
        args += ["-p", f"bag:={tmp_path / 'bag'}"]
    if exe == "player":
        from uw_manipulator.bag import BagWriter
        w = BagWriter(tmp_path / "empty")
        w.close()
        args += ["-p", f"bag:={tmp_path / 'empty'}", "-p", "loop:=true"]
    node_name = exe
    p = graph.node(exe, cmd=[str(PREFIX / "lib/uw_manipulator" / exe), *args])
    assert p.wait_for(rf"\[{node_name}\]", 60), p.text()
    p.signal(signal.SIGINT)
    assert p.wait(30) == 0, p.text()


def test_package_xml_is_format_3_ament_python():
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.get("format") == "3" and root.findtext("name") == "uw_manipulator"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "std_msgs", "sensor_msgs", "trajectory_msgs", "rosgraph_msgs"} <= deps


def test_setup_cfg_puts_scripts_in_lib():
    text = (REPO / "setup.cfg").read_text()
    assert "script_dir=$base/lib/uw_manipulator" in text
    assert "install_scripts=$base/lib/uw_manipulator" in text


def test_launch_file_compiles():
    src = (REPO / "launch/uw_manipulator.launch.py").read_text()
    compile(src, "uw_manipulator.launch.py", "exec")
