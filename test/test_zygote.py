"""uw_manipulator.nodes._zygote and the node's start: what a fork inherits is frozen, so no
garbage collection in a node walks (and copies, page by page) its parent's objects.

Each check runs in a fresh interpreter: the zygote's preload refuses a process with Fast DDS
loaded (this one has), and a fork from pytest's own process is best avoided.
"""

import json
import os
import subprocess
import sys

from graphutil import graph_env, next_domain


def python(code: str, env=None) -> dict:
    """Run ``code`` in a fresh interpreter; the JSON object its last output line prints."""
    r = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_preload_freezes_what_it_loaded_and_leaves_the_collector_on():
    got = python("import gc, json\n"
                 "from uw_manipulator.nodes import _zygote\n"
                 "_zygote.preload()\n"
                 "print(json.dumps({'enabled': gc.isenabled(), 'frozen': gc.get_freeze_count(),\n"
                 "                  'tracked': len(gc.get_objects())}))")
    assert got["enabled"] is True
    assert got["frozen"] > 50000          # numpy, numba, the kernels, our modules
    assert got["tracked"] < 1000, got


def test_a_forked_child_has_its_parents_objects_frozen():
    """... and garbage made before the fork is collected, not frozen for good."""
    got = python("import gc, json, os, weakref\n"
                 "from uw_manipulator.nodes import _zygote\n"
                 "kept = [[i] for i in range(20000)]\n"       # 20,000 tracked lists
                 "gc.disable()\n"                             # no collection but fork's own
                 "class Cycle: pass\n"
                 "c = Cycle(); c.me = c; dead = weakref.ref(c); del c\n"
                 "r, w = os.pipe()\n"
                 "pid = _zygote.fork()\n"
                 "if pid == 0:\n"
                 "    os.write(w, json.dumps({'frozen': gc.get_freeze_count(),\n"
                 "                            'tracked': len(gc.get_objects())}).encode())\n"
                 "    os._exit(0)\n"
                 "os.close(w)\n"
                 "child = json.loads(os.read(r, 1000))\n"
                 "os.waitpid(pid, 0)\n"
                 "print(json.dumps(dict(child, collected=dead() is None)))")
    assert got["frozen"] > 20000
    assert got["tracked"] < 1000, got
    assert got["collected"] is True


SPIN_PROBE = """
import gc, json
from uw_manipulator.nodes import _boot, _spin

def spin(self, after_round=None):
    # Stands in for the node's loop: what a collection would walk once the node runs.
    print(json.dumps({'frozen': gc.get_freeze_count(), 'tracked': len(gc.get_objects()),
                      'enabled': gc.isenabled()}), flush=True)

_spin.WaitLoop.spin = spin
_boot.run('trajectory', ['--ros-args', '-p', 'lookahead:=4'])
"""


def test_a_node_freezes_what_its_start_up_made_before_it_spins():
    """... with the collector off during its imports and construction, and on once it runs."""
    got = python(SPIN_PROBE, env=graph_env(next_domain()))
    assert got["enabled"] is True
    assert got["frozen"] > 20000          # rclpy, the messages, the node and its entities
    assert got["tracked"] < 2000, got


EARLY_PROBE = """
import json, os, sys
from uw_manipulator.nodes import _zygote

seen = []

def fork_child(req, close=()):
    # Stands in for the fork: which node, and whether numba was loaded by then.
    seen.append([req['exe'], 'numba' in sys.modules])
    return 2**22 + len(seen)        # no such child: the zygote's reaping ends at once

_zygote.fork_child = fork_child
r, w = os.pipe()
for exe in ('plant', 'trajectory', 'fsmc_controller', 'recorder'):
    req = {'name': exe, 'exe': exe, 'argv': [], 'log': os.devnull}
    os.write(w, (json.dumps(req) + '\\n').encode())
os.close(w)
os.dup2(r, 0)
sys.stdin = open(0)
code = _zygote.main()
print(json.dumps({'code': code, 'seen': seen}))
"""


def test_the_recorder_is_forked_before_the_numerics_are_loaded():
    """Requested last, as the launcher does, it still starts first: its participant is made
    while the zygote loads numba and the kernels; the others start once those are loaded."""
    got = python(EARLY_PROBE)
    assert got["code"] == 0
    assert got["seen"] == [["recorder", False], ["plant", True], ["trajectory", True],
                           ["fsmc_controller", True]]


TAKEN_DOWN_PROBE = """
import json, os, signal, sys, time
from uw_manipulator.nodes import _zygote
from uw_manipulator.stopsignals import STOP_SIGNALS

def child(req):                     # stands in for the recorder: stops at SIGTERM, exit 0
    signal.signal(signal.SIGTERM, lambda *a: os._exit(0))
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    # Short waits, as a node's: a signal that lands between Python's last look at its
    # signals and the sleep's system call is seen only when that call returns (it made
    # one run in ten take 30 s).
    for _ in range(300):
        time.sleep(0.1)
    os._exit(3)

def numerics():                     # the launcher stops the graph while numba loads
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(30)

_zygote.child = child
_zygote.PRELOAD = (_zygote.preload_light, numerics)
r, w = os.pipe()
for exe in ('plant', 'recorder'):
    req = {'name': exe, 'exe': exe, 'argv': [], 'log': os.devnull}
    os.write(w, (json.dumps(req) + '\\n').encode())
os.dup2(r, 0)
sys.stdin = open(0)
code = _zygote.main()
print(json.dumps({'code': code}))
"""


def test_a_stop_during_the_preload_reports_the_nodes_forked_early():
    """SIGTERM (the launcher's stop of a node not forked yet) while the numerics load: the
    recorder forked early gets it too and its exit is reported; the plant never starts.  The
    SIGTERM reaches the child at once after the fork, which is also the point: a signal before
    the child has its own handlers must still stop it (not be swallowed in os.fork's hooks)."""
    r = subprocess.run([sys.executable, "-P", "-c", TAKEN_DOWN_PROBE], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.strip().splitlines()]
    assert lines[-1] == {"code": 0}
    events = lines[:-1]
    assert [e.get("started") for e in events if "started" in e] == ["recorder"]
    assert {"exited": "recorder", "code": 0} in events, events


assert "os.dup2(r, 0)" in TAKEN_DOWN_PROBE and "print(json.dumps({'code': code}))" in \
    TAKEN_DOWN_PROBE                        # what ORPHAN_PROBE changes
ORPHAN_PROBE = TAKEN_DOWN_PROBE.replace("""os.dup2(r, 0)""", """os.dup2(r, 0)
out_r, out_w = os.pipe()            # the launcher's end of our stdout: gone (it was killed)
os.close(out_r)
os.dup2(out_w, 1)
result = os.fdopen(int(os.environ['RESULT_FD']), 'w')""").replace(
    "print(json.dumps({'code': code}))",
    "result.write(json.dumps({'code': code}))\nresult.flush()")   # frozen (preload): no finalizer


def test_a_zygote_whose_launcher_was_killed_takes_its_nodes_down_quietly():
    """A launcher killed with SIGKILL: the kernel sends the zygote SIGTERM (parent death
    signal), and what the zygote would tell the launcher meets a closed pipe.  It takes its
    nodes down and waits for them all the same, with no BrokenPipeError traceback in its log."""
    r_fd, w_fd = os.pipe()
    r = subprocess.run([sys.executable, "-P", "-c", ORPHAN_PROBE], capture_output=True,
                       text=True, timeout=60, pass_fds=(w_fd,),
                       env={**os.environ, "RESULT_FD": str(w_fd)})
    os.close(w_fd)
    with os.fdopen(r_fd) as fh:
        got = fh.read()
    assert r.returncode == 0 and "Traceback" not in r.stderr and "Broken" not in r.stderr, \
        r.stderr
    assert json.loads(got) == {"code": 0}


_NUMERICS = TAKEN_DOWN_PROBE[TAKEN_DOWN_PROBE.index("def numerics():"):
                             TAKEN_DOWN_PROBE.index("_zygote.child = child")]
# The SIGTERM lands in a ctypes callback, as in numba's cache loading, which swallows the
# exception.
SWALLOWED_PROBE = TAKEN_DOWN_PROBE.replace(_NUMERICS, """def numerics():
    import ctypes
    CMP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p)

    def cmp(a, b):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(100):        # the handler runs here, inside the callback
            pass
        return 0
    arr = (ctypes.c_int * 2)(1, 2)
    ctypes.CDLL(None).qsort(arr, 2, ctypes.sizeof(ctypes.c_int), CMP(cmp))

""")
assert "qsort" in SWALLOWED_PROBE and "time.sleep(30)" not in SWALLOWED_PROBE


def test_a_stop_swallowed_in_the_preload_still_takes_the_zygote_down():
    """A SIGTERM whose exception a ctypes callback swallowed (numba loads its kernels through
    them) still stops the zygote after that preload part: the plant is never started, and the
    recorder forked early gets the stop and is reported."""
    r = subprocess.run([sys.executable, "-P", "-c", SWALLOWED_PROBE], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "Exception ignored on calling ctypes callback" in r.stderr, r.stderr  # as numba's
    lines = [json.loads(x) for x in r.stdout.strip().splitlines()]
    assert lines[-1] == {"code": 0}
    events = lines[:-1]
    assert [e.get("started") for e in events if "started" in e] == ["recorder"], events
    assert {"exited": "recorder", "code": 0} in events, events
