"""Simplified visual meshes for the robots: the same shapes and colours, ~10x fewer triangles.

Without a GPU, SAPIEN renders through lavapipe (Mesa's CPU Vulkan driver), whose time goes to
vertices, not pixels: the UR5's visual meshes (96k triangles, stored unindexed, so ~290k vertices)
took ~22 ms of a 128 px frame's ~24 ms, the rest of the scene 2.5 ms. Every rendered step of a
collection, and every distractor robot of an evaluation, pays that. Each mesh part (one per
material) is welded, decimated by quadric error (`fast-simplification`) once, and cached as glTF
binary with its PBR colour. Only what the camera sees changes: the collision meshes (physics and
the planner) are the originals.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Fraction of a part's triangles kept; parts smaller than `MIN_TRIANGLES` are kept whole.
KEEP_FRACTION = 0.25
MIN_TRIANGLES = 400
#: Bump when the output of `simplify_mesh` changes for the same inputs (it keys the asset caches).
SIMPLIFY_VERSION = "3"
#: The robots' look, as the demos and run configs record it (`CollectConfig.robot_meshes`).
VISUALS = f"simplified-v{SIMPLIFY_VERSION}-keep{KEEP_FRACTION}"


def simplify_mesh(src: Path, dst: Path, keep: float = KEEP_FRACTION) -> tuple[int, int]:
    """Write `dst` (.glb): `src` as SAPIEN loads it, each part decimated to `keep` of its
    triangles with its base colour, metallic and roughness. Returns (triangles before, after)."""
    import fast_simplification
    import numpy as np
    import sapien.render
    import trimesh
    from scipy.spatial import cKDTree

    scene = trimesh.Scene()
    before = after = 0
    for i, part in enumerate(sapien.render.RenderShapeTriangleMesh(str(src)).parts):
        points = np.asarray(part.vertices, np.float64)
        mesh = trimesh.Trimesh(points, np.asarray(part.triangles), process=True)  # welds the unindexed corners
        before += len(mesh.faces)
        if len(mesh.faces) > MIN_TRIANGLES:
            v, f = fast_simplification.simplify(mesh.vertices, mesh.faces, target_reduction=1.0 - keep)
            # each vertex keeps the original's normal nearest to it: normals recomputed from the
            # coarse faces streak along the slivers a decimated cylinder is made of
            normals = np.asarray(part.get_vertex_normal(), np.float64)[cKDTree(points).query(v)[1]]
            mesh = trimesh.Trimesh(v, f, vertex_normals=normals, process=False)
        after += len(mesh.faces)
        mat = part.material
        mesh.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
            baseColorFactor=[float(c) for c in mat.base_color], metallicFactor=float(mat.metallic),
            roughnessFactor=float(mat.roughness)))
        scene.add_geometry(mesh, geom_name=f"{Path(src).stem}_{i}")
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    tmp.write_bytes(scene.export(file_type="glb", include_normals=True))
    os.replace(tmp, dst)
    return before, after


def simplify_meshes(sources: list[Path], out_dir: Path, keep: float = KEEP_FRACTION) -> dict[str, str]:
    """`simplify_mesh` of each source into `out_dir/<stem>.glb` (kept when already there);
    returns {source file name: written file name}."""
    names = {}
    for src in sources:
        dst = Path(out_dir) / f"{Path(src).stem}.glb"
        if not dst.exists():
            simplify_mesh(src, dst, keep)
        names[Path(src).name] = dst.name
    return names
