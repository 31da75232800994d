"""The package version (one place; the front door and the CLI read it)."""

__version__ = "0.1.0"
