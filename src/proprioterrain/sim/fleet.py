"""A simulated fleet: many distinct recording hours derived from a few simulated runs (SIMULATED data).

Simulating hundreds of hours is too slow, and repeating a run would make its windows duplicates. Each derived
recording therefore tiles the base runs end to end, every tile shifted in time and with fresh sensor noise drawn
at the simulator's (Spot's) per-sample specifications (:class:`~proprioterrain.sim.sensors.NoiseLevels`), from
its own seed: every window is new, the terrains' signatures are the simulated ones.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from proprioterrain.features import FeatureSpec, Windows
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.sim.sensors import NoiseLevels

__all__ = ["FleetPart", "derive", "fleet_columns", "fleet_recording", "fleet_windows", "sensor_sigmas"]


def sensor_sigmas(names: Sequence[str], noise: NoiseLevels | None = None) -> NDArray[np.float64]:
    """Per-column σ of fresh per-sample noise: the simulator's sensor noise for each driver signal; 0 for
    discrete, integrated and drifting signals (contact, slip distance, odometry pose) and commands."""
    n = noise or NoiseLevels()
    out = np.zeros(len(names))
    for i, name in enumerate(names):
        if name.startswith("joint."):
            out[i] = {"position": n.joint_pos, "velocity": n.joint_vel, "load": n.joint_load}.get(
                name.rsplit(".", 1)[-1], 0.0
            )
        elif name.startswith("foot."):
            field = name.split(".")[2]
            out[i] = {
                "position_rt_body": n.foot_pos,
                "slip_velocity": n.slip_vel,
                "contact_normal": n.normal,
                "ground_mu_est": n.mu,
                "penetration_mean": n.penetration,
                "penetration_std": n.penetration,
            }.get(field, 0.0)
        elif name.startswith(("body.vel_odom.", "body.vel_body.")):
            out[i] = n.twist_ang if ".angular." in name else n.twist_lin
    return out


def derive(rec: Recording, *, shift: float, seed: int, noise: NoiseLevels | None = None) -> Recording:
    """``rec`` shifted by ``shift`` seconds with fresh sensor noise from ``seed`` (labels and metadata kept)."""
    rng = np.random.default_rng(seed)
    sigma = sensor_sigmas(rec.names, noise)
    values = rec.values + rng.standard_normal(rec.values.shape) * sigma
    return Recording(rec.time + shift, values, rec.names, rec.labels, rec.meta)


def fleet_recording(bases: Sequence[Recording], seconds: float, seed: int, *, source: str = "") -> Recording:
    """About ``seconds`` of recording: the base runs tiled in turn, each tile :func:`derive`-d from its own seed
    (drawn from ``seed``) and placed one sample period after the previous one, so the tiles join without a gap."""
    if not bases:
        raise ValueError("no base runs to derive a fleet from")
    rng = np.random.default_rng(seed)
    period = 1.0 / bases[0].rate
    tiles: list[Recording] = []
    t, k = 0.0, 0
    while t < seconds:
        base = bases[k % len(bases)]
        tile = derive(base, shift=t - base.time[0], seed=int(rng.integers(2**63)))
        tiles.append(tile)
        t = float(tile.time[-1]) + period
        k += 1
    labels = None
    if all(b.labels is not None for b in bases):
        labels = np.concatenate([tile.labels for tile in tiles if tile.labels is not None])
    meta = RecordingMeta(source=source or f"fleet-{seed}", rate_hz=1.0 / period, speed=bases[0].meta.speed)
    return Recording(
        np.concatenate([tile.time for tile in tiles]),
        np.concatenate([tile.values for tile in tiles]),
        bases[0].names,
        labels,
        meta,
    )


@dataclass(frozen=True)
class FleetPart:
    """One derived recording of a fleet, as a task: ``hours`` of the recordings in ``bases`` (a folder of
    ``<name>.parquet``, read once per process), tiled from ``seed``; features of ``families`` at window N."""

    bases: str
    names: tuple[str, ...]
    hours: float
    seed: int
    families: str
    window: int


@functools.lru_cache(maxsize=2)
def read_bases(folder: str, names: tuple[str, ...]) -> tuple[Recording, ...]:
    """The base runs of a fleet, read once per process."""
    from proprioterrain.io import read_recording

    return tuple(read_recording(Path(folder) / f"{n}.parquet") for n in names)


def fleet_windows(part: FleetPart) -> Windows:
    """The part's training windows, derived where this runs (the ``load`` of ``train_partitioned``)."""
    from proprioterrain.model import candidate_spec

    return _part_features(part, candidate_spec(read_bases(part.bases, part.names), part.families))


def fleet_columns(part: FleetPart, features: tuple[str, ...]) -> Windows:
    """The part's training windows at only ``features`` (the ``load_columns`` of ``train_partitioned``): the
    same derived recording, only those columns computed."""
    return _part_features(part, FeatureSpec.from_names(features))


def _part_features(part: FleetPart, spec: FeatureSpec) -> Windows:
    from proprioterrain.features import window_features

    bases = read_bases(part.bases, part.names)
    rec = fleet_recording(bases, part.hours * 3600.0, part.seed, source=f"fleet-{part.seed}")
    return window_features(rec, spec, part.window).training()
