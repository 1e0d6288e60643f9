"""Finding PyVista and a working OpenGL before the first render.

Without any GL library VTK segfaults instead of raising, so off-screen rendering is first
tried in a subprocess; a failure there becomes one clear message. On a machine with no
display, off-screen rendering goes through OSMesa (Debian's ``libosmesa6``), chosen by
``VTK_DEFAULT_OPENGL_WINDOW=vtkOSOpenGLRenderWindow``, which is set here when it is unset.
"""
from __future__ import annotations

import functools
import os
import subprocess
import sys

from ..config import MissingExtra

INSTALL_VIZ = "pip install 'torchagent[viz]' (pyvista, imageio, imageio-ffmpeg, matplotlib)"
OSMESA_HINT = ("no working off-screen OpenGL: install Debian's libosmesa6 (apt-get install libosmesa6) "
               "and set VTK_DEFAULT_OPENGL_WINDOW=vtkOSOpenGLRenderWindow")

_PROBE = ("import pyvista as pv\n"
          "pl = pv.Plotter(off_screen=True, window_size=(32, 32))\n"
          "pl.add_mesh(pv.Sphere())\n"
          "img = pl.screenshot(return_img=True)\n"
          "assert img.shape[0] == 32\n"
          "print(type(pl.ren_win).__name__)\n")


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")


def prepare_offscreen_env() -> None:
    if not has_display():
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")


def require_pyvista():
    """Import and return pyvista, or raise MissingExtra naming the extra."""
    prepare_offscreen_env()
    try:
        import pyvista
    except ImportError:
        raise MissingExtra(f"PyVista is not installed: {INSTALL_VIZ}") from None
    return pyvista


@functools.lru_cache(maxsize=1)
def check_offscreen() -> str:
    """Render one tiny frame in a subprocess; return the render window class or raise MissingExtra."""
    require_pyvista()
    env = dict(os.environ)
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120, env=env)
    except subprocess.TimeoutExpired:
        raise MissingExtra(f"{OSMESA_HINT} (a test render hung)") from None
    if r.returncode != 0:
        why = "it crashed" if r.returncode < 0 else (r.stderr.strip().splitlines() or ["failed"])[-1][:200]
        raise MissingExtra(f"{OSMESA_HINT} (a test render: {why})")
    return r.stdout.strip()


SOFTWARE_GL = ("llvmpipe", "softpipe", "swrast", "software rasterizer")


def software_gl(plotter) -> bool:
    """Whether ``plotter``'s window draws with a software OpenGL (OSMesa, or Mesa's llvmpipe as
    under Xvfb), where multisampled anti-aliasing costs several times the rest of a render. Known
    after its first render; False before."""
    win = plotter.ren_win
    if win is None:
        return False
    if type(win).__name__ == "vtkOSOpenGLRenderWindow":
        return True
    try:
        caps = win.ReportCapabilities() or ""
    except Exception:  # noqa: BLE001 - no context yet
        return False
    renderer = next((line for line in caps.splitlines() if "renderer string" in line.lower()), "")
    return any(name in renderer.lower() for name in SOFTWARE_GL)


def every(plotter, ms: int, callback) -> None:
    """Call ``callback()`` every ``ms`` milliseconds while ``plotter``'s window is shown. Unlike
    PyVista's ``add_timer_event``, which renders the window again after every call, this renders
    nothing itself: a callback that shows a frame renders it once, and one that shows nothing
    costs no render."""
    plotter.iren.add_observer("TimerEvent", lambda *_: callback())
    plotter.iren.create_timer(ms)


def require_imageio():
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise MissingExtra(f"imageio is not installed: {INSTALL_VIZ}") from None
    return imageio
