"""The one neighbour vote: the array functions match scikit-learn's KNN, and the one-query path matches them."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.neighbors import KNeighborsClassifier

from proprioterrain import vote


def test_hand_counted_votes_ties_and_exact_matches() -> None:
    labels = np.array([[1, 1, 0, 0], [2, 0, 2, 1]])
    dist = np.array([[1.0, 2.0, 4.0, 4.0], [0.0, 0.0, 3.0, 5.0]])
    np.testing.assert_array_equal(vote.vote_fractions(labels, 3), [[0.5, 0.5, 0.0], [0.25, 0.25, 0.5]])
    assert vote.majority(vote.vote_fractions(labels, 3)).tolist() == [0, 2]  # the tie goes to class 0
    # row 0: weights 1, 1/2, 1/4, 1/4 → class 1 gets 1.5 of 2; row 1: the two exact matches share the vote
    np.testing.assert_allclose(vote.distance_fractions(labels, dist, 3), [[0.25, 0.75, 0.0], [0.5, 0.0, 0.5]])
    np.testing.assert_allclose(vote.novelty(dist, 2.0), [11 / 8, 1.0])


def test_array_vote_matches_scikit_learn() -> None:
    rng = np.random.default_rng(3)
    X, y = rng.normal(size=(300, 3)), rng.integers(0, 4, 300)
    Q = np.vstack([rng.normal(size=(60, 3)), X[:5]])  # five queries on training points: exact matches
    knn = KNeighborsClassifier(n_neighbors=7, weights="distance", algorithm="brute").fit(X, y)
    dist, idx = knn.kneighbors(Q)
    np.testing.assert_allclose(vote.distance_fractions(y[idx], dist, 4), knn.predict_proba(Q), atol=1e-12)
    plain = KNeighborsClassifier(n_neighbors=7, algorithm="brute").fit(X, y)
    np.testing.assert_allclose(vote.vote_fractions(y[idx], 4), plain.predict_proba(Q))
    np.testing.assert_array_equal(vote.majority(vote.vote_fractions(y[idx], 4)), plain.predict(Q))


@pytest.mark.parametrize("k", [1, 2, 5, 8])
def test_one_query_path_equals_the_array_functions(k: int) -> None:
    rng = np.random.default_rng(k)
    for _ in range(200):
        labels = rng.integers(0, 3, k)
        dist = np.sort(rng.choice([0.0, 0.5, 1.0, 2.0, 3.5], k))  # repeated distances and exact matches
        fractions, weighted, best, novelty = vote.vote_one(labels.tolist(), dist.tolist(), 3, 1.7)
        np.testing.assert_allclose(fractions, vote.vote_fractions(labels, 3), rtol=0, atol=1e-15)
        np.testing.assert_allclose(weighted, vote.distance_fractions(labels, dist, 3), rtol=1e-12)
        assert best == int(vote.majority(vote.vote_fractions(labels, 3)))
        assert novelty == pytest.approx(float(vote.novelty(dist, 1.7)), rel=1e-12)
