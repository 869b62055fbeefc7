"""The Bayes filter per metre walked: its math against hand-computed cases, its distances, its spelling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proprioterrain.errors import InputError
from proprioterrain.smoothing import (
    FLOOR,
    BayesFilter,
    ExponentialSmoothing,
    MajoritySmoothing,
    forward_filter,
    parse_smoothing,
    sample_metres,
    transition_matrix,
    window_metres,
)


def test_standing_still_leaves_the_belief_unchanged() -> None:
    rng = np.random.default_rng(0)
    proba = rng.dirichlet(np.ones(4), size=50)
    metres = np.zeros(50)
    metres[0] = math.inf
    out = forward_filter(proba, metres)
    first = np.maximum(proba[0], FLOOR) / np.maximum(proba[0], FLOOR).sum()
    np.testing.assert_array_equal(out, np.broadcast_to(first, out.shape))


def test_a_long_walk_forgets_the_prior() -> None:
    proba = np.array([[0.97, 0.01, 0.02], [0.1, 0.6, 0.3]])
    out = forward_filter(proba, np.array([math.inf, 1e6]), floor=0.05)
    np.testing.assert_allclose(out[1], np.array([0.1, 0.6, 0.3]) / 1.0, rtol=1e-12)
    # floored: 0.01 → 0.05
    out = forward_filter(np.array([[0.5, 0.5, 0.0], [0.99, 0.01, 0.0]]), np.array([0.0, 1e6]), floor=0.05)
    np.testing.assert_allclose(out[1], np.array([0.99, 0.05, 0.05]) / 1.09, rtol=1e-12)


def test_constant_evidence_converges_to_its_class() -> None:
    proba = np.tile([0.3, 0.45, 0.25], (400, 1))
    out = forward_filter(proba, np.full(400, 0.02))
    assert np.all(out[1:, 1] > 0.45) and np.all(np.diff(out[:, 1]) >= 0) and out[-1][1] > 0.85


def test_two_states_by_hand() -> None:
    # λ = ln2/2 per metre, C = 2: over 1 m, g = exp(−λ·1·2) = 1/2, A = ½ I + ½ U = [[.75, .25], [.25, .75]]
    lam = math.log(2.0) / 2.0
    np.testing.assert_allclose(transition_matrix(1.0, 2, lam), [[0.75, 0.25], [0.25, 0.75]], rtol=1e-12)
    proba = np.array([[0.8, 0.2], [0.3, 0.7]])
    out = forward_filter(proba, np.array([math.inf, 1.0]), change_per_metre=lam, evidence_metres=1.0, floor=0.01)
    # prior (.8·.75 + .2·.25, .8·.25 + .2·.75) = (.65, .35); × (.3, .7) = (.195, .245) → (39/88, 49/88)
    np.testing.assert_allclose(out, [[0.8, 0.2], [39 / 88, 49 / 88]], rtol=1e-12)
    # half a metre of evidence of 1 m counts as the square root: (√.9, √.1) ∝ (3, 1) from a flat prior
    flat = np.array([[0.5, 0.5], [0.9, 0.1]])
    out = forward_filter(flat, np.array([math.inf, 0.5]), change_per_metre=lam, evidence_metres=1.0, floor=0.01)
    np.testing.assert_allclose(out[1], [0.75, 0.25], rtol=1e-12)


def test_the_prior_is_per_metre_whatever_the_split() -> None:
    a = transition_matrix(0.3, 5, 0.4) @ transition_matrix(0.9, 5, 0.4)
    np.testing.assert_allclose(a, transition_matrix(1.2, 5, 0.4), rtol=1e-12)
    small = transition_matrix(1e-4, 5, 0.4)
    assert small[0, 1:].sum() == pytest.approx(0.4e-4, rel=1e-3)  # h(d) ≈ λ d
    np.testing.assert_allclose(transition_matrix(1e9, 5, 0.4), np.full((5, 5), 0.2))


def test_online_equals_offline_step_by_step() -> None:
    rng = np.random.default_rng(1)
    proba = rng.dirichlet(np.ones(3), size=200)
    metres = rng.uniform(0.0, 0.05, 200)
    metres[[0, 120]] = math.inf
    metres[50:60] = 0.0
    online = BayesFilter(0.3, evidence_metres=0.2, floor=0.03)
    got = np.array([online(p, 0, float(d)).copy() for p, d in zip(proba, metres, strict=True)])
    np.testing.assert_array_equal(
        got, forward_filter(proba, metres, change_per_metre=0.3, evidence_metres=0.2, floor=0.03)
    )


@pytest.mark.parametrize(
    ("proba", "metres", "options"),
    [
        (np.ones((3, 2)) / 2, np.array([0.0, -0.1, 0.0]), {}),
        (np.ones((3, 2)) / 2, np.zeros(2), {}),
        (np.ones(3) / 3, np.zeros(3), {}),
        (np.ones((3, 2)) / 2, np.zeros(3), {"floor": 0.0}),
        (np.ones((3, 2)) / 2, np.zeros(3), {"change_per_metre": -1.0}),
        (np.ones((3, 2)) / 2, np.zeros(3), {"evidence_metres": 0.0}),
    ],
)
def test_bad_arguments_are_refused(proba: np.ndarray, metres: np.ndarray, options: dict[str, float]) -> None:
    with pytest.raises(InputError):
        forward_filter(proba, metres, **options)


def test_distances() -> None:
    time = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    vx = np.array([1.0, 1.0, 0.03, 0.0, np.nan])
    vy = np.array([0.0, 1.0, 0.0, 0.04, 0.0])
    # sample 2 and 3 stand still (under 0.05 m/s), sample 4 has no speed
    np.testing.assert_allclose(sample_metres(time, vx, vy), [0.0, 0.1 * math.sqrt(2.0), 0.0, 0.0, 0.0])
    per_sample = np.arange(10, dtype=np.float64)
    # windows end at 3, 4, 5 (one segment), then 8, 9 (a second segment)
    got = window_metres(per_sample, np.array([3, 4, 5, 8, 9]), np.array([0, 0, 0, 6, 6]))
    np.testing.assert_array_equal(got, [math.inf, 4.0, 5.0, math.inf, 9.0])


def test_parse_smoothing() -> None:
    assert isinstance(parse_smoothing("majority:3"), MajoritySmoothing)
    assert isinstance(parse_smoothing("ema:0.5"), ExponentialSmoothing)
    f = parse_smoothing("Bayes:0.1:0.5:0.05")
    assert isinstance(f, BayesFilter)
    assert (f.change_per_metre, f.evidence_metres, f.floor) == (0.1, 0.5, 0.05)
    assert f.spec == "bayes:0.1:0.5:0.05"
    again = parse_smoothing(f.spec)
    assert isinstance(again, BayesFilter) and again.spec == f.spec
    assert isinstance(parse_smoothing("bayes"), BayesFilter)
    for bad in ("bayes:x", "bayes:0", "bayes:0.1:0.5:0.05:9", "bayes:0.1:0.5:1.5"):
        with pytest.raises(InputError, match="bayes"):
            parse_smoothing(bad)
