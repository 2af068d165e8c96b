"""Locate robot files installed by the ``example-robot-data`` pip package at run time.

The pip package (a cmeel wheel) installs its robots under ``<site-packages>/cmeel.prefix/share/
example-robot-data/robots``. Nothing here hard-codes a machine path: every site-packages
directory Python knows about is searched, and ``EXAMPLE_ROBOT_DATA_SHARE`` may point at a
``share`` directory explicitly.
"""

from __future__ import annotations

import os
import site
import sys
import sysconfig
from functools import lru_cache
from pathlib import Path

PACKAGE_DIR = "example-robot-data"
TIAGO_DIR = Path("robots") / "tiago_description"


class RobotDataNotFound(RuntimeError):
    """example-robot-data is not installed where Python can find it."""


def _candidate_site_dirs() -> list[Path]:
    dirs: list[str] = []
    for key in ("purelib", "platlib"):
        dirs.append(sysconfig.get_paths()[key])
    try:
        dirs.extend(site.getsitepackages())
    except AttributeError:  # virtualenvs of old
        pass
    dirs.append(site.getusersitepackages())
    dirs.extend(p for p in sys.path if p)
    seen: list[Path] = []
    for d in dirs:
        path = Path(d)
        if path not in seen:
            seen.append(path)
    return seen


@lru_cache(maxsize=1)
def robot_data_share() -> Path:
    """The ``share`` directory that contains ``example-robot-data/``."""
    env = os.environ.get("EXAMPLE_ROBOT_DATA_SHARE")
    candidates = [Path(env)] if env else []
    candidates += [d / "cmeel.prefix" / "share" for d in _candidate_site_dirs()]
    for share in candidates:
        if (share / PACKAGE_DIR / TIAGO_DIR).is_dir():
            return share
    raise RobotDataNotFound(
        "TIAGo robot files not found: install them with `pip install example-robot-data` "
        "(or set EXAMPLE_ROBOT_DATA_SHARE to the directory that holds example-robot-data/)."
    )


def tiago_urdf_path(variant: str = "tiago.urdf") -> Path:
    """Path of a TIAGo URDF shipped by example-robot-data (``tiago.urdf`` by default)."""
    path = robot_data_share() / PACKAGE_DIR / TIAGO_DIR / "robots" / variant
    if not path.is_file():
        raise RobotDataNotFound(f"{path.name} is not part of the installed example-robot-data")
    return path


def resolve_package_uri(uri: str) -> Path:
    """Turn ``package://example-robot-data/...`` into a file path in the installed tree."""
    prefix = "package://"
    if not uri.startswith(prefix):
        return Path(uri)
    return robot_data_share() / uri[len(prefix):]
