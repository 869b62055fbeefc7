"""A weight-free trot controller for the simulated Spot: gait clock, Raibert foot placement, analytic leg IK.

Not Spot's own controller (which is not public): a classical one, enough to walk the terrains at the speeds of
Spot's speed settings while following a commanded twist (forward, lateral, yaw rate). All four legs are computed
at once with numpy; it runs at 100 Hz against 500 Hz physics (the servos hold the last set point in between).

- **Gait.** Trot: diagonal pairs (fl+hr, fr+hl) half a period apart, period 0.35 s, duty factor 0.55, swing
  height 12 cm, hip-to-foot height 0.42 m.
- **Stance.** Each stance foot sweeps backwards in the trunk frame at the velocity its hip should have over the
  ground (commanded twist + feedback below).
- **Swing.** A cosine blend from lift-off to the Raibert touchdown point
  ``neutral + ½·v_hip·T_stance + k·(v_measured − v_commanded)``, re-aimed every tick, with a sine lift.
- **Feedback.** Integral action on the (low-passed) velocity error, forward and lateral (without it the robot
  makes 72–77 % of the command); heading held by a PI on the yaw error (the commanded yaw rate integrated);
  roll- and pitch-rate damping by rotating all foot targets with the gyro rate. Levelling the targets in a
  gravity frame was tried in the prototype and left pitch neutrally stable.
- **Servo feed-forward.** Set points carry the IK joint velocity (``ctrl = q + kv/kp·q̇``), so the PD servos track
  a moving target instead of dragging behind it.

Every run perturbs the gait (period ±4 %, duty ±0.02, swing height ±10 %, height ±1.5 %, Raibert gain ±15 %)
from its seed, so two runs never share a gait.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from proprioterrain.sim.model import LegGeometry

__all__ = ["GaitParams", "TrotController", "leg_fk", "leg_ik"]

JOINT_LOW = np.array([-0.785398, -0.898845, -2.7929])
JOINT_HIGH = np.array([0.785398, 2.24363, -0.255648])
PHASE_OFFSET = np.array([0.0, 0.5, 0.5, 0.0])  # fl fr hl hr


@dataclass(frozen=True)
class GaitParams:
    """Trot parameters; :meth:`perturbed` draws a run's own set."""

    period: float = 0.35
    duty: float = 0.55
    swing_height: float = 0.12
    height: float = 0.42
    raibert_gain: float = 0.15
    velocity_ki: float = 1.0
    velocity_tau: float = 0.2
    yaw_kp: float = 1.5
    yaw_ki: float = 0.5
    rate_damping: float = 0.0
    rate_tau: float = 0.05
    posture_gain: float = 0.0
    integral_limit: float = 0.6

    def perturbed(self, rng: np.random.Generator) -> GaitParams:
        return replace(
            self,
            period=self.period * float(rng.uniform(0.96, 1.04)),
            duty=self.duty + float(rng.uniform(-0.02, 0.02)),
            swing_height=self.swing_height * float(rng.uniform(0.9, 1.1)),
            height=self.height * float(rng.uniform(0.985, 1.015)),
            raibert_gain=self.raibert_gain * float(rng.uniform(0.85, 1.15)),
        )


def leg_ik(geo: LegGeometry, p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Joint angles (4, 3) putting each foot centre at ``p`` (4, 3), given relative to its hx joint (trunk frame).

    Closed form: abduction from the foot's distance to the hx axis, then a two-link planar solution with the
    thigh's x offset folded into its effective length. Unreachable targets are clipped to the workspace.
    """
    px, py, pz = p[:, 0], p[:, 1], p[:, 2]
    d = geo.abduction
    tx, tz = geo.thigh
    l1 = math.hypot(tx, tz)
    l2 = geo.shank
    beta = math.atan2(tx, -tz)
    c = -np.sqrt(np.maximum(py * py + pz * pz - d * d, 1e-6))
    q1 = np.arctan2(pz, py) - np.arctan2(c, d)
    reach = np.clip(px * px + c * c, (l2 - l1 + 1e-3) ** 2, (l1 + l2 - 1e-3) ** 2)
    cos_k = np.clip((reach - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0, 1.0)
    q3 = -np.arccos(cos_k) - beta
    wx = tx - l2 * np.sin(q3)
    wz = tz - l2 * np.cos(q3)
    q2 = np.arctan2(px, c) - np.arctan2(wx, wz)
    q1 = (q1 + np.pi) % (2 * np.pi) - np.pi
    q2 = (q2 + np.pi) % (2 * np.pi) - np.pi
    return np.clip(np.stack([q1, q2, q3], axis=1), JOINT_LOW, JOINT_HIGH)


def leg_fk(geo: LegGeometry, q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Foot centres (4, 3) relative to each hx joint for joint angles ``q`` (4, 3): the inverse of :func:`leg_ik`."""
    q1, q2, q3 = q[:, 0], q[:, 1], q[:, 2]
    tx, tz = geo.thigh
    l2 = geo.shank
    wx = tx - l2 * np.sin(q3)
    wz = tz - l2 * np.cos(q3)
    a = wx * np.cos(q2) + wz * np.sin(q2)
    c = wz * np.cos(q2) - wx * np.sin(q2)
    d = geo.abduction
    return np.stack([a, d * np.cos(q1) - c * np.sin(q1), d * np.sin(q1) + c * np.cos(q1)], axis=1)


class TrotController:
    """Commanded twist + estimated state → joint set points, at a fixed tick ``dt``."""

    def __init__(self, geo: LegGeometry, params: GaitParams, dt: float, servo_lead: NDArray[np.float64]) -> None:
        self.geo = geo
        self.p = params
        self.dt = dt
        self.lead = servo_lead  # kv/kp per joint (12,)
        self.neutral = np.column_stack([np.zeros(4), geo.abduction, np.full(4, -params.height)])
        self.hip_xy = geo.hip[:, :2]
        self.reset(0.0, 0.0)

    def reset(self, t: float, yaw: float, stand: float = 0.5) -> None:
        """Stand on the neutral feet for ``stand`` seconds from ``t``, then trot (the gait clock starts at
        ``t + stand``); restarts the integrators. At the start and after a fall."""
        self.target = self.neutral.copy()
        self.liftoff = self.neutral.copy()
        self.in_stance = np.ones(4, dtype=bool)
        self.v_filtered = np.zeros(2)
        self.v_integral = np.zeros(2)
        self.rate_filtered = np.zeros(2)
        self.yaw_ref = yaw
        self.yaw_integral = 0.0
        self.t0 = t + stand
        self.q_prev: NDArray[np.float64] | None = None

    def step(
        self,
        t: float,
        cmd: NDArray[np.float64],
        v_heading: NDArray[np.float64],
        yaw: float,
        tilt: tuple[float, float],
        gyro: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """One tick. ``cmd`` = (vx, vy, wz) in the heading frame, ``v_heading`` the measured (vx, vy), ``gyro`` the
        trunk angular rate; returns the 12 servo set points (``ctrl``)."""
        p, dt = self.p, self.dt
        if t < self.t0:
            return self._servo(leg_ik(self.geo, self.neutral).ravel())
        self.v_filtered += (v_heading - self.v_filtered) * (dt / p.velocity_tau)
        self.rate_filtered += (gyro[:2] - self.rate_filtered) * min(dt / p.rate_tau, 1.0)
        self.v_integral = np.clip(
            self.v_integral + p.velocity_ki * (cmd[:2] - self.v_filtered) * dt, -p.integral_limit, p.integral_limit
        )
        self.yaw_ref += cmd[2] * dt
        yaw_err = (self.yaw_ref - yaw + math.pi) % (2 * math.pi) - math.pi
        self.yaw_integral = min(max(self.yaw_integral + yaw_err * dt, -0.5), 0.5)
        wz = cmd[2] + p.yaw_kp * yaw_err + p.yaw_ki * self.yaw_integral
        v = cmd[:2] + self.v_integral
        # hip velocity over the ground, per leg (4, 2)
        v_hip = np.column_stack([v[0] - wz * self.hip_xy[:, 1], v[1] + wz * self.hip_xy[:, 0]])

        phase = ((t - self.t0) / p.period + PHASE_OFFSET) % 1.0
        stance = phase < p.duty
        lifted = self.in_stance & ~stance
        self.liftoff[lifted] = self.target[lifted]
        self.in_stance = stance

        t_stance = p.duty * p.period
        target = self.target
        target[stance, :2] -= v_hip[stance] * dt
        target[stance, 2] = -p.height
        swing = ~stance
        if swing.any():
            s = (phase[swing] - p.duty) / (1.0 - p.duty)
            aim = (
                self.neutral[swing, :2]
                + 0.5 * t_stance * v_hip[swing]
                + p.raibert_gain * (self.v_filtered - cmd[:2])
            )
            blend = (0.5 - 0.5 * np.cos(np.pi * s))[:, None]
            start = self.liftoff[swing, :2]
            target[swing, :2] = start + (aim - start) * blend
            target[swing, 2] = -p.height + p.swing_height * np.sin(np.pi * s)

        # rate damping: rotate the targets with the trunk's roll and pitch rates
        ax = p.posture_gain * tilt[0] + p.rate_damping * self.rate_filtered[0]
        ay = p.posture_gain * tilt[1] + p.rate_damping * self.rate_filtered[1]
        y, z = target[:, 1], target[:, 2]
        y1, z1 = y - ax * z, z + ax * y
        x = target[:, 0]
        x2, z2 = x + ay * z1, z1 - ay * x
        feet = np.column_stack([x2, y1, z2])
        return self._servo(leg_ik(self.geo, feet).ravel())

    def _servo(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        qd = np.zeros(12) if self.q_prev is None else (q - self.q_prev) / self.dt
        self.q_prev = q
        return q + self.lead * qd
