"""The installed package's version, for `bcam-lab --version` and the files' provenance."""
from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version


def package_version() -> str:
    """bcam-lab's installed version ("unknown" when it runs from a tree not installed)."""
    try:
        return version("bcam-lab")
    except PackageNotFoundError:
        return "unknown"
