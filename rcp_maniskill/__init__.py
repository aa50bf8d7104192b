"""rcp-maniskill: Robot-centric Pooling on ManiSkill3."""
