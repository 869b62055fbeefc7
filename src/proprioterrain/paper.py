"""The paper's settings (Villemure et al. 2024), in a module light enough for the command line to import.

:data:`PAPER` is the one source of the defaults of :func:`proprioterrain.model.train`,
:class:`~proprioterrain.model.TerrainClassifier` and the CLI.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["PAPER"]

#: window N (samples), features K, PCA cumulative explained-variance threshold, k of the KNN vote
PAPER: Mapping[str, Any] = {"window": 9, "n_features": 22, "variance": 0.65, "n_neighbors": 5}
