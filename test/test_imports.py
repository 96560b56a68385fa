"""A process imports only what it uses: start-up time is import time."""

import json
import subprocess
import sys

import pytest

HEAVY = ("numba", "skfuzzy", "scipy", "matplotlib", "rclpy")

PROBE = """
import json, sys
{code}
print(json.dumps(sorted(m for m in {heavy!r} if m in sys.modules)))
"""


def loaded_after(code: str) -> list[str]:
    r = subprocess.run([sys.executable, "-P", "-c", PROBE.format(code=code, heavy=HEAVY)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("code", [
    "import uw_manipulator.launcher",
    "import uw_manipulator.graphspec, uw_manipulator.names",
    "from uw_manipulator import cli; cli.build_parser().parse_args("
    "['run', '--controller', 'fsmc', '--duration', '1'])",
    "from uw_manipulator import schema; schema.node_params(schema.load_yaml([]), 'plant')",
    # A command a warm server runs: the client side only (the server has the rest loaded).
    "import uw_manipulator.serverlink, uw_manipulator.nodes._server",
    # The nodes' reading of serialized messages is pure core.
    "import uw_manipulator.serialized, uw_manipulator.bag.logtime",
])
def test_launcher_and_argument_parsing_load_no_heavy_module(code):
    assert loaded_after(code) == []


@pytest.mark.parametrize("module", ["uw_manipulator.nodes.recorder",
                                    "uw_manipulator.nodes.player"])
def test_recorder_and_player_load_no_numerics(module):
    assert set(loaded_after(f"import {module}")) <= {"rclpy"}


def test_a_node_asked_for_help_loads_nothing_heavy():
    code = ("import io, contextlib\nfrom uw_manipulator.nodes import _boot\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    assert _boot.run('fsmc_controller', ['--help']) == 0")
    assert loaded_after(code) == []


def test_warmup_loads_every_kernel_the_runs_call_without_rclpy():
    """setup.sh's ``python -m uw_manipulator.warmup``: afterwards the kernels of the nodes,
    of simulate's compiled loop and of the studies are compiled (or loaded from the cache)."""
    code = ("from uw_manipulator import warmup, _kernels as K; warmup.warm_all(); "
            "print(json.dumps({n: len(getattr(K, n).signatures) for n in ("
            "'integrate', 'control_step', 'trajectory_eval', 'closed_loop', "
            "'torque_breakdown')}))")
    r = subprocess.run([sys.executable, "-P", "-c", PROBE.format(code="import json\n" + code,
                                                           heavy=HEAVY)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert all(n >= 1 for n in json.loads(lines[-2]).values()), lines[-2]
    assert "rclpy" not in json.loads(lines[-1])
