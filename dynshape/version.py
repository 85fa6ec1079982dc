"""The package's version (a module of its own: the cache, reports and the CLI read it without
importing the package root, which imports every stage)."""

__version__ = "0.1.0"
