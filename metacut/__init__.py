"""metacut: real-time interactive dissection of digital organs (metaballs + meshfree nodes).

The public API::

    import metacut as mc
    organ = mc.build_organ("liver.obj", texture="liver.png", scale=0.03, spheres=500, seed=1)
    organ.report(); organ.save("liver.organ")
    organ = mc.load_organ("liver.organ")
    organ = mc.default_organ()
    sim = mc.Simulation(organ, material=mc.Material(youngs_modulus=5e3, poisson_ratio=0.45))
    sim.pin(region=mc.Box(lower, upper)); grasper = sim.add_grasper(); sim.step()
"""

from typing import Any

from metacut.errors import (
    BuildError,
    MeshError,
    MetacutError,
    OrganFileError,
    ScenarioError,
    SimulationError,
)
from metacut.io.surface_mesh import SurfaceMesh, load_surface_mesh
from metacut.model.builder import BuildParameters, build_organ
from metacut.model.material import Material
from metacut.model.organ import Organ, load_organ
from metacut.version import __version__

__all__ = [
    "Balls",
    "Box",
    "BuildError",
    "BuildParameters",
    "Material",
    "MeshError",
    "MetacutError",
    "Organ",
    "OrganFileError",
    "ScenarioError",
    "Simulation",
    "SimulationError",
    "SurfaceMesh",
    "SurfaceSpot",
    "__version__",
    "build_organ",
    "default_organ",
    "load_organ",
    "load_surface_mesh",
    "write_piece_obj",
]


def default_organ(*, spheres: int = 500, seed: int = 0, quiet: bool = True) -> Organ:
    """The built-in procedural liver, built into an organ model."""
    return build_organ(None, spheres=spheres, seed=seed, quiet=quiet)


_LAZY = {
    "Simulation": "metacut.simulation",
    "Box": "metacut.geometry.regions",
    "Balls": "metacut.geometry.regions",
    "SurfaceSpot": "metacut.geometry.regions",
    "write_piece_obj": "metacut.io.export",
}


def __getattr__(name: str) -> Any:
    """Simulation (numba kernels) and the regions load on first use."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'metacut' has no attribute {name!r}")
