"""mts-eval: replay, tune and report 3D Move to See (3DMTS) camera-array trials."""

from mts_eval.errors import MtsError

__version__ = "0.1.0"
__all__ = ["MtsError", "__version__"]
