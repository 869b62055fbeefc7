"""The one shared scikit-learn contract test for every estimator the project exposes."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from sklearn.base import BaseEstimator
from sklearn.utils.estimator_checks import parametrize_with_checks

from proprioterrain.model import TerrainClassifier
from proprioterrain.selection import FCQSelector


@parametrize_with_checks(
    [
        FCQSelector(n_features=2),
        TerrainClassifier(n_features=3, n_neighbors=3),
        TerrainClassifier(n_features=3, classifier="svm"),
        TerrainClassifier(n_features=3, classifier="gbt", n_rounds=30),
    ]
)
@pytest.mark.filterwarnings("ignore:asked for .* features but only")
def test_sklearn_estimator_contract(estimator: BaseEstimator, check: Callable[[BaseEstimator], None]) -> None:
    check(estimator)
