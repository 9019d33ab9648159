"""vitreo: an open, tested control stack for ophthalmic microsurgery robots."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vitreo")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
