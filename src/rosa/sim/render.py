"""Headless rendering: choosing the GL backend, one reused renderer per image size, camera projection.

MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported, so
:func:`configure_gl` must run before that; ``rosa.sim`` calls it on import. We never override a
value the user set.
"""

from __future__ import annotations

import atexit
import ctypes.util
import os
import sys
import weakref
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import mujoco

MIN_SIZE, MAX_SIZE = 96, 336
_LATE = False
GL_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa)"


def configure_gl() -> str:
    """Set ``MUJOCO_GL`` (egl, else osmesa) unless the user already did; return the backend in use."""
    global _LATE
    if "MUJOCO_GL" not in os.environ:
        _LATE = "mujoco" in sys.modules  # too late: MuJoCo already chose a (windowed) backend
        if ctypes.util.find_library("EGL"):
            backend = "egl"
        elif ctypes.util.find_library("OSMesa"):
            backend = "osmesa"
        else:  # nothing found: keep egl so the error below names what to install
            backend = "egl"
        os.environ["MUJOCO_GL"] = backend
        if backend in ("egl", "osmesa"):
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return os.environ["MUJOCO_GL"]


def check_size(size: int) -> int:
    if (
        isinstance(size, bool)
        or not isinstance(size, (int, np.integer))
        or not MIN_SIZE <= int(size) <= MAX_SIZE
    ):
        raise ValueError(
            f"image_size: expected an integer in [{MIN_SIZE}, {MAX_SIZE}] (square images), got {size!r}"
        )
    return int(size)


# Renderers still open at interpreter exit are closed before EGL tears down its display; otherwise
# their destructors print EGL errors. The hook is registered after the first GL context exists,
# i.e. after MuJoCo's own EGL hook, so that it runs first.
_LIVE: weakref.WeakSet = weakref.WeakSet()
_HOOKED = False


def _close_all() -> None:
    for r in list(_LIVE):
        r.close()


class Renderers:
    """One ``mujoco.Renderer`` per (model, size), created on first use and kept (creation is slow).

    ``render(data, size, camera)`` is an ``update_scene`` plus ``render`` on the cached renderer,
    nothing more, so it runs at the speed of a bare ``mujoco.Renderer``.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._by_size: dict[int, mujoco.Renderer] = {}
        _LIVE.add(self)

    def get(self, size: int) -> mujoco.Renderer:
        r = self._by_size.get(size)
        if r is None:
            import mujoco

            try:
                r = mujoco.Renderer(self.model, height=size, width=size)
            except Exception as e:  # the GL stack is missing or broken
                if _LATE:
                    raise RuntimeError(
                        "mujoco was imported before rosa.sim without MUJOCO_GL set, so it picked a windowed GL "
                        "backend; import rosa first or export MUJOCO_GL=egl"
                    ) from e
                raise RuntimeError(
                    f"MuJoCo could not open a headless GL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): {e}. "
                    f"Install the Debian packages {GL_PACKAGES}, or set MUJOCO_GL=osmesa."
                ) from e
            self._by_size[size] = r
            global _HOOKED
            if not _HOOKED:
                atexit.register(_close_all)
                _HOOKED = True
        return r

    def render(self, data: mujoco.MjData, size: int, camera: str | int = "front") -> np.ndarray:
        r = self.get(size)
        try:
            r.update_scene(data, camera=camera)
        except ValueError as e:  # mujoco's own message names the camera only, not the ones there are
            names = [self.model.camera(i).name for i in range(self.model.ncam)]
            raise ValueError(f"camera {camera!r} is not in this scene; valid cameras: {names}") from e
        return r.render()

    def close(self) -> None:
        for r in self._by_size.values():
            r.close()
        self._by_size.clear()


def camera_matrix(model: mujoco.MjModel, data: mujoco.MjData, camera: str, size: int) -> np.ndarray:
    """3x4 projection ``P`` taking homogeneous world (= robot base) points to pixels of a ``size`` image.

    Pixel coordinates are continuous with (0, 0) the top-left corner of the image, so pixel
    ``(row i, col j)`` covers ``u in [j, j+1)``, ``v in [i, i+1)``; ``u`` is the column.
    """
    import mujoco

    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cid < 0:
        raise KeyError(f"camera {camera!r} not in model")
    fovy = np.deg2rad(model.cam_fovy[cid])
    f = 0.5 * size / np.tan(fovy / 2)
    k = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    cam_rot = data.cam_xmat[cid].reshape(3, 3)  # columns: camera x (right), y (up), z (backwards)
    # MuJoCo cameras look along -z with y up; image rows grow downwards.
    r_cv = np.diag([1.0, -1.0, -1.0]) @ cam_rot.T
    t = -r_cv @ data.cam_xpos[cid]
    return k @ np.hstack([r_cv, t[:, None]])


def project(p: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Project ``(N, 3)`` points with a 3x4 matrix to ``(N, 2)`` pixel coordinates ``(u, v)``."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    h = np.hstack([pts, np.ones((len(pts), 1))]) @ p.T
    return h[:, :2] / h[:, 2:3]
