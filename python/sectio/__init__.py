"""Sectio for Python: cut soft volumetric objects in real time.

A scene (a TOML file, text or a dictionary) gives a particle mass-spring lattice, its
material, the world, the solver and blades; a ``Simulation`` steps it on the CPU's cores or
on the GPU, and blades cut it while it runs::

    import sectio
    scene = sectio.Scene.from_file("scenes/paper-soft.toml")
    sim = sectio.Simulation(scene, backend="cpu")
    sim.step(5000)                         # 1 s at dt = 0.2 ms, GIL released
    sim.cut(0, distance=0.45, every=5)     # blade 0 cuts during the next steps
    sim.step(1000)
    x = sim.positions()                    # (N, 3) float32
    print(sim.pieces())

``sectio.run(scene)`` is ``sectio run`` (the same summary dictionary); ``sectio.sweep``
runs every combination of a grid of scene values, locally or on a Ray cluster, resumably.
"""

import os as _os


def _quiet_headless_vulkan() -> None:
    """As the command line does (crates/sectio/src/main.rs): without XDG_RUNTIME_DIR,
    Mesa's device-select layer makes libwayland print "error: XDG_RUNTIME_DIR is invalid
    or not set in the environment" whenever the GPU backend looks for adapters, though
    nothing failed; Mesa's own switch turns that layer off, unless the user set it, chose
    a device or names a Wayland display."""
    env = _os.environ
    runtime_dir = bool(env.get("XDG_RUNTIME_DIR")) and _os.path.isdir(env["XDG_RUNTIME_DIR"])
    chosen = any(k in env for k in ("NODEVICE_SELECT", "MESA_VK_DEVICE_SELECT", "WAYLAND_DISPLAY"))
    if not (runtime_dir or chosen):
        env["NODEVICE_SELECT"] = "1"


_quiet_headless_vulkan()

from ._sectio import (  # noqa: E402  (after the environment is set)
    Blade,
    BladeError,
    Scene,
    SceneError,
    Simulation,
    SimulationError,
    __version__,
    run,
)
from .sweeps import sweep, sweep_runs

__all__ = [
    "Blade",
    "BladeError",
    "Scene",
    "SceneError",
    "Simulation",
    "SimulationError",
    "__version__",
    "run",
    "sweep",
    "sweep_runs",
]
