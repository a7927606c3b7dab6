"""Pick an offscreen OpenGL backend for MuJoCo before MuJoCo is imported.

MuJoCo and PyOpenGL read `MUJOCO_GL` / `PYOPENGL_PLATFORM` once, when they are first imported, and
a wrong choice only shows up minutes later, at the first frame. So `import socnav_mj` calls
`select_backend()` first:

- an explicit `MUJOCO_GL` is respected as it is;
- otherwise EGL is used when `libEGL` loads and one of its devices initialises (Mesa's software
  device counts, so this works without a GPU), else OSMesa when `libOSMesa` loads;
- if neither works nothing is set, and `check_rendering()` (called by the commands that render
  before they do any other work) says in one line which Debian packages to install.

The probe uses ctypes only (no mujoco, no PyOpenGL), so it costs milliseconds and cannot leave a GL
state behind for the real renderer.
"""

from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass

#: Debian packages that provide each backend (named in the error when none works)
DEBIAN_PACKAGES = {"egl": "libegl1 libgl1-mesa-dri", "osmesa": "libosmesa6"}

_EGL_PLATFORM_DEVICE_EXT = 0x313F


class RenderingUnavailableError(RuntimeError):
    """No offscreen OpenGL backend works on this machine (the message says what to install)."""


@dataclass(frozen=True)
class Backend:
    """The chosen backend, and how it was chosen (for error messages and `socnav-mj` output)."""

    name: str | None  # "egl", "osmesa", another MUJOCO_GL value, or None when nothing works
    reason: str


def _egl_works() -> bool:
    """True if libEGL loads and a device display initialises (what mujoco.egl does first)."""
    try:
        egl = ctypes.CDLL("libEGL.so.1")
    except OSError:
        return False
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    query_ptr = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    display_ptr = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if not query_ptr or not display_ptr:
        return False
    query_devices = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                                     ctypes.POINTER(ctypes.c_int))(query_ptr)  # fmt: skip
    platform_display = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p,
                                        ctypes.POINTER(ctypes.c_int))(display_ptr)  # fmt: skip
    count = ctypes.c_int(0)
    if not query_devices(0, None, ctypes.byref(count)) or count.value <= 0:
        return False
    devices = (ctypes.c_void_p * count.value)()
    if not query_devices(count.value, devices, ctypes.byref(count)):
        return False
    egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_int),
                                  ctypes.POINTER(ctypes.c_int)]  # fmt: skip
    egl.eglTerminate.argtypes = [ctypes.c_void_p]
    for device in devices[: count.value]:
        display = platform_display(_EGL_PLATFORM_DEVICE_EXT, device, None)
        if not display:
            continue
        major, minor = ctypes.c_int(0), ctypes.c_int(0)
        if egl.eglInitialize(display, ctypes.byref(major), ctypes.byref(minor)):
            egl.eglTerminate(display)
            return True
    return False


def _osmesa_works() -> bool:
    """True if libOSMesa loads and exports the call MuJoCo's OSMesa context needs."""
    for name in ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"):
        try:
            lib = ctypes.CDLL(name)
        except OSError:
            continue
        if hasattr(lib, "OSMesaCreateContextExt"):
            return True
    return False


_PROBES = {"egl": _egl_works, "osmesa": _osmesa_works}
_selected: Backend | None = None


def select_backend(environ: dict[str, str] | None = None) -> Backend:
    """Set `MUJOCO_GL` (and `PYOPENGL_PLATFORM`) to a working backend unless the user set one.

    `environ` defaults to `os.environ` (tests pass their own dict). Returns what was chosen.
    """
    global _selected
    env = os.environ if environ is None else environ
    chosen = env.get("MUJOCO_GL", "").strip()
    if chosen:
        backend = Backend(chosen.lower(), "MUJOCO_GL set by the user")
    else:
        backend = Backend(None, "neither EGL nor OSMesa could be loaded")
        for name, works in _PROBES.items():
            if works():
                env["MUJOCO_GL"] = name
                backend = Backend(name, f"MUJOCO_GL unset; {name} probed and works")
                break
    if backend.name in ("egl", "osmesa"):
        env.setdefault("PYOPENGL_PLATFORM", backend.name)
    if environ is None:
        _selected = backend
    return backend


def selected_backend() -> Backend:
    """The backend chosen at `import socnav_mj` (probing now if it was never chosen)."""
    return _selected if _selected is not None else select_backend()


def install_hint() -> str:
    """One line naming what to install (or set) to get offscreen rendering."""
    return (f"install EGL (apt-get install {DEBIAN_PACKAGES['egl']}) or OSMesa (apt-get install "
            f"{DEBIAN_PACKAGES['osmesa']}), or set MUJOCO_GL to a backend that works here")  # fmt: skip


def check_rendering(size: int = 16) -> Backend:
    """Render one small frame of an empty scene; raise RenderingUnavailableError if it fails.

    Commands that write videos call this before any long work, so a machine without a working
    backend fails in a second with one line, not after training.
    """
    backend = selected_backend()
    if backend.name is None:
        raise RenderingUnavailableError(f"offscreen rendering is unavailable ({backend.reason}): "
                                        + install_hint())  # fmt: skip
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
        data = mujoco.MjData(model)
        renderer = mujoco.Renderer(model, height=size, width=size)
        try:
            renderer.update_scene(data)
            frame = renderer.render()
        finally:
            renderer.close()
    except Exception as exc:  # every GL failure (ImportError, OSError, GLError...) means the same
        first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise RenderingUnavailableError(
            f"offscreen rendering with MUJOCO_GL={backend.name} failed ({first_line}): "
            + install_hint()
        ) from exc
    if frame.shape != (size, size, 3):
        raise RenderingUnavailableError(f"MUJOCO_GL={backend.name} rendered a frame of shape "
                                        f"{frame.shape}, expected {(size, size, 3)}")  # fmt: skip
    return backend
