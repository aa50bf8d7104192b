"""Checks of the machine that turn deep library failures into one-line, actionable errors."""

from __future__ import annotations

import functools
import os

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


def auto_precision(native_bf16: bool) -> str:
    """The precision `--amp auto` gives a new run: bf16 where it is native (CUDA, or a CPU with AMX /
    AVX512-BF16), else fp32 ("none"). One rule for `train.resolve_amp` and the planner."""
    return "bf16" if native_bf16 else "none"


def cpu_has_native_bf16() -> bool:
    """Whether this CPU multiplies bf16 in hardware (AMX or AVX512-BF16). Without it torch emulates
    bf16 matmuls: on a 2-core AVX-512 CPU without either, bf16 autocast trained SSM at
    9.7 samples/s against 29.6 in fp32 (a 3x slow-down, where an AMX CPU gained 2.4x)."""
    import torch

    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in probes)


def cpu_summary() -> dict:
    """The CPU a result was computed on: model, cores and the flags that set training speed."""
    import os

    model, flags = None, set()
    try:
        for line in open("/proc/cpuinfo"):
            key, _, value = line.partition(":")
            if key.strip() == "model name" and model is None:
                model = value.strip()
            elif key.strip() == "flags" and not flags:
                flags = set(value.split())
    except OSError:
        pass
    wanted = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
    return dict(model=model, cores=os.cpu_count(), flags=[f for f in wanted if f in flags],
                native_bf16=cpu_has_native_bf16())


def threads_per_worker(workers: int) -> int:
    """The cores each of `workers` processes on this machine gets (at least one)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


@functools.lru_cache(maxsize=None)
def hold_render_device():
    """One SAPIEN render system, kept for the life of this process (the cache holds it): while one
    lives, every env the process builds reuses its Vulkan device (a UR5 eval env made and reset in
    0.4 s on a 2-core host) instead of setting lavapipe up and compiling its shaders again (10-12 s
    each). The frames are the same either way. Every rcp env takes it when made (`RcpReachBase.__init__`):
    a worker calls `limit_threads` before its first env."""
    import sapien.render

    return sapien.render.RenderSystem(default_render_device())


def limit_threads(threads: int) -> None:
    """Cap this worker's torch pool and lavapipe's rasteriser threads at `threads` (call it before
    SAPIEN renders). Each defaults to one thread per core, so N rendering workers oversubscribe
    the cores N-fold, and torch's many small per-frame ops (tensor copies of the camera's
    textures, slices) then wait for a time slice: a 2-core host collected 1.5x faster with
    one thread each for 2 workers (benchmarks/collect.py). An `LP_NUM_THREADS` the user set is kept."""
    import torch

    os.environ.setdefault("LP_NUM_THREADS", str(threads))
    torch.set_num_threads(threads)
