"""Robots of the rcp tasks: `ur5` and `panda` register `rcp_ur5` and `rcp_panda` when imported
(the tasks import them); `simplify` and `asset_cache` need neither ManiSkill nor a renderer."""
