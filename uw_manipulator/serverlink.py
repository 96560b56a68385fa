"""The command's side of a warm server (``uw-manipulator serve``,
:mod:`uw_manipulator.nodes._server`): the hello, and commands run in the server.

Standard library only: a command that a server serves imports nothing heavy itself.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys

from uw_manipulator import paths
from uw_manipulator.stopsignals import STOP_SIGNALS

#: Longest wait for a server's answer to the hello (s); then the command does without it.
TIMEOUT_S = 10.0
#: Set in the environment of a command the server runs: it runs there, not sent on again.
SERVED_ENV = "UW_MANIPULATOR_SERVED"


def send_line(sock: socket.socket, message: dict) -> None:
    """Send ``message`` as one JSON line (the protocol of both sides)."""
    sock.sendall((json.dumps(message) + "\n").encode())


def read_line(sock: socket.socket, data: bytes = b"") -> tuple[dict, bytes]:
    """The next JSON line from ``sock`` (after what ``data`` already holds), decoded, and
    whatever came after it.  Raises ConnectionError when the other side closes first."""
    while b"\n" not in data:
        try:
            chunk = sock.recv(65536)
        except InterruptedError:
            continue
        if not chunk:
            raise ConnectionError("it closed the connection")
        data += chunk
    first, _, rest = data.partition(b"\n")
    return json.loads(first), rest


def connect(path: str, want: str) -> tuple[socket.socket | None, dict | None, str]:
    """Connect to the server at ``path`` for ``want`` ("graph": a graph handler; "command": a
    process that runs one command): (socket, its first message, "") or (None, None, why not).
    The first message's ``_rest`` holds what the server sent after it."""
    try:
        owner = os.stat(path).st_uid
    except OSError as exc:
        return None, None, f"cannot use the server at {path}: {exc.strerror}"
    if owner != os.getuid():
        # It would get this command's environment and run it as another user.
        return None, None, f"the server socket {path} belongs to another user"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(TIMEOUT_S)
    try:
        sock.connect(path)
        send_line(sock, {"hello": paths.code_signature(), "want": want})
        reply, rest = read_line(sock)
    except (OSError, ValueError) as exc:
        sock.close()
        return None, None, f"cannot use the server at {path}: {exc}"
    if "error" in reply:
        sock.close()
        return None, None, reply["error"]
    reply["_rest"] = rest
    return sock, reply, ""


def quiet_refusal(env, note: str) -> bool:
    """Whether not using the server goes unsaid, for a command with environment ``env``: a
    socket left at the default path by a server that is gone (nobody asked for it by name)."""
    return paths.SERVER_ENV not in env and "Connection refused" in note


def run_command(argv: list[str]) -> int | None:
    """Run ``uw-manipulator ARGV`` in the warm server, if one is to be used; its exit code, or
    ``None`` to run it here.

    The server's process takes this command's standard streams (passed over the socket),
    environment, working directory and arguments, and runs the command as this process would;
    SIGINT and SIGTERM sent to us are passed on to it."""
    path = paths.server_socket()
    if path is None or os.environ.get(SERVED_ENV):
        return None
    sock, reply, note = connect(path, "command")
    if sock is None:
        if note and not quiet_refusal(os.environ, note):
            print(f"uw-manipulator: {note}; running without it", file=sys.stderr, flush=True)
        return None
    pid = int(reply["pid"])
    request = {"argv": list(argv), "environ": {**os.environ, SERVED_ENV: "1"},
               "cwd": os.getcwd()}
    sys.stdout.flush()
    sys.stderr.flush()

    def forward(signum, frame):
        try:
            os.kill(pid, signum)
        except ProcessLookupError:
            pass
    # Before the request goes: a Ctrl-C from then on is the command's.
    old = {s: signal.signal(s, forward) for s in STOP_SIGNALS}
    try:
        socket.send_fds(sock, [(json.dumps(request) + "\n").encode()], [0, 1, 2])
        sock.settimeout(None)
        try:
            return int(read_line(sock, reply["_rest"])[0]["exit"])
        except ConnectionError:
            print(f"uw-manipulator: the server's process {pid} ended without an exit code",
                  file=sys.stderr)
            return 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        sock.close()
