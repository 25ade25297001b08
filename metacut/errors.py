"""Exceptions raised for user mistakes; the CLI prints their message without a traceback."""


class MetacutError(Exception):
    """Base of every error metacut raises for bad input; the message says what to do."""


class MeshError(MetacutError, ValueError):
    """A surface mesh file is missing, unreadable, or has a defect (names file and defect)."""


class OrganFileError(MetacutError, ValueError):
    """An organ file is missing, truncated, corrupt, or of an unsupported format version."""


class BuildError(MetacutError, ValueError):
    """Metaball construction cannot go on with the given input or parameters."""


class ScenarioError(MetacutError, ValueError):
    """A scenario file is missing, not valid TOML, or has a bad field (names file, line, key)."""


class SimulationError(MetacutError, RuntimeError):
    """A simulation was set up wrongly, or a step went non-finite or exploded (names what)."""
