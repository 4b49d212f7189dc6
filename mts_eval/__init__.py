"""mts-eval: replay, tune and report 3D Move to See (3DMTS) camera-array trials."""

from importlib.metadata import PackageNotFoundError, version

from mts_eval.errors import MtsError

try:
    __version__ = version("mts-eval")  # written once, in pyproject.toml
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
__all__ = ["MtsError", "__version__"]
