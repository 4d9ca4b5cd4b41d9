"""Offscreen multi-view rendering with the project's own ``mujoco.Renderer``.

On a CPU (Mesa's software rasteriser) shadows, offscreen multisampling and reflections cost ~15x in frame rate
(docs/platforms.md#rendering). ``fast=True`` turns all three off; the generation benchmark measures the speed-up.
"""

from __future__ import annotations

import os

# Headless rendering: EGL (Mesa surfaceless) unless the user chose a backend. Must precede `import mujoco`.
os.environ.setdefault("MUJOCO_GL", "egl")

import atexit  # noqa: E402
import weakref  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402


def _load_triton_before_mesa() -> None:
    """Import triton (if installed) before the first GL context exists.

    Mesa's software rasteriser (llvmpipe) and triton both load their own LLVM; when triton comes second — as
    it does when torch/torchvision are first imported after a dataset was rendered in the same process, e.g.
    ``harness run`` generating its data and then loading LPIPS — the process segfaults. In this order both work.
    """
    try:
        import triton  # noqa: F401
    except Exception:  # not installed (CPU-only torch builds) or unusable: nothing to protect
        pass

# Renderers still open at interpreter exit are closed while EGL is alive; left to __del__ during teardown
# they raise EGLError noise. mujoco.egl registers its own exit handler (eglTerminate) when the first context
# is made; ours is registered after it, so it runs before it (atexit is last-in, first-out).
_LIVE: "weakref.WeakSet[MultiViewRenderer]" = weakref.WeakSet()
_EXIT_HOOK = []


def _close_all() -> None:
    for r in list(_LIVE):
        try:
            r.close()
        except Exception:  # the display may already be gone; nothing left to free
            pass


def _rotate_180(img: np.ndarray) -> np.ndarray:
    return img[::-1, ::-1]


class MultiViewRenderer:
    """Renders named cameras of one MuJoCo model at one resolution.

    ``upright``: per-camera fix-ups applied to the rendered image. A camera image can only be wrong by a roll
    (a rendered view is never mirrored), so the fix-ups are rotations, never flips.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        height: int,
        width: int,
        fast: bool = True,
        upright: dict[str, str] | None = None,
    ) -> None:
        if not _EXIT_HOOK:
            _load_triton_before_mesa()
        if fast:
            # Must be set before the renderer allocates its offscreen buffer.
            model.vis.quality.offsamples = 0
        self._model = model
        self.height, self.width, self.fast = int(height), int(width), fast
        self._renderer = mujoco.Renderer(model, height=self.height, width=self.width)
        if not _EXIT_HOOK:
            atexit.register(_close_all)
            _EXIT_HOOK.append(True)
        self._upright = dict(upright or {})
        self.cameras = [model.camera(i).name for i in range(model.ncam)]
        _LIVE.add(self)

    def render(self, data: mujoco.MjData, views) -> dict[str, np.ndarray]:
        frames = {}
        for view in views:
            self._renderer.update_scene(data, camera=view)
            if self.fast:
                flags = self._renderer.scene.flags
                flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
                flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            img = self._renderer.render()
            if self._upright.get(view) == "rot180":
                img = _rotate_180(img)
            frames[view] = np.ascontiguousarray(img)
        return frames

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        _LIVE.discard(self)
