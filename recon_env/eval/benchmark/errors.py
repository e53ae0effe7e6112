"""The benchmark's error type."""

from __future__ import annotations


class BenchmarkError(ValueError):
    """A benchmark that cannot run as asked (raised before any episode runs)."""
