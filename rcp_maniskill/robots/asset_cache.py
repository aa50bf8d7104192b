"""The folder where the robots' resolved URDFs and simplified meshes are written (never into
site-packages), the atomic symlink the cached URDFs use to reach the packaged meshes, and the
URDF path that is built on first use (simplifying meshes takes seconds: importing a robot's module,
as `rcp --help` or a bad-input check does, must not pay it or write into the cache)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable


def cache_dir() -> Path:
    """`$RCP_CACHE_DIR`, else `$XDG_CACHE_HOME/rcp_maniskill`, else `~/.cache/rcp_maniskill`."""
    if os.environ.get("RCP_CACHE_DIR"):
        return Path(os.environ["RCP_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rcp_maniskill"


def cache_key(*inputs: str) -> str:
    """16 hex digits of everything a cached asset is made from: a change of any rewrites it."""
    return hashlib.sha256("\0".join(inputs).encode()).hexdigest()[:16]


def symlink(target: Path, link: Path) -> None:
    """Point `link` at `target`, replacing whatever is there (atomically)."""
    if link.is_symlink() and Path(os.readlink(link)) == target:
        return
    tmp = link.with_name(f"{link.name}.{os.getpid()}.tmp")
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    tmp.symlink_to(target, target_is_directory=target.is_dir())
    os.replace(tmp, link)


class BuiltOnFirstUse:
    """A URDF path that `build()` writes into the cache on first read, then kept for the process.

    Read as a class attribute (`urdf_path = BuiltOnFirstUse(ensure_ur5_assets)`: ManiSkill reads
    an agent's `urdf_path` when it loads the robot) or called (`PANDA_URDF()`).
    """

    def __init__(self, build: Callable[[], Path]) -> None:
        self._build = build
        self._path: str | None = None

    def __call__(self) -> str:
        if self._path is None:
            self._path = str(self._build())
        return self._path

    def __get__(self, obj: object, owner: type) -> str:
        return self()
