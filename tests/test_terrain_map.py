"""The terrain map's Bayesian update, footprints and cell accuracy, on hand-reasoned values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proprioterrain.errors import InputError
from proprioterrain.terrain_map import MapLayers, TerrainMap, footprints, fuse_series, map_cell_accuracy

COSTS = {"a": 0.2, "b": 0.8, "unknown": 1.0}


def small_map(window: int = 1, floor: float = 0.1) -> TerrainMap:
    """4 × 4 cells of 1 m centred on (0, 0): cell (row 2, col 2) spans [0, 1) × [0, 1). The spatial prior is off:
    these tests reason about the fused evidence itself (the prior has its own tests below)."""
    return TerrainMap(("a", "b"), COSTS, window=window, resolution=1.0, width=4.0, height=4.0, origin=(0.0, 0.0),
                      floor=floor, spatial=0.0)  # fmt: skip


def test_one_window_is_floored_and_gives_the_expected_cost() -> None:
    m = small_map()
    m.push([[0.5, 0.5]])
    assert m.fuse([1.0, 0.0])
    layers = m.layers()
    # q = 0.9·(1, 0) + 0.1/2 = (0.95, 0.05): one window never makes a cell certain
    assert layers.probabilities[2, 2] == pytest.approx([0.95, 0.05])
    assert layers.class_layer[2, 2] == 0
    assert layers.cost_layer[2, 2] == 23  # 0.95·0.2 + 0.05·0.8 = 0.23
    assert layers.visited.sum() == 1
    assert (layers.class_layer == -1).sum() == 15 and (layers.cost_layer == -1).sum() == 15
    assert layers.origin == (-2.0, -2.0)


def test_contrary_windows_cancel_and_agreeing_ones_multiply() -> None:
    m = small_map()
    m.push([[0.5, 0.5]])
    m.fuse([1.0, 0.0])
    m.fuse([0.0, 1.0])
    assert m.layers().probabilities[2, 2] == pytest.approx([0.5, 0.5])
    assert m.layers().cost_layer[2, 2] == 50
    m.fuse([1.0, 0.0])
    m.fuse([1.0, 0.0])
    # two net windows for "a": 0.95² : 0.05² = 361 : 1
    assert m.layers().probabilities[2, 2, 0] == pytest.approx(361 / 362)


def test_a_doubtful_window_is_not_fused_below_the_minimum_confidence() -> None:
    m = TerrainMap(("a", "b"), COSTS, window=1, resolution=1.0, width=4.0, height=4.0, origin=(0.0, 0.0),
                   min_confidence=0.8)  # fmt: skip
    m.push([[0.5, 0.5]])
    assert not m.fuse([0.6, 0.4])  # top probability 0.6 < 0.8: left out, counted
    assert m.n_doubtful == 1 and m.n_fused == 0 and not m.visited.any()
    assert m.fuse([0.2, 0.8])  # 0.8 is enough
    assert m.layers().class_layer[2, 2] == 1 and m.n_fused == 1
    with pytest.raises(InputError, match="min_confidence"):
        TerrainMap(("a", "b"), COSTS, window=1, min_confidence=1.2)


def test_a_window_is_shared_between_its_cells_and_divided_by_its_length() -> None:
    m = small_map(window=2)
    m.push([[0.5, 0.5]])
    m.push([[1.5, 0.5]])
    m.fuse([1.0, 0.0])
    # each cell holds 1 of the 2 points of a 2-sample window: weight 1/2 · 1/2 = 1/4, so odds 19^(1/4)
    odds = 19.0**0.25
    proba = m.layers().probabilities
    assert proba[2, 2, 0] == pytest.approx(odds / (1 + odds))
    assert proba[2, 3, 0] == pytest.approx(odds / (1 + odds))
    assert m.weight[2, 2] == pytest.approx(0.25)


def test_the_window_holds_only_the_last_samples_and_a_reset_forgets_them() -> None:
    m = small_map(window=1)
    m.push([[0.5, 0.5]])
    m.push([[-1.5, -1.5]])  # the window is now only this sample: cell (0, 0)
    m.fuse([0.0, 1.0])
    assert m.layers().visited[0, 0] and not m.layers().visited[2, 2]
    m.reset_window()
    assert not m.fuse([0.0, 1.0])  # nothing left to fuse into
    assert m.n_fused == 1


def test_points_off_the_map_and_unusable_probabilities_are_ignored() -> None:
    m = small_map()
    m.push([[10.0, 0.0]])
    assert not m.fuse([1.0, 0.0])
    assert m.n_outside == 1 and not m.visited.any()
    m.push([[0.5, 0.5]])
    assert not m.fuse([0.0, 0.0]) and not m.fuse([math.nan, 1.0]) and not m.fuse([1.0])
    assert not m.visited.any()


def test_origin_is_the_robots_start_unless_given() -> None:
    m = TerrainMap(("a", "b"), COSTS, window=1, resolution=0.5, width=10.0, height=6.0)
    m.push([[3.0, 4.0], [5.0, 4.0]])
    assert m.origin == (4.0 - 5.0, 4.0 - 3.0)
    assert (m.rows, m.cols) == (12, 20)


def _block(spatial: float, centre: list[float], repeats: int = 1) -> TerrainMap:
    """3 × 3 cells of 1 m: the eight outer ones fused once with a sure "a", the centre with ``centre`` ×
    ``repeats``; one cell (row 0, column 0 of a 4 × 4 map) stays unvisited."""
    m = TerrainMap(("a", "b"), COSTS, window=1, resolution=1.0, width=4.0, height=4.0, origin=(0.0, 0.0),
                   spatial=spatial)  # fmt: skip
    for x in (-0.5, 0.5, 1.5):
        for y in (-0.5, 0.5, 1.5):
            m.push([[x, y]])
            for _ in range(repeats if (x, y) == (0.5, 0.5) else 1):
                m.fuse(centre if (x, y) == (0.5, 0.5) else [1.0, 0.0])
    return m


def test_the_spatial_prior_lets_a_weakly_evidenced_cell_take_its_neighbours_terrain() -> None:
    # centre: q = 0.9·(0.3, 0.7) + 0.05 = (0.32, 0.68), log-odds 0.75 for "b"; its 8 neighbours are each
    # (0.95, 0.05) or more for "a", so with β = 1 the field favours "a" by about 8 × 0.9 = 7.2 > 0.75
    off, on = _block(0.0, [0.3, 0.7]), _block(1.0, [0.3, 0.7])
    assert off.layers().class_layer[2, 2] == 1
    assert on.layers().class_layer[2, 2] == 0
    assert (on.layers().class_layer[1:4, 1:4] == 0).all()
    assert on.layers().probabilities[0, 0] == pytest.approx([0.5, 0.5])  # unvisited: uniform, not smoothed
    assert on.layers().class_layer[0, 0] == -1 and on.visited.sum() == 9
    # the fused evidence is untouched: switching the prior off gives back the plain posterior
    on.spatial = 0.0
    assert on.layers().probabilities == pytest.approx(off.layers().probabilities)


def test_the_spatial_prior_keeps_a_cell_with_much_consistent_evidence() -> None:
    # ten sure "b" windows: log-odds 10 · ln(0.95/0.05) ≈ 29 for "b", far above the neighbours' field (≤ 8 β, β = 1)
    m = _block(1.0, [0.0, 1.0], repeats=10)
    assert m.layers().class_layer[2, 2] == 1
    with pytest.raises(InputError, match="spatial"):
        TerrainMap(("a", "b"), COSTS, window=1, spatial=-0.5)


@pytest.mark.parametrize(
    ("options", "needle"),
    [({"resolution": 0.0}, "resolution"), ({"width": 0.1}, "extent"), ({"floor": 1.0}, "floor"),
     ({"window": 0}, "window")],
)  # fmt: skip
def test_bad_map_options_are_refused(options: dict[str, float], needle: str) -> None:
    kwargs: dict[str, float] = {"window": 1, **options}
    with pytest.raises(InputError, match=needle):
        TerrainMap(("a",), COSTS, **kwargs)  # type: ignore[arg-type]


def test_footprints_rotate_the_feet_by_the_body_pose_and_keep_stance_feet() -> None:
    s = math.sqrt(0.5)
    names = ["body.odom.position.x", "body.odom.position.y", "body.odom.position.z", "body.odom.orientation.x",
             "body.odom.orientation.y", "body.odom.orientation.z", "body.odom.orientation.w"]  # fmt: skip
    row = [1.0, 2.0, 0.5, 0.0, 0.0, s, s]  # yawed 90°: body x is world y
    for k, leg in enumerate(("fl", "fr", "hl", "hr")):
        names += [f"foot.{leg}.position_rt_body.{a}" for a in "xyz"] + [f"foot.{leg}.contact"]
        row += [1.0, 0.1 * k, -0.5, 1.0 if leg in ("fl", "hr") else 2.0]
    feet = footprints(names, [row])
    assert feet.points.shape == (1, 4, 2)
    assert feet.points[0, 0] == pytest.approx([1.0, 3.0])
    assert feet.points[0, 3] == pytest.approx([1.0 - 0.3, 3.0])
    assert feet.stance.tolist() == [[True, False, False, True]]
    assert feet.at(0).shape == (2, 2)


def test_footprints_fall_back_to_the_body_position_and_need_it() -> None:
    feet = footprints(["body.odom.position.x", "body.odom.position.y", "joint.fl_kn.load"], [[1.0, 2.0, 9.0]])
    assert feet.points.tolist() == [[[1.0, 2.0]]] and feet.stance.tolist() == [[True]]
    with pytest.raises(InputError, match=r"body position: no signal body\.odom\.position\.x"):
        footprints(["joint.fl_kn.load"], [[1.0]])
    with pytest.raises(InputError, match="unknown pose frame"):
        footprints(["body.odom.position.x"], [[1.0]], frame="map")


def test_cell_accuracy_is_the_share_of_visited_cells_matching_the_majority_label() -> None:
    # three samples in cell (2, 2) labelled a, a, b; two in cell (2, 3) labelled b; one unlabelled in (0, 0)
    names = ["body.odom.position.x", "body.odom.position.y"]
    xy = [[0.5, 0.5], [0.6, 0.5], [0.7, 0.5], [1.5, 0.5], [1.6, 0.5], [-1.5, -1.5]]
    labels = ["a", "a", "b", "b", "b", ""]
    feet = footprints(names, xy)
    m = small_map()
    use = [True] * 6
    proba = [[1.0, 0.0]] * 6  # every window says "a"
    layers = fuse_series(m, feet, proba, use).layers()
    assert layers.visited.sum() == 3
    # cell (2, 2): majority a = fused a; cell (2, 3): majority b ≠ a; cell (0, 0) has no labelled sample
    assert map_cell_accuracy(layers, feet, labels) == pytest.approx(0.5)
    assert map_cell_accuracy(layers, feet, [""] * 6) is None


def test_fuse_series_fuses_only_the_classified_windows_and_resets() -> None:
    feet = footprints(["body.odom.position.x", "body.odom.position.y"], [[0.5, 0.5], [1.5, 0.5], [1.5, 1.5]])
    m = small_map(window=2)
    fuse_series(m, feet, [[1.0, 0.0]] * 3, [False, False, True], resets=[False, False, True])
    # the reset before sample 2 leaves only sample 2 in the window: one cell, weight 1/2
    assert m.visited.sum() == 1 and m.weight[3, 3] == pytest.approx(0.5)


def test_layers_round_trip_through_arrays() -> None:
    m = small_map()
    m.push([[0.5, 0.5]])
    m.fuse([0.2, 0.8])
    layers = m.layers()
    back = MapLayers.from_arrays({k: np.asarray(v) for k, v in layers.to_arrays().items()})
    assert back.classes == layers.classes and back.frame == "odom" and back.origin == layers.origin
    assert back.resolution == 1.0
    assert np.array_equal(back.class_layer, layers.class_layer) and np.array_equal(back.cost_layer, layers.cost_layer)
    assert np.array_equal(back.probabilities, layers.probabilities)
