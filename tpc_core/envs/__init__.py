"""Pixel DMC environments with natural-video, random and moving-pattern backgrounds.

``render`` is imported first: it picks the headless GL backend (``MUJOCO_GL``) before mujoco and
dm_control are imported.
"""

from tpc_core.envs import render  # noqa: I001  (must run before mujoco / dm_control imports)
from tpc_core.envs.backgrounds import BACKGROUNDS, BackgroundSource, composite, make_background
from tpc_core.envs.dmc import TASKS, Frame, PixelEnv, Step, make_env, render_with_background

__all__ = [
    "BACKGROUNDS",
    "TASKS",
    "BackgroundSource",
    "Frame",
    "PixelEnv",
    "Step",
    "composite",
    "make_background",
    "make_env",
    "render",
    "render_with_background",
]
