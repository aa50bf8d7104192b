"""Build a self-contained UR5 URDF (+ SRDF) from the `example-robot-data` wheel.

The wheel's `ur5_robot.urdf` references meshes as `package://example-robot-data/...`. mplib needs
mesh paths relative to the URDF's folder, and SAPIEN's SRDF parser rejects entries without a
`reason` attribute, so we write a resolved copy into a cache directory (never into
site-packages):

    <cache>/ur5/rcp_ur5.urdf   arm + a small two-finger tool + `rcp_tcp` link, tighter joint limits
    <cache>/ur5/rcp_ur5.srdf   adjacent-link collision exclusions (with `reason`)
    <cache>/ur5/meshes/visual-<key>/*.glb  the wheel's visual meshes, simplified (`robots/simplify.py`)
    <cache>/ur5/meshes/collision/*.stl (+ .convex.stl hulls that mplib's planner needs)

The cache is keyed by a hash of the inputs and is rewritten atomically when they change.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.robots.asset_cache import cache_dir, cache_key, symlink
from rcp_maniskill.robots.simplify import VISUALS, simplify_meshes

#: Joint limits used for the UR5 (rad). The wheel's URDF allows +-2 pi on most joints, which lets
#: IK and the planner wander into wrapped solutions; these keep the arm in one "elbow-up" family.
UR5_JOINT_LIMITS: dict[str, tuple[float, float]] = {
    "shoulder_pan_joint": (-3.14159, 3.14159),
    "shoulder_lift_joint": (-3.14159, 0.0),
    "elbow_joint": (-3.14159, 3.14159),
    "wrist_1_joint": (-3.14159, 3.14159),
    "wrist_2_joint": (-3.14159, 3.14159),
    "wrist_3_joint": (-3.14159, 3.14159),
}

#: Distance (m) from the flange (`tool0`) to the tool-centre point, between the finger tips.
TCP_OFFSET = 0.13

_CACHE_LAYOUT = "v3"  # bump when the files written into the cache change shape

_TOOL_XML = f"""
  <!-- rcp-maniskill: a small fixed two-finger tool; fingers lie along the tool's y axis. -->
  <material name="rcp_tool_dark"><color rgba="0.15 0.15 0.17 1"/></material>
  <material name="rcp_tool_finger"><color rgba="0.85 0.45 0.10 1"/></material>
  <link name="rcp_tool">
    <visual><origin xyz="0 0 0.025" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.05"/></geometry><material name="rcp_tool_dark"/></visual>
    <visual><origin xyz="0 0 0.06" rpy="0 0 0"/><geometry><box size="0.03 0.10 0.02"/></geometry><material name="rcp_tool_dark"/></visual>
    <visual><origin xyz="0 0.04 0.10" rpy="0 0 0"/><geometry><box size="0.02 0.012 0.06"/></geometry><material name="rcp_tool_finger"/></visual>
    <visual><origin xyz="0 -0.04 0.10" rpy="0 0 0"/><geometry><box size="0.02 0.012 0.06"/></geometry><material name="rcp_tool_finger"/></visual>
    <collision><origin xyz="0 0 0.035" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.07"/></geometry></collision>
    <collision><origin xyz="0 0.04 0.10" rpy="0 0 0"/><geometry><box size="0.02 0.012 0.06"/></geometry></collision>
    <collision><origin xyz="0 -0.04 0.10" rpy="0 0 0"/><geometry><box size="0.02 0.012 0.06"/></geometry></collision>
    <inertial><mass value="0.3"/><origin xyz="0 0 0.05"/><inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0005"/></inertial>
  </link>
  <joint name="rcp_tool_joint" type="fixed">
    <parent link="tool0"/><child link="rcp_tool"/><origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="rcp_tcp">
    <inertial><mass value="0.001"/><origin xyz="0 0 0"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="rcp_tcp_joint" type="fixed">
    <parent link="tool0"/><child link="rcp_tcp"/><origin xyz="0 0 {TCP_OFFSET}" rpy="0 0 0"/>
  </joint>
"""

_SRDF_PAIRS = [
    ("base_link", "shoulder_link"),
    ("base_link", "upper_arm_link"),
    ("shoulder_link", "upper_arm_link"),
    ("upper_arm_link", "forearm_link"),
    ("forearm_link", "wrist_1_link"),
    ("forearm_link", "wrist_2_link"),
    ("forearm_link", "wrist_3_link"),
    ("wrist_1_link", "wrist_2_link"),
    ("wrist_1_link", "wrist_3_link"),
    ("wrist_2_link", "wrist_3_link"),
    ("wrist_2_link", "rcp_tool"),
    ("wrist_3_link", "rcp_tool"),
    ("ee_link", "rcp_tool"),
]


def example_robot_data_dir() -> Path:
    """Folder `.../cmeel.prefix/share/example-robot-data/robots/ur_description` of the wheel."""
    from importlib import metadata

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError as e:
        raise FileNotFoundError("example-robot-data is not installed: `pip install example-robot-data`") from e
    path = Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots/ur_description"))
    if not (path / "urdf" / "ur5_robot.urdf").exists():
        raise FileNotFoundError(f"ur5_robot.urdf not found under {path}; reinstall example-robot-data")
    return path


def _resolve_urdf(src: str) -> str:
    """Resolve `package://` meshes to `meshes/...`, drop the `world` link, set limits, add tool."""
    text = re.sub(
        r'filename="package://example-robot-data/robots/ur_description/meshes/ur5/',
        'filename="meshes/',
        src,
    )
    # ManiSkill fixes the root itself; a massless `world` root link only confuses the loaders.
    text = re.sub(r'\s*<link name="world"\s*/>', "", text)
    text = re.sub(r'\s*<joint name="world_joint".*?</joint>', "", text, flags=re.S)
    for joint, (lo, hi) in UR5_JOINT_LIMITS.items():
        pattern = rf'(<joint name="{joint}" type="revolute">.*?<limit [^>]*?)lower="[^"]*" upper="[^"]*"'
        text, n = re.subn(pattern, rf'\1lower="{lo}" upper="{hi}"', text, flags=re.S)
        if n != 1:
            raise RuntimeError(f"could not set limits of {joint} in ur5_robot.urdf")
    text = text.replace('<robot name="ur5"', '<robot name="rcp_ur5"', 1)
    return text.replace("</robot>", _TOOL_XML + "</robot>")


def _srdf() -> str:
    rows = "\n".join(
        f'  <disable_collisions link1="{a}" link2="{b}" reason="Adjacent"/>' for a, b in _SRDF_PAIRS
    )
    return f'<?xml version="1.0"?>\n<robot name="rcp_ur5">\n{rows}\n</robot>\n'


def _link_meshes(src: Path, dst: Path, key: str) -> dict[str, str]:
    """`dst/visual-<key>/` holds the wheel's visual meshes simplified (a folder per cache key: a
    process still rendering the previous ones keeps them); `dst/collision/` links to its collision
    meshes plus their convex hulls (`<name>.convex.stl`), which mplib's planner loads.
    Returns {visual mesh file name: its simplified file, relative to `dst`}."""
    import trimesh

    if dst.is_symlink():  # layout of an older cache version
        dst.unlink()
    if (dst / "visual").is_symlink():  # the wheel's meshes, linked by an older cache version
        (dst / "visual").unlink()
    (dst / "collision").mkdir(parents=True, exist_ok=True)
    simple = simplify_meshes(sorted((src / "visual").glob("*.dae")), dst / f"visual-{key}")
    visual = {name: f"visual-{key}/{file}" for name, file in simple.items()}
    for stl in sorted((src / "collision").glob("*.stl")):
        symlink(stl, dst / "collision" / stl.name)
        hull = dst / "collision" / f"{stl.name}.convex.stl"
        if not hull.exists():
            mesh = trimesh.load(stl, force="mesh")
            tmp = hull.with_name(f"{hull.name}.{os.getpid()}.tmp.stl")
            mesh.convex_hull.export(tmp)
            os.replace(tmp, hull)
    return visual


def ensure_ur5_assets() -> Path:
    """Write (if missing or stale) the resolved UR5 URDF and return its path."""
    src_dir = example_robot_data_dir()
    src = (src_dir / "urdf" / "ur5_robot.urdf").read_text()
    urdf = _resolve_urdf(src)
    srdf = _srdf()
    key = cache_key(_CACHE_LAYOUT, urdf, srdf, str(src_dir), VISUALS)
    out = cache_dir() / "ur5"
    urdf_path = out / "rcp_ur5.urdf"
    stamp = out / "stamp"
    if stamp.exists() and stamp.read_text() == key and urdf_path.exists():
        return urdf_path
    out.mkdir(parents=True, exist_ok=True)
    for name, simple in _link_meshes(src_dir / "meshes" / "ur5", out / "meshes", key).items():
        urdf = urdf.replace(f'filename="meshes/visual/{name}"', f'filename="meshes/{simple}"')
    atomic_write_text(out / "rcp_ur5.srdf", srdf)
    atomic_write_text(urdf_path, urdf)
    atomic_write_text(stamp, key)
    return urdf_path
