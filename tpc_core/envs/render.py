"""Headless OpenGL setup and a fast MuJoCo renderer (RGB image + foreground mask).

Importing this module chooses the GL backend *before* mujoco / dm_control are imported (both read
``MUJOCO_GL`` at import time): a value the user set is kept; otherwise EGL is probed with ctypes (the same
device-display path mujoco's EGL context takes), then OSMesa. When neither loads, :func:`require_gl` raises
a RuntimeError naming the Debian packages to install.

Why not ``physics.render``: dm_control renders into a 640x480 multisampled buffer with a 2048x2048 shadow
map, 17-42 ms per 64x64 frame on a 2-core CPU. :class:`SceneRenderer` owns its own GL context with an
offscreen buffer of the image size and, by default, no shadow map (``shadowsize = 0`` only while its
context is created; the shared model is restored afterwards). Its image is bit-identical to
``physics.render`` of a model with ``shadowsize = 0``; against dm_control's default (shadowed) render
the only difference is the missing shadows (74-86% identical pixels, see docs/ENVIRONMENTS.md). ``shadows=True``
keeps the model's shadow map and reproduces ``physics.render`` bit for bit, at its cost.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
from collections.abc import Callable, Sequence

_EGL_PLATFORM_DEVICE_EXT = 0x313F
MISSING_GL_MESSAGE = (
    "No headless OpenGL backend works: EGL ({egl}) and OSMesa ({osmesa}) both failed. "
    "Install one of them, e.g. `sudo apt-get install libegl1 libgl1-mesa-dri` (EGL, software llvmpipe "
    "included) or `sudo apt-get install libosmesa6` (OSMesa), or set MUJOCO_GL yourself."
)


def egl_available() -> tuple[bool, str]:
    """Whether an EGL device display initialises (libEGL + a driver, e.g. Mesa llvmpipe)."""
    name = ctypes.util.find_library("EGL")
    if not name:
        return False, "libEGL.so.1 not found (Debian package libegl1)"
    try:
        egl = ctypes.CDLL(name)
    except OSError as err:
        return False, f"cannot load {name}: {err}"
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    query_ptr = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    display_ptr = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if not query_ptr or not display_ptr:
        return False, "EGL lacks EGL_EXT_device_enumeration (no libegl-mesa0 driver?)"
    query = ctypes.CFUNCTYPE(
        ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_int)
    )(query_ptr)
    get_display = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p)(
        display_ptr
    )
    egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    egl.eglTerminate.argtypes = [ctypes.c_void_p]
    devices = (ctypes.c_void_p * 16)()
    count = ctypes.c_int(0)
    if not query(16, devices, ctypes.byref(count)) or count.value == 0:
        return False, "EGL reports no devices"
    for i in range(count.value):
        display = get_display(_EGL_PLATFORM_DEVICE_EXT, devices[i], None)
        if display and egl.eglInitialize(display, None, None):
            egl.eglTerminate(display)
            return True, "ok"
    return False, "no EGL device display initialises"


def osmesa_available() -> tuple[bool, str]:
    """Whether libOSMesa loads."""
    name = ctypes.util.find_library("OSMesa")
    if not name:
        return False, "libOSMesa.so not found (Debian package libosmesa6)"
    try:
        ctypes.CDLL(name).OSMesaCreateContextExt  # noqa: B018 - the symbol lookup is the probe
    except (OSError, AttributeError) as err:
        return False, f"cannot load {name}: {err}"
    return True, "ok"


def choose_backend(
    egl: Callable[[], tuple[bool, str]] = egl_available,
    osmesa: Callable[[], tuple[bool, str]] = osmesa_available,
) -> tuple[str | None, str]:
    """Return ``(backend, message)``: ``'egl'``, ``'osmesa'`` or ``None`` with the reason."""
    egl_ok, egl_why = egl()
    if egl_ok:
        return "egl", "ok"
    osmesa_ok, osmesa_why = osmesa()
    if osmesa_ok:
        return "osmesa", f"EGL unusable ({egl_why}); using OSMesa"
    return None, MISSING_GL_MESSAGE.format(egl=egl_why, osmesa=osmesa_why)


def configure_gl() -> str | None:
    """Set ``MUJOCO_GL`` / ``PYOPENGL_PLATFORM`` unless the user did; return the backend in use.

    Also defaults ``LP_NUM_THREADS=0``: Mesa's llvmpipe then rasterises in the calling thread, which is
    ~15% faster for 64x64 frames than its worker threads on 2 cores (and leaves the cores to training).
    """
    os.environ.setdefault("LP_NUM_THREADS", "0")
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"].lower().strip()
    backend, message = choose_backend()
    global _GL_ERROR
    if backend is None:
        _GL_ERROR = message
        return None
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


_GL_ERROR: str | None = None
GL_BACKEND = configure_gl()


def require_gl() -> None:
    """Raise a RuntimeError naming the missing packages when no GL backend was found."""
    if _GL_ERROR is not None:
        raise RuntimeError(_GL_ERROR)


import mujoco  # noqa: E402  (must follow configure_gl)
import numpy as np  # noqa: E402


def gl_context(width: int, height: int) -> object:
    """A current GL context of the chosen backend.

    The class is picked from ``GL_BACKEND`` explicitly, not from ``mujoco.GLContext``: that one is fixed
    when mujoco is first imported, which may have happened before this module set ``MUJOCO_GL``.
    """
    require_gl()
    try:
        if GL_BACKEND == "egl":
            from mujoco.egl import GLContext
        elif GL_BACKEND == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            GLContext = mujoco.GLContext
        context = GLContext(width, height)
        context.make_current()
    except Exception as err:
        raise RuntimeError(
            f"cannot create a {GL_BACKEND} GL context ({err}); if PyOpenGL was imported first with another "
            f"platform, import tpc_core.envs first or set MUJOCO_GL={GL_BACKEND} in the environment"
        ) from err
    return context


class SceneRenderer:
    """Offscreen renderer for one model and camera: RGB and foreground mask from one scene update.

    The mask is True on every pixel whose segmentation id is not the sky (id -1) nor one of
    ``background_geoms`` (the floor plane). Reflections and shadows on the floor count as background.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        height: int,
        width: int,
        *,
        camera: int,
        background_geoms: Sequence[int] = (),
        shadows: bool = False,
    ) -> None:
        if not -1 <= camera < model.ncam:
            raise ValueError(f"camera {camera} out of range [-1, {model.ncam})")
        self.model, self.height, self.width = model, height, width
        self._background_geoms = frozenset(int(g) for g in background_geoms)
        self._con = None
        self._gl = gl_context(width, height)
        vis = model.vis
        saved = (vis.global_.offwidth, vis.global_.offheight, vis.quality.shadowsize)
        try:  # the context copies these at creation; the (shared) model is restored right after
            vis.global_.offwidth, vis.global_.offheight = width, height
            if not shadows:
                vis.quality.shadowsize = 0
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        finally:
            vis.global_.offwidth, vis.global_.offheight, vis.quality.shadowsize = saved
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        if camera == -1:
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
            mujoco.mjv_defaultFreeCamera(model, self._camera)
        else:
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._camera.fixedcamid = camera
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._ids = np.empty((height, width, 3), np.uint8)

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(image (H, W, 3) uint8, foreground mask (H, W) bool)`` for ``data``'s kinematics."""
        if self._con is None:
            raise RuntimeError("SceneRenderer.render called after close()")
        self._gl.make_current()
        scene, flags = self._scene, self._scene.flags
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, scene
        )
        mujoco.mjr_render(self._rect, scene, self._con)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._con)
        seg, idcolor = mujoco.mjtRndFlag.mjRND_SEGMENT, mujoco.mjtRndFlag.mjRND_IDCOLOR
        saved = flags[seg], flags[idcolor]
        flags[seg] = flags[idcolor] = 1
        try:  # same scene, second pass: colours encode segid + 1 (0 = sky)
            mujoco.mjr_render(self._rect, scene, self._con)
            mujoco.mjr_readPixels(self._ids, None, self._rect, self._con)
        finally:
            flags[seg], flags[idcolor] = saved
        is_foreground = np.ones(scene.ngeom + 1, bool)
        is_foreground[0] = False
        geom_type = mujoco.mjtObj.mjOBJ_GEOM
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.objtype == geom_type and g.objid in self._background_geoms:
                is_foreground[g.segid + 1] = False
        ids = self._ids[::-1].astype(np.int32)
        segid = ids[..., 0] | (ids[..., 1] << 8) | (ids[..., 2] << 16)
        return self._rgb[::-1].copy(), is_foreground[np.minimum(segid, scene.ngeom)]

    def close(self) -> None:
        """Free the GL resources (idempotent)."""
        if getattr(self, "_con", None) is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
        if getattr(self, "_gl", None) is not None:
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown may have torn GL down already
            pass
