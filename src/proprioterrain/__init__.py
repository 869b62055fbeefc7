"""proprioterrain: which terrain a legged robot walks on, from its own proprioception.

Implements Villemure et al. (2024): windowed energy and mean features → FCQ mRMR → PCA → KNN, offline and online.
The names below are the package's face; each is imported on first use, so ``import proprioterrain`` (and the
command line) stays light.
"""

from __future__ import annotations

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("proprioterrain")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

if TYPE_CHECKING:
    from proprioterrain.errors import ProprioterrainError
    from proprioterrain.features import FeatureSpec, Windows, window_features
    from proprioterrain.io import load_model, read_recording, save_model, write_recording
    from proprioterrain.model import PAPER, TerrainClassifier, TerrainModel, extend, train
    from proprioterrain.selection import FCQSelector
    from proprioterrain.signals import Recording, RecordingMeta
    from proprioterrain.streaming import Prediction, StreamingClassifier

#: public name → the module that defines it
_HOMES = {
    "FCQSelector": "selection",
    "FeatureSpec": "features",
    "PAPER": "model",
    "Prediction": "streaming",
    "ProprioterrainError": "errors",
    "Recording": "signals",
    "RecordingMeta": "signals",
    "StreamingClassifier": "streaming",
    "TerrainClassifier": "model",
    "TerrainModel": "model",
    "Windows": "features",
    "extend": "model",
    "load_model": "io",
    "read_recording": "io",
    "save_model": "io",
    "train": "model",
    "window_features": "features",
    "write_recording": "io",
}

__all__ = [
    "PAPER",
    "FCQSelector",
    "FeatureSpec",
    "Prediction",
    "ProprioterrainError",
    "Recording",
    "RecordingMeta",
    "StreamingClassifier",
    "TerrainClassifier",
    "TerrainModel",
    "Windows",
    "__version__",
    "extend",
    "load_model",
    "read_recording",
    "save_model",
    "train",
    "window_features",
    "write_recording",
]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'proprioterrain' has no attribute {name!r}")
    value = getattr(import_module(f"proprioterrain.{home}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_HOMES])
