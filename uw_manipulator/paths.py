"""Where the package's installed data (config presets, package.xml) lives."""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "uw_manipulator"
SOURCE_ROOT = Path(__file__).resolve().parent.parent


def share_dirs() -> list[Path]:
    """Candidate ``share/uw_manipulator`` directories: AMENT_PREFIX_PATH, this venv, the source."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    dirs = [Path(p) / "share" / PACKAGE for p in prefixes]
    dirs.append(SOURCE_ROOT)
    return [d for d in dirs if (d / "package.xml").exists()]


def config_file(name: str, folder: str = "config", what: str = "parameter file") -> Path:
    """A file given by path, or a preset under ``folder`` (``config/``, or ``config/studies/``
    for study specs) of the installed or source package."""
    p = Path(name)
    if p.exists():
        return p
    if p.name != name:                    # a path that is not there is not a preset's name
        raise FileNotFoundError(f"{what} {name!r} not found")
    for d in share_dirs():
        cand = d / folder / p.name
        if cand.exists():
            return cand
    raise FileNotFoundError(f"{what} {name!r} not found (looked in the current directory "
                            f"and the package's {folder}/)")


#: Socket of a warm server (``uw-manipulator serve``) that ``run`` and ``paper`` should use;
#: empty: use none.  Unset: the default socket, if a server listens there.
SERVER_ENV = "UW_MANIPULATOR_SERVER"


def default_server_socket(env=None) -> str:
    """The per-user socket path of ``uw-manipulator serve`` ($XDG_RUNTIME_DIR of ``env``, by
    default this process's environment, else /tmp)."""
    runtime = (os.environ if env is None else env).get("XDG_RUNTIME_DIR")
    if runtime:
        return os.path.join(runtime, PACKAGE, "server.sock")
    return os.path.join("/tmp", f"{PACKAGE}-{os.getuid()}", "server.sock")


def server_socket(env=None) -> str | None:
    """The server socket a command started with environment ``env`` should try, or ``None``."""
    env = os.environ if env is None else env
    if SERVER_ENV in env:
        return env[SERVER_ENV] or None
    path = default_server_socket(env)
    return path if os.path.exists(path) else None


def code_signature() -> str:
    """What a warm server's code must match a command's: the interpreter, where the package
    is, the newest modification of its modules (a reinstall or an edit changes it), and the
    RMW implementation and ROS prefixes asked for (a server's processes have loaded theirs
    already)."""
    pkg = Path(__file__).resolve().parent
    newest = max((p.stat().st_mtime_ns for p in pkg.rglob("*.py")), default=0)
    ros = "|".join(os.environ.get(k, "") for k in ("RMW_IMPLEMENTATION", "AMENT_PREFIX_PATH"))
    return f"{sys.executable}|{pkg}|{newest}|{ros}"
