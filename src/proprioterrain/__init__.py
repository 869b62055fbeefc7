"""proprioterrain: which terrain a legged robot walks on, from its own proprioception.

Implements Villemure et al. (2024): windowed energy and mean features → FCQ mRMR → PCA → KNN, offline and online.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("proprioterrain")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

__all__ = ["__version__"]
