"""Robots of the rcp tasks. Importing this package registers `rcp_ur5` and `rcp_panda`."""

from rcp_maniskill.robots.panda import RcpPanda
from rcp_maniskill.robots.ur5 import RcpUR5

__all__ = ["RcpPanda", "RcpUR5"]
