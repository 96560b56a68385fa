"""The installed layout that `ros2 run` relies on, and package metadata."""

import os
import signal
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from uw_manipulator.names import EXECUTABLES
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
    p = graph.node(exe, cmd=[str(PREFIX / "lib/uw_manipulator" / exe), *args])
    probe = graph.probe()
    assert probe.spin_until(lambda: exe in probe.node.get_node_names(), 60), p.text()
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


@pytest.mark.parametrize("exe", EXECUTABLES)
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_prints_the_parameters_and_exits_0(exe, flag):
    """`ros2 run uw_manipulator <exe> --help` prints what the node does and its parameters
    instead of starting it."""
    import subprocess

    from uw_manipulator.schema import SCHEMAS

    r = subprocess.run([str(PREFIX / "lib/uw_manipulator" / exe), flag], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: ros2 run uw_manipulator {exe}")
    for p in SCHEMAS[exe]:
        assert f"  {p.name} " in r.stdout, p.name
    assert "default" in r.stdout and "allowed" in r.stdout


def test_installed_scripts_run_without_an_activated_venv(tmp_path):
    """`venv/bin/ros2 run uw_manipulator plant` with the venv not activated: PATH has no venv
    and no uw_manipulator, yet the launcher finds the interpreter it was installed with."""
    import subprocess

    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "LANG": "C.UTF-8"}
    r = subprocess.run([str(PREFIX / "lib/uw_manipulator/plant"), "--help"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: ros2 run uw_manipulator plant")


def _copy_project(dst: Path) -> Path:
    import shutil

    dst.mkdir(parents=True, exist_ok=True)
    for name in ("setup.py", "setup.cfg", "package.xml", "README.md"):
        shutil.copy(REPO / name, dst / name)
    for name in ("uw_manipulator", "scripts", "config", "launch", "resource"):
        shutil.copytree(REPO / name, dst / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    return dst


def test_setup_install_writes_its_interpreter_into_the_launchers(tmp_path):
    """`setup.py install` (what colcon runs) puts the installing interpreter in the first line;
    a wheel (what pip installs) keeps the preamble that finds the prefix's interpreter."""
    import subprocess
    import zipfile

    src = _copy_project(tmp_path / "src")
    r = subprocess.run([sys.executable, "setup.py", "-q", "install_data", "-d",
                        str(tmp_path / "inst")], cwd=src, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    for exe in EXECUTABLES:
        first = (tmp_path / "inst/lib/uw_manipulator" / exe).read_text().splitlines()[0]
        assert first == f"#!{sys.executable}", (exe, first)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "--no-build-isolation", "-w", str(tmp_path / "whl"), str(src)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    wheel = next((tmp_path / "whl").glob("*.whl"))
    with zipfile.ZipFile(wheel) as z:
        name = next(n for n in z.namelist() if n.endswith("data/lib/uw_manipulator/plant"))
        assert z.read(name).decode().startswith("#!/bin/sh\n")


def test_setup_warms_the_kernels_of_the_installed_package():
    """setup.sh's warm-up, run as setup.sh runs it (from the checkout), compiles the kernels of
    the installed package, which the commands and nodes import: numba caches kernels per
    source directory, and a plain ``python -m`` from the checkout had warmed the checkout's
    copy, so the first run and the first tests compiled everything again (~20 s)."""
    import importlib.metadata
    import shlex
    import subprocess

    lines = [line for line in (REPO / "setup.sh").read_text().splitlines()
             if "uw_manipulator.warmup" in line and not line.lstrip().startswith("#")]
    assert len(lines) == 1, lines
    cmd = shlex.split(lines[0])
    assert cmd[0] == ".venv/bin/python", cmd
    cmd[0] = sys.executable              # the venv the tests run in
    installed = importlib.metadata.distribution("uw_manipulator").locate_file("uw_manipulator")
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"kernels of {Path(installed).resolve()} compiled into" in r.stdout, \
        (r.stdout, str(installed))
