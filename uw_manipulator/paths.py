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


def config_file(name: str) -> Path:
    """A file given by path, or a preset under ``config/`` of the installed or source package."""
    p = Path(name)
    if p.exists():
        return p
    for d in share_dirs():
        cand = d / "config" / p.name
        if cand.exists():
            return cand
    raise FileNotFoundError(f"parameter file {name!r} not found (looked in the current directory "
                            "and the package's config/)")
