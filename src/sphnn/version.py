"""The package version, from the installed distribution's metadata (a leaf
module: the modules that stamp files with it import it from here, not from
the package ``__init__`` that imports them)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

__all__ = ["__version__"]

try:  # the installed distribution's version (pyproject.toml is the one source)
    __version__ = version("sphnn")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
