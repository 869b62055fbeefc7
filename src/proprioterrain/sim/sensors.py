"""What the ROS 1 ``spot_ros`` driver would publish about the simulated robot, sample by sample.

Columns, named per the 144-signal scheme of the Spot interface notes, only those the ROS 1 driver (2022+)
publishes: ``joint.<j>.{position,velocity,load}`` (no acceleration), the 16 ``foot.<leg>.*`` signals with the
terrain block, ``body.odom.{position,orientation}.*``, ``body.vel_odom.*`` and ``body.vel_body.*`` (the odom
twist rotated into the trunk frame, as ``/spot/odometry_corrected``); plus the operator's command
``cmd.linear.x``, ``cmd.linear.y``, ``cmd.angular.z`` (run descriptors, never features). No IMU columns: the
driver publishes none.

**Instantaneous, not averaged.** The driver copies the robot state at its acquisition time every 60 ms, so
each sample is a snapshot: joint and body signals are the physics state at the sample's 2 ms physics step (the
16.7 Hz samples of the ~2.9 Hz gait alias its impacts, as on the robot). The foot-state block is the state of a
100 Hz foot estimator at its last tick before acquisition, which itself integrates or filters. ``load`` is the
servo's torque (the PD actuator's force, within the torque limits), as the SDK's ``load`` is the motor's.


- ``contact``: 1 (made) when the foot's normal force exceeds 20 N, 2 (lost) below 8 N (hysteresis);
- ``slip_velocity``: tangential velocity of the foot *at the contact point* (not the rolling sphere's centre),
  odom frame; ``slip_distance``: its integral since touchdown;
- ``contact_normal``: force-weighted contact normal, odom frame;
- ``ground_mu_est``: starts at 0.8 and relaxes (τ 0.3 s, during contact) towards the friction of what the foot
  stands on, with a per-run gain error (σ 3 %);
- ``penetration_mean``/``_std``: depth of the foot's bottom below the *visual* ground estimate (see
  :mod:`proprioterrain.sim.terrain`: noisy, per-run and per-cell biased), mean and spread since touchdown, the
  spread combined with the visual estimate's own uncertainty;
- in swing the terrain block holds its last stance values except ``slip_velocity`` (0), as an estimator would.

**Noise** (on by default; ``noise=False`` gives the simulator's values): joint position σ 0.2 mrad, velocity
σ 0.02 rad/s, load σ 0.3 N·m plus a per-run, per-joint gain error σ 2 %; foot position σ 1 mm; slip velocity
σ 5 mm/s; contact normal σ 0.01; friction estimate σ 0.01; penetration σ 2 mm per sample; odometry: position
drifts as a random walk (σ 5 mm/√s) plus a per-run scale error (σ 1 % of distance), heading drifts (σ 2 mrad/√s),
twist σ 1 cm/s and 0.01 rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from proprioterrain.schema import FOOT_FIELDS, JOINT_STATE_FIELDS, LEGS, group_signals
from proprioterrain.sim.model import JOINTS

__all__ = ["COMMAND_NAMES", "SIGNAL_NAMES", "FootEstimator", "NoiseLevels", "Odometry"]

SIGNAL_NAMES: tuple[str, ...] = (
    *(f"joint.{j}.{q}" for j in JOINTS for q in JOINT_STATE_FIELDS),
    *(f"foot.{leg}.{f}" for leg in LEGS for f in FOOT_FIELDS),
    *group_signals("body.odom", "body.vel_odom", "body.vel_body"),
)
"""The driver signals, in column order (119)."""
COMMAND_NAMES = ("cmd.linear.x", "cmd.linear.y", "cmd.angular.z")

CONTACT_MADE, CONTACT_LOST = 1.0, 2.0
_F_ON, _F_OFF = 20.0, 8.0
_MU_PRIOR, _MU_TAU = 0.8, 0.3


@dataclass
class NoiseLevels:
    """Per-sample standard deviations (0 everywhere when noise is off)."""

    joint_pos: float = 2e-4
    joint_vel: float = 0.02
    joint_load: float = 0.3
    load_gain: float = 0.02
    foot_pos: float = 1e-3
    slip_vel: float = 5e-3
    normal: float = 0.01
    mu: float = 0.01
    mu_gain: float = 0.03
    penetration: float = 2e-3
    odom_walk: float = 5e-3
    odom_scale: float = 0.01
    yaw_walk: float = 2e-3
    twist_lin: float = 0.01
    twist_ang: float = 0.01

    @classmethod
    def off(cls) -> NoiseLevels:
        return cls(**{k: 0.0 for k in cls.__dataclass_fields__})


class FootEstimator:
    """Per-foot contact, slip, friction and penetration estimates, updated at the control tick (plain floats:
    four feet at 100 Hz are cheaper without numpy)."""

    def __init__(self, mu_gain: float) -> None:
        self.mu_gain = mu_gain
        self.reset()

    def reset(self) -> None:
        self.contact = [False] * 4
        self.slip_distance = [[0.0, 0.0, 0.0] for _ in range(4)]
        self.slip_velocity = [[0.0, 0.0, 0.0] for _ in range(4)]
        self.normal = [[0.0, 0.0, 1.0] for _ in range(4)]
        self.mu = [_MU_PRIOR] * 4
        self.pen = [[0.0, 0.0, 0.0, 0.0] for _ in range(4)]  # n, sum, sum of squares, visual-map sd

    def update(
        self,
        dt: float,
        k: int,
        force: float,
        normal: Sequence[float],
        v_point: Sequence[float],
        mu_true: float,
        penetration: float,
        map_sd: float,
    ) -> bool:
        """Foot ``k``: normal force, unit normal, contact-point velocity (world), friction of what it stands on,
        depth below the visual ground, that ground's uncertainty. Returns whether the foot is in contact."""
        was = self.contact[k]
        on = force > (_F_OFF if was else _F_ON)
        self.contact[k] = on
        if not on:
            self.slip_velocity[k] = [0.0, 0.0, 0.0]
            return False
        pen = self.pen[k]
        dist = self.slip_distance[k]
        if not was:
            dist[0] = dist[1] = dist[2] = 0.0
            pen[0] = pen[1] = pen[2] = 0.0
        nx, ny, nz = normal
        vx, vy, vz = v_point
        vn = vx * nx + vy * ny + vz * nz
        vt = [vx - vn * nx, vy - vn * ny, vz - vn * nz]
        self.slip_velocity[k] = vt
        dist[0] += vt[0] * dt
        dist[1] += vt[1] * dt
        dist[2] += vt[2] * dt
        self.normal[k] = [nx, ny, nz]
        self.mu[k] += (mu_true * self.mu_gain - self.mu[k]) * (dt / _MU_TAU)
        pen[0] += 1.0
        pen[1] += penetration
        pen[2] += penetration * penetration
        pen[3] = map_sd
        return True

    def block(self, foot_rt_body: NDArray[np.float64], rot_odom: NDArray[np.float64]) -> NDArray[np.float64]:
        """The (4, 16) foot-state block (no noise); world vectors are expressed in the odom frame."""
        pen = np.array(self.pen)
        n = np.maximum(pen[:, 0], 1.0)
        mean = pen[:, 1] / n
        sd = np.sqrt(np.maximum(pen[:, 2] / n - mean * mean, 0.0) + pen[:, 3] ** 2)
        contact = np.where(self.contact, CONTACT_MADE, CONTACT_LOST)
        return np.column_stack(
            [
                foot_rt_body,
                contact,
                self.mu,
                np.array(self.slip_distance) @ rot_odom.T,
                np.array(self.slip_velocity) @ rot_odom.T,
                np.array(self.normal) @ rot_odom.T,
                mean,
                sd,
            ]
        )


class Odometry:
    """Spot's kinematic odometry: the true pose seen through a slowly drifting odom frame."""

    def __init__(self, rng: np.random.Generator, noise: NoiseLevels) -> None:
        self.rng = rng
        self.noise = noise
        self.scale = 1.0 + float(rng.normal(0.0, noise.odom_scale))
        self.offset = np.zeros(3)
        self.yaw = 0.0
        self.last_pos: NDArray[np.float64] | None = None

    def reset_reference(self) -> None:
        self.last_pos = None

    def advance(self, dt: float, pos: NDArray[np.float64]) -> None:
        """Accumulate drift over ``dt`` as the trunk moved to ``pos`` (world)."""
        nz = self.noise
        if self.last_pos is not None:
            step = pos - self.last_pos
            self.offset += (self.scale - 1.0) * step + self.rng.normal(0.0, nz.odom_walk * math.sqrt(dt), 3) * [
                1,
                1,
                0.2,
            ]
            self.yaw += float(self.rng.normal(0.0, nz.yaw_walk * math.sqrt(dt)))
        self.last_pos = pos.copy()

    def rotation(self) -> NDArray[np.float64]:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
