"""Tuning the paper's four knobs (window N, features K, variance threshold, k) on a validation split, by reuse.

The search scores every configuration of a grid exactly as refitting
:class:`~proprioterrain.model.TerrainClassifier` there would, but shares the work between configurations:

* features are computed once per window N, and one FCQ ranking per N serves every K (its prefixes);
* standardisation is fitted once per N (it is per column) and PCA once per (N, K): the eigen-decomposition of the
  top-left K × K block of one covariance matrix; a variance threshold only chooses how many components to keep;
* neighbours are searched once per component count at the largest k, and the votes counted for every k; the
  searches for the successive component counts of one (N, K) share their work (:func:`prefix_neighbours`);
* the windows N are scored in parallel processes.

Validation splits that do not leak: adjacent windows of one recording are near-duplicates, so a random subset of
windows (the paper's validation set) inflates validation accuracy. The default split (:class:`TimeBlocks`) cuts
each recording into contiguous time blocks, puts whole blocks on one side (stratified by terrain) and drops the
windows that straddle a fit/validation boundary; ``split="random"`` is the paper's.
"""

from proprioterrain.tuning.heads import (
    DEFAULT_HEAD_GRID,
    DEFAULT_KNN_FEATURES,
    HYPER_KEYS,
    HeadSearch,
    estimator,
    search_heads,
    search_recipes,
    tune_heads,
)
from proprioterrain.tuning.neighbours import prefix_neighbours
from proprioterrain.tuning.search import (
    DEFAULT_FEATURES,
    DEFAULT_NEIGHBORS,
    DEFAULT_VARIANCES,
    DEFAULT_WINDOWS,
    Grid,
    GridScores,
    TuneResult,
    parse_knob,
    pool_grids,
    score_grid,
    split_accuracy,
    tune,
)
from proprioterrain.tuning.speed import SpeedTable, parse_speed_edges, speed_bands, window_speeds
from proprioterrain.tuning.splits import (
    DROPPED,
    FIT,
    SPLITS,
    VALIDATION,
    TimeBlocks,
    random_sides,
    split_windows,
    time_blocks,
)

__all__ = [
    "DEFAULT_FEATURES",
    "DEFAULT_HEAD_GRID",
    "DEFAULT_KNN_FEATURES",
    "DEFAULT_NEIGHBORS",
    "DEFAULT_VARIANCES",
    "DEFAULT_WINDOWS",
    "DROPPED",
    "FIT",
    "HYPER_KEYS",
    "SPLITS",
    "VALIDATION",
    "Grid",
    "GridScores",
    "HeadSearch",
    "SpeedTable",
    "TimeBlocks",
    "TuneResult",
    "estimator",
    "parse_knob",
    "parse_speed_edges",
    "pool_grids",
    "prefix_neighbours",
    "random_sides",
    "score_grid",
    "search_heads",
    "search_recipes",
    "speed_bands",
    "split_accuracy",
    "split_windows",
    "time_blocks",
    "tune",
    "tune_heads",
    "window_speeds",
]
