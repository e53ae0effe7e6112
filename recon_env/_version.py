"""The package version, in the one place it is written (read by the build and by versions)."""

__version__ = "0.2.0"
