"""Validation splits that do not leak: contiguous time blocks per recording (default) or the paper's random windows."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from proprioterrain.errors import InputError
from proprioterrain.features import FeatureSpec, Windows, window_features
from proprioterrain.signals import UNLABELLED, Recording

__all__ = ["DROPPED", "FIT", "SPLITS", "VALIDATION", "TimeBlocks", "random_sides", "split_windows", "time_blocks"]

SPLITS = ("grouped", "random")

FIT, VALIDATION, DROPPED = 0, 1, -1


@dataclass(frozen=True)
class TimeBlocks:
    """A grouped validation split: contiguous time blocks of each recording, whole blocks on one side.

    ``block[r][i]`` is the block of sample ``i`` of recording ``r`` (-1 where unlabelled); blocks never span a
    terrain change; ``validation[b]`` says block ``b`` is validation, ``terrain[b]`` its label.
    """

    block: tuple[NDArray[np.intp], ...]
    terrain: NDArray[np.str_]
    validation: NDArray[np.bool_]
    seconds: float

    def sample_sides(self, recording: int) -> NDArray[np.int8]:
        b = self.block[recording]
        side = np.full(b.size, DROPPED, dtype=np.int8)
        side[b >= 0] = self.validation[b[b >= 0]].astype(np.int8)
        return side

    def sides(self, windows: Windows, window: int) -> NDArray[np.int8]:
        """Per window: FIT or VALIDATION when all its samples are on that side, else DROPPED."""
        out = np.full(len(windows), DROPPED, dtype=np.int8)
        for r in np.unique(windows.groups).tolist():
            rows = np.flatnonzero(windows.groups == r)
            side = self.sample_sides(int(r))
            cum_val = np.concatenate(([0], np.cumsum(side == VALIDATION)))
            cum_fit = np.concatenate(([0], np.cumsum(side == FIT)))
            end = windows.end[rows] + 1
            start = end - window
            n_val = cum_val[end] - cum_val[start]
            n_fit = cum_fit[end] - cum_fit[start]
            out[rows[n_val == window]] = VALIDATION
            out[rows[n_fit == window]] = FIT
        return out


def time_blocks(
    recordings: Sequence[Recording], seconds: float, *, validation: float = 0.2, seed: int = 0
) -> TimeBlocks:
    """Cut every labelled stretch into blocks of ``seconds`` and draw whole blocks for validation.

    Stratified by terrain: each terrain's blocks are shuffled and drawn until about ``validation`` of its samples
    are validation, at least one block on each side (so every terrain needs two blocks or more).
    """
    if not seconds > 0:
        raise InputError(f"block length must be positive, got {seconds} s")
    if not 0.0 < validation < 1.0:
        raise InputError(f"validation fraction must be in (0, 1), got {validation}")
    blocks: list[NDArray[np.intp]] = []
    terrain: list[str] = []
    sizes: list[int] = []
    for rec in recordings:
        labels = rec.labels if rec.labels is not None else np.full(len(rec), UNLABELLED)
        size = max(1, round(seconds * rec.rate))
        ids = np.full(len(rec), -1, dtype=np.intp)
        change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
        for a, b in zip([0, *change.tolist()], [*change.tolist(), len(rec)], strict=True):
            if labels[a] == UNLABELLED:
                continue
            n_blocks = max(1, (b - a) // size)  # a short tail joins the last block
            first = len(terrain)
            ids[a:b] = first + np.minimum(np.arange(b - a) // size, n_blocks - 1)
            terrain += [str(labels[a])] * n_blocks
            sizes += np.bincount(ids[a:b] - first, minlength=n_blocks).tolist()
        blocks.append(ids)
    terr = np.array(terrain, dtype=np.str_)
    size_arr = np.array(sizes, dtype=np.int64)
    val = np.zeros(terr.size, dtype=bool)
    rng = np.random.default_rng(seed)
    for t in sorted(set(terrain)):
        idx = np.flatnonzero(terr == t)
        if idx.size < 2:
            raise InputError(
                f"terrain {t!r} fills {idx.size} time block of {seconds:g} s; a grouped validation split needs "
                "at least 2 per terrain (record longer, use a shorter block, or --split random)"
            )
        idx = rng.permutation(idx)
        target = validation * size_arr[idx].sum()
        taken = np.searchsorted(np.cumsum(size_arr[idx]), target) + 1
        val[idx[: min(max(1, int(taken)), idx.size - 1)]] = True
    return TimeBlocks(tuple(blocks), terr, val, float(seconds))


def random_sides(labels: NDArray[np.str_], validation: float, seed: int) -> NDArray[np.int8]:
    """The paper's split: a random, per-terrain stratified subset of the windows is validation (leaky)."""
    if not 0.0 < validation < 1.0:
        raise InputError(f"validation fraction must be in (0, 1), got {validation}")
    rng = np.random.default_rng(seed)
    out = np.full(labels.size, FIT, dtype=np.int8)
    for t in np.unique(labels).tolist():
        idx = rng.permutation(np.flatnonzero(labels == t))
        n = min(max(1, round(validation * idx.size)), idx.size - 1)
        out[idx[:n]] = VALIDATION
    return out


def split_windows(
    recordings: Sequence[Recording],
    spec: FeatureSpec,
    window: int,
    *,
    split: str = "grouped",
    blocks: TimeBlocks | None = None,
    validation: float = 0.2,
    seed: int = 0,
) -> tuple[Windows, NDArray[np.int8]]:
    """The training windows of N samples and each one's side (FIT, VALIDATION or DROPPED) under ``split``.

    Raises a one-line :class:`InputError` when either side lacks a terrain the other has.
    """
    win = window_features(recordings, spec, window).training()
    if split == "grouped":
        if blocks is None:
            raise ValueError("a grouped split needs its TimeBlocks")
        sides = blocks.sides(win, window)
    elif split == "random":
        sides = random_sides(win.labels, validation, seed)
    else:
        raise InputError(f"unknown split {split!r} (choose {' or '.join(SPLITS)})")
    terrains = np.unique(win.labels)
    if terrains.size < 2:
        raise InputError(f"window {window}: need training windows of at least two terrains, found {terrains.tolist()}")
    for side, name in ((FIT, "training"), (VALIDATION, "validation")):
        present = set(np.unique(win.labels[sides == side]).tolist())
        missing = [t for t in terrains.tolist() if t not in present]
        if missing:
            why = "its blocks are shorter than the window; use longer blocks" if split == "grouped" else "too few"
            raise InputError(f"window {window} samples: no {name} windows of terrain {missing[0]!r} ({why})")
    return win, sides
