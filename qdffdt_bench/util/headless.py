"""Rendering MuJoCo envs (``evaluate --video``) on a machine without a display.

MuJoCo needs an OpenGL context to render. gymnasium picks it from ``MUJOCO_GL``; unset, it tries GLFW
first, which needs a display, and on a headless machine the first frame ends in ``FatalError: an OpenGL
platform library has not been loaded``. So, when there is no display and ``MUJOCO_GL`` is unset, one of
the headless backends is chosen before the first frame: EGL (GPU or Mesa), then OSMesa (software). Each is
tried in a child process (PyOpenGL fixes its platform for good on first import, so a failed try would
poison this process). The choice is set in this process's ``MUJOCO_GL`` and ``PYOPENGL_PLATFORM``, and said.
A user's own ``MUJOCO_GL`` is always left as it is.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

from .errors import BenchError

if TYPE_CHECKING:
    import gymnasium as gym

BACKENDS = ("egl", "osmesa")
"""Headless OpenGL backends of MuJoCo, in the order tried."""

_PROBE = "from mujoco.{0} import GLContext\nc = GLContext(16, 16)\nc.make_current()\nc.free()\n"

_chosen: str | None = None


def uses_mujoco(env: gym.Env) -> bool:
    """Whether ``env`` simulates with MuJoCo: an ``MjModel`` on its unwrapped env or on one of its parts
    (gymnasium-robotics' mazes and kitchen hold the MuJoCo env they drive)."""
    mujoco = sys.modules.get("mujoco")
    if mujoco is None:
        return False
    base = env.unwrapped
    return any(isinstance(x, mujoco.MjModel) or isinstance(getattr(x, "model", None), mujoco.MjModel)
               for x in (base, *vars(base).values()))


def needs_choice() -> bool:
    """Linux, no X or Wayland display, and no ``MUJOCO_GL`` of the user's."""
    return (sys.platform.startswith("linux") and not os.environ.get("DISPLAY")
            and not os.environ.get("WAYLAND_DISPLAY") and "MUJOCO_GL" not in os.environ)


def probe(backend: str) -> str | None:
    """None when ``backend`` makes a context in a fresh process, else the last line of its error."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE.format(backend)], env=env, capture_output=True,
                             text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return "no answer in 120 s"
    if res.returncode == 0:
        return None
    lines = [line.strip() for line in res.stderr.splitlines() if line.strip()]
    return lines[-1] if lines else f"exit code {res.returncode}"


def use_headless_gl(say: Callable[[str], object] = print) -> str | None:
    """Choose and set a headless backend where one is needed (see the module's docstring), once per process;
    ``say`` gets the one line that names it. Returns the backend chosen (None when none was needed)."""
    global _chosen
    if _chosen is not None or not needs_choice():
        return _chosen
    first = os.environ.get("PYOPENGL_PLATFORM", "").lower()  # a user's PyOpenGL platform goes first
    order = sorted(BACKENDS, key=lambda b: b != first)
    errors = []
    for backend in order:
        error = probe(backend)
        if error is None:
            os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = _chosen = backend
            say(f"video: no display, so MuJoCo renders with MUJOCO_GL={backend} (set MUJOCO_GL to choose another)")
            return backend
        errors.append(f"{backend}: {error}")
    raise BenchError(f"video: no display and no headless OpenGL for MuJoCo ({'; '.join(errors)}); install EGL "
                     "(apt install libegl1) or OSMesa (apt install libosmesa6) and set MUJOCO_GL=egl or "
                     "MUJOCO_GL=osmesa, or run under a display (xvfb-run -a qdffdt-bench ...)")
