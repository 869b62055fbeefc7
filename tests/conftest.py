"""Shared test fixtures: small synthetic labelled recordings and the path to the shared data sets."""

from __future__ import annotations

import os

# scikit-learn's estimator checks include a NumPy array-API input check that runs only in SciPy's array-API
# mode; set before anything imports SciPy so that check runs instead of skipping.
os.environ.setdefault("SCIPY_ARRAY_API", "1")

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from proprioterrain.signals import Recording, RecordingMeta

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
IN_CI = os.environ.get("CI", "").lower() == "true"

#: per-terrain (noise scale, penetration offset) of the synthetic signals
TERRAIN_STYLE = {"concrete": (0.2, 0.001), "grass": (0.5, 0.018), "rocks": (1.0, 0.004)}


def shared_data(name: str) -> Path:
    """The shared data set ``name``; skips when absent, except in CI where its absence is a failure."""
    path = SHARED_DATA / name
    if not path.is_dir():
        if IN_CI:
            pytest.fail(f"CI=true but the shared data set {path} is missing")
        pytest.skip(f"shared data set {path} is absent (only the developers' and CI machines have it)")
    return path


def synthetic_recording(
    terrains: Sequence[str] = ("concrete",),
    *,
    seconds_each: float = 20.0,
    rate: float = 16.7,
    n_noise: int = 4,
    seed: int = 0,
) -> Recording:
    """Terrain segments in sequence; signals whose variance and level depend on the terrain, plus noise columns."""
    rng = np.random.default_rng(seed)
    n_each = round(seconds_each * rate)
    parts: list[dict[str, np.ndarray]] = []
    labels: list[str] = []
    for terrain in terrains:
        scale, pen = TERRAIN_STYLE[terrain]
        phase = np.arange(n_each) * 2 * np.pi * 2.9 / rate
        cols = {
            "joint.fl_kn.load": 20 + scale * 5 * np.sin(phase) + rng.normal(0, scale, n_each),
            "joint.fl_kn.velocity": rng.normal(0, scale * 2, n_each),
            "body.vel_odom.linear.z": rng.normal(0, 0.05 * scale, n_each),
            "foot.fl.penetration_mean": pen + rng.normal(0, 0.002, n_each),
            "foot.fl.penetration_std": pen / 3 + rng.normal(0, 0.001, n_each),
            "cmd.linear.x": np.ones(n_each),
        }
        for i in range(n_noise):
            cols[f"noise.{i}"] = rng.normal(0, 1, n_each)
        parts.append(cols)
        labels += [terrain] * n_each
    names = list(parts[0])
    n = n_each * len(terrains)
    time = np.arange(n) / rate + 100.0
    signals = {k: np.concatenate([p[k] for p in parts]) for k in names}
    meta = RecordingMeta(source=f"synthetic-{seed}", rate_hz=rate, speed=1.0)
    return Recording.from_arrays(time, signals, labels=np.array(labels), meta=meta)


@pytest.fixture
def training_set() -> list[Recording]:
    return [synthetic_recording([t], seed=s) for s, t in enumerate(TERRAIN_STYLE)]


def with_gait(rec: Recording, *, seed: int, period: tuple[int, int] = (5, 9), speed: float = 1.0) -> Recording:
    """``rec`` plus a trot's contact signal for every foot (1 made, 2 lost; each cycle 5–9 samples, the front
    left foot down for the first half) and the body velocity in the trunk and odometry frames."""
    rng = np.random.default_rng(seed)
    n = len(rec)
    contact = np.empty(n)
    i = 0
    while i < n:
        length = int(rng.integers(period[0], period[1] + 1))
        contact[i : i + length] = 2.0
        contact[i : i + length // 2 + 1] = 1.0
        i += length
    cols = {name: rec.values[:, j] for j, name in enumerate(rec.names)}
    for leg, shift in (("fl", 0), ("fr", 3), ("hl", 3), ("hr", 0)):
        cols[f"foot.{leg}.contact"] = np.roll(contact, shift)
    vx = speed + rng.normal(0, 0.02, n)
    vy = rng.normal(0, 0.02, n)
    for frame in ("body", "odom"):
        cols[f"body.vel_{frame}.linear.x"], cols[f"body.vel_{frame}.linear.y"] = vx, vy
    return Recording.from_arrays(rec.time, cols, labels=rec.labels, meta=rec.meta)
