"""metacut: real-time interactive dissection of digital organs (metaballs + meshfree nodes)."""

from metacut.errors import BuildError, MeshError, MetacutError, OrganFileError

__all__ = ["BuildError", "MeshError", "MetacutError", "OrganFileError"]
__version__ = "0.1.0"
