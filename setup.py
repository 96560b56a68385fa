"""ament_python package uw_manipulator (colcon build, or pip install into a venv).

The node executables are launcher scripts installed as data files to ``lib/uw_manipulator/``:
unlike ``setup.cfg`` script dirs, data files are honoured by pip too, so ``ros2 run`` finds them
in a venv whose prefix is on ``AMENT_PREFIX_PATH``, and they run with the installing interpreter
(see :class:`InstallData`).  Editable installs copy no data files: use a regular install.
"""

import runpy
import sys
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

try:
    from setuptools.command.install_data import install_data
except ImportError:             # setuptools < 69
    from distutils.command.install_data import install_data

# The names every layer shares, read without importing the package (its dependencies may not be
# installed yet).
NAMES = runpy.run_path(str(Path(__file__).resolve().parent / "uw_manipulator" / "names.py"))
package_name = NAMES["PACKAGE"]
EXECUTABLES = NAMES["EXECUTABLES"]



class InstallData(install_data):
    """Data files, and the interpreter in the node launchers' first line.

    The launchers in ``lib/uw_manipulator`` start with a ``/bin/sh`` preamble that runs the
    Python of the prefix they are installed in (what a wheel installed by pip needs: pip copies
    data files as they are).  An install that runs this very code in its target interpreter
    (``setup.py install``, as colcon does) writes that interpreter into the first line instead,
    as pip and colcon do for console scripts.
    """

    def run(self):
        super().run()
        if "bdist_wheel" in self.distribution.command_obj:
            return                  # building a wheel: the target interpreter is not known
        for out in self.get_outputs():
            path = Path(out)
            if path.parent.name == package_name and path.parent.parent.name == "lib":
                lines = path.read_text().splitlines(keepends=True)
                if lines and lines[0].startswith("#!/bin/sh"):
                    lines[0] = f"#!{sys.executable}\n"
                    path.write_text("".join(lines))


setup(
    name=package_name,
    cmdclass={"install_data": InstallData},
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", sorted(glob("config/*.yaml"))),
        ("share/" + package_name + "/config/studies", sorted(glob("config/studies/*.yaml"))),
        ("share/" + package_name + "/launch", sorted(glob("launch/*.py"))),
        ("lib/" + package_name, ["scripts/" + exe for exe in EXECUTABLES]),
    ],
    python_requires=">=3.11",
    install_requires=[
        "numpy>=1.26",
        "scipy>=1.11",
        "numba>=0.60",
        "scikit-fuzzy>=0.5",
        "networkx>=3",
        "pyyaml>=6",
        "matplotlib>=3.8",
        "mcap>=1.6",  # Writer.flush
        "mcap-ros2-support>=0.5",
        # Studies (uw-manipulator sweep / tune); imported only by those commands.
        "dask[distributed]>=2024.1",
        "optuna>=3.5",
        "pyarrow>=14",
        "tqdm>=4.66",
        "zstandard>=0.21",  # MCAP chunks, read directly by bag.reader
        "lz4>=4",
        "pillow>=10.1",  # arms.gif (ImageFont.load_default(size))
    ],
    extras_require={
        # On a ROS 2 Jazzy install from apt these come with ROS; in a plain venv, take the wheels.
        "ros": ["ros-jazzy-rclpy[fastrtps]==7.1.6", "ros-jazzy-common-interfaces==5.3.6"],
        "test": ["pytest>=8", "pytest-timeout>=2.3", "hypothesis>=6", "pin>=3", "rosbags>=0.10",
                 "ruff>=0.5", "selenium>=4.11",  # selenium: the report test in Chromium
                 "pytest-xdist>=3.5", "wheel"],  # wheel: test_package builds one
    },
    zip_safe=False,
    maintainer="uw_manipulator developers",
    maintainer_email="dev@uw-manipulator.invalid",
    description="Underwater two-link manipulator simulation with SMC and fuzzy SMC on ROS 2",
    license="Apache-2.0",
    entry_points={"console_scripts": ["uw-manipulator = uw_manipulator.cli:entry"]},
)
