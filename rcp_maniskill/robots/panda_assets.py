"""ManiSkill's Franka Panda URDF with simplified visual meshes, written into the asset cache.

    <cache>/panda/rcp_panda.urdf            `panda_v2.urdf`, each visual mesh -> its simplified copy
    <cache>/panda/rcp_panda.srdf            `panda_v2.srdf` (mplib reads it beside the URDF)
    <cache>/panda/meshes/visual-<key>/*.glb the visual meshes, simplified (`robots/simplify.py`)
    <cache>/panda/franka_description        symlink to ManiSkill's meshes: the collision meshes
                                            and their convex hulls are used as they are

Both the Panda task's robot and the `franka` distractor load this file.
"""

from __future__ import annotations

from pathlib import Path

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.robots.asset_cache import cache_dir, cache_key, symlink
from rcp_maniskill.robots.simplify import VISUALS, simplify_meshes

_CACHE_LAYOUT = "v1"  # bump when the files written into the cache change shape


def panda_source_urdf() -> Path:
    from mani_skill import PACKAGE_ASSET_DIR

    return Path(PACKAGE_ASSET_DIR) / "robots" / "panda" / "panda_v2.urdf"


def ensure_panda_assets() -> Path:
    """Write (if missing or stale) the Panda URDF with simplified visual meshes; return its path."""
    src_path = panda_source_urdf()
    src, srdf = src_path.read_text(), src_path.with_suffix(".srdf").read_text()
    key = cache_key(_CACHE_LAYOUT, src, srdf, str(src_path), VISUALS)
    out = cache_dir() / "panda"
    urdf_path, stamp = out / "rcp_panda.urdf", out / "stamp"
    if stamp.exists() and stamp.read_text() == key and urdf_path.exists():
        return urdf_path
    meshes = src_path.parent / "franka_description"
    out.mkdir(parents=True, exist_ok=True)
    symlink(meshes, out / "franka_description")
    urdf = src
    for name, file in simplify_meshes(sorted((meshes / "meshes" / "visual").glob("*.glb")),
                                      out / "meshes" / f"visual-{key}").items():
        urdf = urdf.replace(f'filename="franka_description/meshes/visual/{name}"',
                            f'filename="meshes/visual-{key}/{file}"')
    if "meshes/visual/" in urdf:
        raise RuntimeError(f"{src_path} has a visual mesh outside franka_description/meshes/visual")
    atomic_write_text(out / "rcp_panda.srdf", srdf)
    atomic_write_text(urdf_path, urdf)
    atomic_write_text(stamp, key)
    return urdf_path
