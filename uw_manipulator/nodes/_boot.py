"""The entry point of every node process (``lib/uw_manipulator/<exe>``, the launcher).

``python -m uw_manipulator.nodes._boot EXE [--ros-args ...]`` runs node ``EXE``.  A node takes
SIGINT/SIGTERM over itself once it runs (:class:`~uw_manipulator.nodes._spin.SignalStop`);
before that it spends a second importing numba and rclpy, and a stop signal then would kill it.
This module, which imports only the standard library, makes such a signal a clean exit 0 as well.

Process-wide settings made here, before rclpy starts Fast DDS:

* A participant announces itself every 50 ms for its first 10 s (Fast DDS: 5 times, 100 ms
  apart), then every 0.5 s (Fast DDS: 3 s).  A participant learns of an older one only from
  that one's next announcement, and a graph's start-up waits for the slowest pair: the
  recorder, forked first, the progress monitor and a test's probe come up 0.5-1 s before the
  plant, which waited up to 0.5 s for each of them (0.25-0.65 s a run in the median) when they
  announced themselves 10 times only.  Twenty small packets a second cost no measurable speed.

* Reliable writers send their periodic heartbeat every 100 ms instead of Fast DDS's 3 s (a
  profile file, unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` names one already).  A reader
  acknowledges on a heartbeat, so a stopping node's wait for its subscribers' acknowledgements
  took up to 3 s, and a sample a lagging reader missed was resent that late.
* Once the node has returned its exit code (its node destroyed, which deletes the DDS
  participant, and rclpy shut down), the process ends at once with ``os._exit``: what the
  interpreter's exit would still do (module teardown, the garbage collection of numba and rclpy,
  Fast DDS's static factory destructor, which sleeps 100 ms) costs about 0.5 s of CPU, 1-10 s of
  wall time on a loaded machine, and releases nothing that outlives the process.
"""

import gc
import importlib
import os
import signal
import sys
import tempfile
import zlib
from pathlib import Path

#: Fast DDS XML profile: the participant's announcements, and the default data writer's
#: heartbeat period, 100 ms.
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="uw_manipulator_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          <initialAnnouncements>
            <count>200</count>
            <period><sec>0</sec><nanosec>50000000</nanosec></period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="uw_manipulator_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""
PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"


def fastdds_profile() -> Path:
    """The profile file (written once per user and content in the temporary directory: two
    versions of the package running at once must not rewrite each other's)."""
    tag = f"{zlib.crc32(FASTDDS_PROFILE.encode()):08x}"
    path = Path(tempfile.gettempdir()) / f"uw_manipulator_fastdds_{os.getuid()}_{tag}.xml"
    if not path.exists() or path.read_text() != FASTDDS_PROFILE:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(FASTDDS_PROFILE)
        os.replace(tmp, path)
    return path


def use_fastdds_profile() -> None:
    """Give this process's Fast DDS participant our writer profile, unless the user set one."""
    if not os.environ.get(PROFILE_ENV):
        try:
            os.environ[PROFILE_ENV] = str(fastdds_profile())
        except OSError:
            pass                # a read-only /tmp: Fast DDS's defaults then


#: Set once a stop signal arrived during the start-up imports.
_stopping = False


def _stop(signum, frame):
    global _stopping
    _stopping = True
    raise SystemExit(0)


def stopping() -> bool:
    """Whether a stop signal arrived during the start-up imports (whatever error the import it
    landed in made of its SystemExit)."""
    return _stopping


def exit_code(exc: SystemExit) -> int:
    """The process exit code a ``SystemExit`` stands for (``_stop``'s: 0)."""
    return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)


def wants_help(argv: list[str]) -> bool:
    """``-h``/``--help`` before any ``--ros-args`` (after it, the arguments are ROS's)."""
    head = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    return "-h" in head or "--help" in head


def flush_streams() -> None:
    """Flush stdout and stderr (whatever state they are in)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass


def end_process(code: int):
    """Flush stdout and stderr and end the process with ``code``, skipping interpreter exit."""
    flush_streams()
    os._exit(code)


def run(exe: str, argv: list[str]) -> int:
    """Run node ``exe`` with the command-line arguments ``argv`` (``--ros-args ...``); a node
    that ran ends the process with its exit code (``--help`` returns 0)."""
    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    try:
        if wants_help(argv):
            from uw_manipulator.schema import node_help
            sys.stdout.write(node_help(exe))
            return 0
        use_fastdds_profile()
        # Off until the node is built (run_node freezes what start-up made, then turns it on):
        # collections during rclpy's imports and the node's construction find nothing to free.
        gc.disable()
        try:
            module = importlib.import_module(f"uw_manipulator.nodes.{exe}")
            code = module.main(args=[exe, *argv])
        finally:
            gc.enable()                 # however the start ended (run_node has, normally)
    except SystemExit as exc:          # a stop signal during the imports (_stop)
        code = exit_code(exc)
    except Exception:
        if not stopping():
            raise
        # The stop's SystemExit, turned into another error by the import it landed in (numpy's
        # C-extension import reports any failure of PyCapsule_Import as an ImportError).
        code = 0
    end_process(code)


if __name__ == "__main__":
    # Through the package's module, not this ``__main__`` copy: the stop flag that run_node and
    # the server read is that module's.
    from uw_manipulator.nodes import _boot

    sys.exit(_boot.run(sys.argv[1], sys.argv[2:]))
