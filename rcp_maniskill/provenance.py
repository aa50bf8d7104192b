"""Where a result comes from: library versions, Python, platform, CPU and the git commit."""

from __future__ import annotations

import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

from rcp_maniskill.system import cpu_summary


def provenance() -> dict[str, Any]:
    """Library versions, Python, platform and git commit: stored next to every result."""
    versions = {}
    for dist in ("rcp-maniskill", "mani-skill", "sapien", "mplib", "torch", "torchvision", "numpy", "h5py"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    return dict(versions=versions, python=platform.python_version(), platform=platform.platform(), git=git_commit(),
                cpu=cpu_summary())


def git_commit(root: Path | None = None) -> str | None:
    """`<sha>[-dirty]` of the checkout this package runs from, or None outside a git checkout.

    Dirty means a tracked file outside `results/` differs from HEAD: the committed results (cell
    JSONs, the stage log `rcp reproduce` appends to) are outputs, not the code that made them.
    """
    root = Path(__file__).resolve().parents[1] if root is None else Path(root)
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no",
                                "--", ".", ":(exclude)results"], capture_output=True, text=True, check=True).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return None
