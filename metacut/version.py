"""The package version (one place, read by the organ file header and the package)."""

__version__ = "0.1.0"
