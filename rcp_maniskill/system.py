"""Checks of the machine that turn deep library failures into one-line, actionable errors."""

from __future__ import annotations

import functools

INSTALL_HINT = (
    "no Vulkan rendering device: SAPIEN needs Mesa >= 24.3 (lavapipe) on the CPU; run `make install` "
    "or `apt-get install -t bookworm-backports mesa-vulkan-drivers`"
)


class RenderDeviceError(RuntimeError):
    """SAPIEN cannot create a Vulkan render system on this machine."""


@functools.lru_cache(maxsize=None)
def check_render_device(device: str = "cpu") -> None:
    """Create (and drop) a SAPIEN render system; raise `RenderDeviceError` if none is available."""
    import sapien.render

    sapien.render.set_log_level("off")  # its own error line would precede ours
    try:
        sapien.render.RenderSystem(device)
    except RuntimeError as e:
        raise RenderDeviceError(f"{INSTALL_HINT} ({e})") from e
    finally:
        sapien.render.set_log_level("warn")


def default_render_device() -> str:
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"
