"""The folder where the robots' resolved URDFs and simplified meshes are written (never into
site-packages), and the atomic symlink the cached URDFs use to reach the packaged meshes."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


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
