"""A 2-D terrain map: every classified window fused into the grid cells under the stance feet that made it.

Core level: no ROS, no files. A :class:`TerrainMap` is a grid (``resolution`` m per cell, ``width`` × ``height``
m) in the odometry frame, centred on the robot's first position unless an ``origin`` is given. It keeps, per
cell, the log of a belief over the model's classes (uniform prior).

The update is a normalised product of per-window class probabilities with a floor: a window's vote fractions
``p`` become ``q = (1 − floor)·p + floor/C`` before their logarithm is added, so no single window can drive a
class to probability 0 (the k neighbours' votes are often exactly 0 or 1) and a cell stays revisable by later
windows. Each window is fused into the cells its stance feet stood on during the window, weighted by the share
of its stance foot positions in the cell and by ``1/N``: consecutive windows share N − 1 of their N samples, so
without the ``1/N`` the same evidence would count N times and cells would become certain N times too fast.

Foot positions come from the recording's ``foot.<leg>.position_rt_body.*`` (body frame) rotated and moved by the
body pose ``body.<frame>.{position,orientation}.*``; a foot is in stance when ``foot.<leg>.contact`` is 1
(``CONTACT_MADE``). Without foot positions the body position stands in for the footprint.

Terrain is spatially coherent, so the layers can add a **spatial prior** between neighbouring cells
(``spatial`` = β > 0): a Potts Markov random field over the visited cells, solved by a few rounds of mean-field
updates, ``q_i ∝ exp(log b_i + β Σ_{j ∈ N(i)} q_j)`` over the 8 neighbours ``N(i)`` that were visited (``log b_i``
the cell's fused evidence). A cell with little or split evidence takes its neighbours' terrain; a cell with much
consistent evidence keeps its own. The fused evidence itself is never changed (the prior acts on each snapshot),
so the map stays a pure function of the windows fused so far.

Outputs (:meth:`TerrainMap.layers`): the class layer (argmax, −1 unvisited), the cost layer (expected
traversability cost under the belief, 0–100 as a ``nav_msgs/OccupancyGrid``, −1 unknown) and the visited mask,
as arrays with the grid's metadata.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from proprioterrain._geometry import quat_rotate
from proprioterrain.errors import InputError
from proprioterrain.schema import AXES, CONTACT_MADE, LEGS, POSE_FRAMES
from proprioterrain.signals import UNLABELLED

__all__ = [
    "DEFAULT_EXTENT",
    "DEFAULT_FLOOR",
    "DEFAULT_MIN_CONFIDENCE",
    "DEFAULT_RESOLUTION",
    "DEFAULT_SPATIAL",
    "SPATIAL_ITERATIONS",
    "UNVISITED",
    "Footprints",
    "MapLayers",
    "TerrainMap",
    "footprint_signals",
    "footprints",
    "fuse_series",
    "map_cell_accuracy",
]

DEFAULT_RESOLUTION = 0.5
"""Metres per cell: about the distance Spot walks during the paper's 0.5 s window at 1 m/s."""
DEFAULT_EXTENT = 60.0
"""Side of the square map in metres."""
DEFAULT_FLOOR = 0.1
"""Share of a uniform distribution mixed into each window's probabilities before fusion."""
DEFAULT_MIN_CONFIDENCE = 0.0
"""Top class probability below which a window is not fused (0: every classified window is)."""
DEFAULT_SPATIAL = 0.0
"""Coupling β of the spatial prior between neighbouring cells (0: off); chosen on validation operator runs
(seeds 11-16, README "Terrain map", ``benchmarks/study_map_model.py``) for the map model (every feature family,
K = 125, ``ens``): 0.920 off against 0.910 at β = 0.25 and less with more coupling. (For the paper-feature map
model before it, 0.25 had been the best, by 0.010.)"""
SPATIAL_ITERATIONS = 5
"""Mean-field rounds of the spatial prior (a fixed count: the snapshot is deterministic)."""
UNVISITED = -1


def footprint_signals(frame: str = "odom") -> tuple[str, ...]:
    """The signals :func:`footprints` reads when the feet are known (body pose in ``frame``, feet, contacts)."""
    if frame not in POSE_FRAMES:
        raise InputError(f"unknown pose frame {frame!r} (use {', '.join(POSE_FRAMES)})")
    pose = (*(f"body.{frame}.position.{a}" for a in AXES), *(f"body.{frame}.orientation.{a}" for a in (*AXES, "w")))
    feet = tuple(f"foot.{leg}.position_rt_body.{a}" for leg in LEGS for a in AXES)
    return (*pose, *feet, *(f"foot.{leg}.contact" for leg in LEGS))


@dataclass(frozen=True)
class Footprints:
    """Per sample, the world (odometry-frame) x/y of each foot, ``(n, k, 2)``, and whether it was in stance
    ``(n, k)``; ``k`` is 4 with foot positions, 1 (the body) without."""

    points: NDArray[np.float64]
    stance: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def at(self, i: int) -> NDArray[np.float64]:
        """The stance points of sample ``i``, ``(m, 2)``."""
        return self.points[i][self.stance[i]]


def footprints(names: Sequence[str], values: ArrayLike, *, frame: str = "odom") -> Footprints:
    """The stance foot positions of every row of ``values`` (columns named ``names``) in the ``frame`` odometry.

    Needs ``body.<frame>.position.{x,y}``; the orientation, foot positions and contacts are used when present
    (no orientation: the body axes are taken as the frame's; no contacts: every foot counts as in stance).
    """
    sig = footprint_signals(frame)
    lookup = {n: i for i, n in enumerate(names)}
    rows = np.atleast_2d(np.asarray(values, dtype=np.float64))
    pos_names = sig[:3]
    missing = [n for n in pos_names[:2] if n not in lookup]
    if missing:
        raise InputError(f"the map needs the body position: no signal {missing[0]}")
    body = np.column_stack([rows[:, lookup[n]] if n in lookup else np.zeros(len(rows)) for n in pos_names])
    feet = sig[7 : 7 + 3 * len(LEGS)]
    if not all(n in lookup for n in feet):
        return Footprints(body[:, None, :2].copy(), np.ones((len(rows), 1), dtype=np.bool_))
    quat_names = sig[3:7]
    if all(n in lookup for n in quat_names):
        quat = rows[:, [lookup[n] for n in quat_names]]
        norm = np.linalg.norm(quat, axis=1, keepdims=True)
        quat = np.where(norm > 0, quat / np.where(norm > 0, norm, 1.0), [0.0, 0.0, 0.0, 1.0])
    else:
        quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(rows), 1))
    rel = rows[:, [lookup[n] for n in feet]].reshape(len(rows), len(LEGS), 3)
    world = body[:, None, :] + quat_rotate(quat[:, None, :], rel)
    contacts = sig[7 + 3 * len(LEGS) :]
    if all(n in lookup for n in contacts):
        stance = np.round(rows[:, [lookup[n] for n in contacts]]) == CONTACT_MADE
    else:
        stance = np.ones((len(rows), len(LEGS)), dtype=np.bool_)
    return Footprints(np.ascontiguousarray(world[:, :, :2]), stance)


@dataclass(frozen=True)
class MapLayers:
    """A snapshot of the map: layers indexed ``[row, column]`` = ``[y, x]`` (row 0 at ``origin``'s y), the
    layout of ``nav_msgs/OccupancyGrid.data``.

    ``origin`` is the frame position of the lower-left corner of cell (0, 0); ``classes[class_layer[r, c]]`` is
    a visited cell's terrain; ``cost_layer`` is 0–100 (−1 unknown); ``probabilities`` is ``(rows, cols, C)``
    (uniform where unvisited).
    """

    classes: tuple[str, ...]
    class_layer: NDArray[np.int8]
    cost_layer: NDArray[np.int8]
    visited: NDArray[np.bool_]
    probabilities: NDArray[np.float64]
    resolution: float
    origin: tuple[float, float]
    frame: str

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) = (height, width) in cells."""
        return (int(self.visited.shape[0]), int(self.visited.shape[1]))

    def to_arrays(self) -> dict[str, NDArray[Any]]:
        """Every layer and the metadata as named arrays (what ``replay --map-out`` writes into an ``.npz``)."""
        return {
            "classes": np.array(self.classes, dtype=np.str_),
            "class_layer": self.class_layer,
            "cost_layer": self.cost_layer,
            "visited": self.visited,
            "probabilities": self.probabilities,
            "resolution": np.array(self.resolution),
            "origin": np.array(self.origin),
            "frame": np.array(self.frame),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, NDArray[Any]]) -> MapLayers:
        """Inverse of :meth:`to_arrays`."""
        origin = np.asarray(arrays["origin"], dtype=np.float64)
        return cls(
            classes=tuple(str(c) for c in np.asarray(arrays["classes"]).tolist()),
            class_layer=np.asarray(arrays["class_layer"], dtype=np.int8),
            cost_layer=np.asarray(arrays["cost_layer"], dtype=np.int8),
            visited=np.asarray(arrays["visited"], dtype=np.bool_),
            probabilities=np.asarray(arrays["probabilities"], dtype=np.float64),
            resolution=float(arrays["resolution"]),
            origin=(float(origin[0]), float(origin[1])),
            frame=str(arrays["frame"]),
        )


class TerrainMap:
    """Per-cell class beliefs on a grid, fed window by window (see the module doc for the update).

    Parameters
    ----------
    classes : sequence of str
        The model's classes, in the order of the probabilities given to :meth:`fuse`.
    costs : mapping
        Terrain → traversability cost (0 easiest … 1 avoid, the classifier's cost map); key ``"unknown"`` is the
        cost of classes not listed. The cost layer is the expected cost × 100, clipped to 100.
    window : int
        Samples per classified window (the model's N): :meth:`fuse` uses the stance points of the last ``window``
        samples :meth:`push`-ed.
    resolution, width, height : float
        Cell side and map size in metres.
    origin : (x, y), optional
        Frame position of the map's centre; None = the first pushed sample's footprint centre (the robot's start).
    floor : float
        In [0, 1): the share of a uniform distribution mixed into each window's probabilities.
    frame : str
        Name of the frame the positions are in (carried into the layers' metadata).
    min_confidence : float
        Windows whose top class probability is below it are not fused (counted in ``n_doubtful``): a doubtful
        window is more often wrong, and a wrong window's evidence stays in its cells.
    spatial : float
        Coupling β ≥ 0 of the spatial prior between neighbouring visited cells (module doc; 0: off).
    """

    def __init__(
        self,
        classes: Sequence[str],
        costs: Mapping[str, float],
        *,
        window: int,
        resolution: float = DEFAULT_RESOLUTION,
        width: float = DEFAULT_EXTENT,
        height: float = DEFAULT_EXTENT,
        origin: tuple[float, float] | None = None,
        floor: float = DEFAULT_FLOOR,
        frame: str = "odom",
        min_confidence: float = DEFAULT_MIN_CONFIDENCE,
        spatial: float = DEFAULT_SPATIAL,
    ) -> None:
        if not classes:
            raise InputError("the map needs at least one class")
        if not (math.isfinite(resolution) and resolution > 0):
            raise InputError(f"map resolution must be a positive number of metres, got {resolution}")
        if not (math.isfinite(width) and math.isfinite(height) and width >= resolution and height >= resolution):
            raise InputError(f"map extent must be at least one cell ({resolution} m), got {width} × {height} m")
        if not 0.0 <= floor < 1.0:
            raise InputError(f"map probability floor must be in [0, 1), got {floor}")
        if window < 1:
            raise InputError(f"map window must be at least one sample, got {window}")
        if not 0.0 <= min_confidence <= 1.0:
            raise InputError(f"map min_confidence must be in [0, 1], got {min_confidence}")
        if not (math.isfinite(spatial) and spatial >= 0.0):
            raise InputError(f"map spatial coupling must be a number ≥ 0, got {spatial}")
        self.classes = tuple(classes)
        unknown = float(costs.get("unknown", 1.0))
        self.class_costs = np.array([float(costs.get(c, unknown)) for c in self.classes])
        self.window = int(window)
        self.resolution = float(resolution)
        self.cols = round(width / resolution)
        self.rows = round(height / resolution)
        self.floor = float(floor)
        self.min_confidence = float(min_confidence)
        self.spatial = float(spatial)
        self.frame = frame
        self.origin: tuple[float, float] | None = None if origin is None else self._corner(origin)
        self.log_belief = np.zeros((self.rows, self.cols, len(self.classes)))
        self.weight = np.zeros((self.rows, self.cols))
        self._recent: deque[NDArray[np.float64]] = deque(maxlen=self.window)
        self.n_fused = 0
        self.n_outside = 0
        self.n_doubtful = 0

    def _corner(self, centre: tuple[float, float]) -> tuple[float, float]:
        return (centre[0] - self.cols * self.resolution / 2, centre[1] - self.rows * self.resolution / 2)

    # ------------------------------------------------------------------ input
    def push(self, points: ArrayLike) -> None:
        """The stance foot positions ``(m, 2)`` of the next sample (m may be 0); the first sets the origin when
        none was given."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if self.origin is None and pts.size:
            self.origin = self._corner((float(pts[:, 0].mean()), float(pts[:, 1].mean())))
        self._recent.append(pts)

    def reset_window(self) -> None:
        """Forget the recent samples (a gap or reset of the classifier's window)."""
        self._recent.clear()

    def cells(self, points: ArrayLike) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.bool_]]:
        """Row and column of each point ``(m, 2)`` and whether it lies on the map."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if self.origin is None:
            none = np.zeros(len(pts), dtype=np.intp)
            return none, none, np.zeros(len(pts), dtype=np.bool_)
        col = np.floor((pts[:, 0] - self.origin[0]) / self.resolution).astype(np.intp)
        row = np.floor((pts[:, 1] - self.origin[1]) / self.resolution).astype(np.intp)
        inside = (col >= 0) & (col < self.cols) & (row >= 0) & (row < self.rows)
        return row, col, inside

    def fuse(self, probabilities: ArrayLike) -> bool:
        """Fuse one window's class probabilities into the cells under the last ``window`` samples' stance feet.

        Returns False (nothing fused) when those samples have no stance point on the map, or when the window's
        top probability is below ``min_confidence``.
        """
        p = np.asarray(probabilities, dtype=np.float64).reshape(-1)
        if p.size != len(self.classes) or not np.all(np.isfinite(p)) or p.sum() <= 0:
            return False
        if p.max() / p.sum() < self.min_confidence:
            self.n_doubtful += 1
            return False
        pts = np.concatenate(list(self._recent)) if self._recent else np.empty((0, 2))
        row, col, inside = self.cells(pts)
        if not inside.any():
            self.n_outside += int(pts.shape[0] > 0)
            return False
        q = (1.0 - self.floor) * (p / p.sum()) + self.floor / len(self.classes)
        flat = np.bincount(row[inside] * self.cols + col[inside], minlength=self.rows * self.cols)
        share = flat.reshape(self.rows, self.cols) / (pts.shape[0] * self.window)
        hit = share > 0
        self.log_belief[hit] += share[hit][:, None] * np.log(q)[None, :]
        self.weight += share
        self.n_fused += 1
        return True

    # ------------------------------------------------------------------ output
    @property
    def visited(self) -> NDArray[np.bool_]:
        return np.asarray(self.weight > 0)

    def probabilities(self) -> NDArray[np.float64]:
        """The per-cell posterior ``(rows, cols, C)`` (uniform where unvisited), with the spatial prior when
        ``spatial`` > 0."""
        proba = _softmax(self.log_belief)
        if self.spatial > 0:
            proba = _mean_field(self.log_belief, proba, self.visited, self.spatial, SPATIAL_ITERATIONS)
        return proba

    def layers(self) -> MapLayers:
        """The class and cost layers, visited mask, posterior and grid metadata, as a snapshot."""
        proba = self.probabilities()
        seen = self.visited
        klass = np.where(seen, proba.argmax(axis=2), UNVISITED).astype(np.int8)
        expected = proba @ self.class_costs
        cost = np.where(seen, np.clip(np.rint(expected * 100.0), 0, 100), UNVISITED).astype(np.int8)
        origin = self.origin if self.origin is not None else (0.0, 0.0)
        return MapLayers(self.classes, klass, cost, seen, proba, self.resolution, origin, self.frame)


def _softmax(z: NDArray[np.float64]) -> NDArray[np.float64]:
    e = np.exp(z - z.max(axis=2, keepdims=True))
    return np.asarray(e / e.sum(axis=2, keepdims=True))


def _mean_field(
    log_belief: NDArray[np.float64], proba: NDArray[np.float64], visited: NDArray[np.bool_], beta: float, rounds: int
) -> NDArray[np.float64]:
    """Mean-field rounds of the Potts prior over the visited cells' 8-neighbourhoods (module doc)."""
    seen = visited[..., None]
    q = np.where(seen, proba, 0.0)
    for _ in range(rounds):
        pad = np.pad(q, ((1, 1), (1, 1), (0, 0)))
        rows, cols = q.shape[:2]
        field = sum(
            pad[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols] for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc
        )
        q = np.where(seen, _softmax(log_belief + beta * np.asarray(field)), 0.0)
    return np.asarray(np.where(seen, q, 1.0 / q.shape[2]))


def fuse_series(
    tmap: TerrainMap,
    feet: Footprints,
    probabilities: ArrayLike,
    use: ArrayLike,
    *,
    resets: ArrayLike | None = None,
    skipped: ArrayLike | None = None,
    after: Callable[[int, TerrainMap], object] | None = None,
) -> TerrainMap:
    """Feed every sample's stance points to ``tmap`` and fuse ``probabilities[i]`` where ``use[i]`` (the windows
    ending at sample ``i`` that were classified); ``resets[i]`` forgets the recent samples before sample ``i``;
    ``skipped[i]`` samples the classifier did not take are not pushed (they are in no window). ``after(i, tmap)``
    is called once sample ``i`` is done (e.g. to take snapshots at a rate)."""
    proba = np.asarray(probabilities, dtype=np.float64)
    mask = np.asarray(use, dtype=np.bool_)
    none = np.zeros(len(feet), dtype=np.bool_)
    reset = none if resets is None else np.asarray(resets, dtype=np.bool_)
    skip = none if skipped is None else np.asarray(skipped, dtype=np.bool_)
    for i in range(len(feet)):
        if not skip[i]:
            if reset[i]:
                tmap.reset_window()
            tmap.push(feet.at(i))
            if mask[i]:
                tmap.fuse(proba[i])
        if after is not None:
            after(i, tmap)
    return tmap


def map_cell_accuracy(
    layers: MapLayers, feet: Footprints, true_labels: Sequence[str] | NDArray[np.str_]
) -> float | None:
    """Share of the visited cells whose fused class equals the majority true label of the samples that stood
    in the cell (each stance foot of a labelled sample is one vote for its label); None when no visited cell
    holds a labelled sample. Ties go to the class listed first."""
    labels = np.asarray(true_labels, dtype=np.str_)
    index = {c: k for k, c in enumerate(layers.classes)}
    n_cls = len(layers.classes) + 1  # last column: a true label the model does not know
    rows, cols = layers.shape
    votes = np.zeros((rows * cols, n_cls), dtype=np.int64)
    keep = labels != UNLABELLED
    sample = np.repeat(np.arange(len(feet)), feet.stance.sum(axis=1))
    pts = feet.points[feet.stance]
    if layers.origin is not None and pts.size:
        col = np.floor((pts[:, 0] - layers.origin[0]) / layers.resolution).astype(np.intp)
        row = np.floor((pts[:, 1] - layers.origin[1]) / layers.resolution).astype(np.intp)
        ok = (col >= 0) & (col < cols) & (row >= 0) & (row < rows) & keep[sample]
        truth = np.array([index.get(str(lab), n_cls - 1) for lab in labels[sample[ok]].tolist()], dtype=np.intp)
        np.add.at(votes, (row[ok] * cols + col[ok], truth), 1)
    scored = layers.visited.reshape(-1) & (votes.sum(axis=1) > 0)
    if not scored.any():
        return None
    majority = votes[scored].argmax(axis=1)
    return float(np.mean(majority == layers.class_layer.reshape(-1)[scored]))
