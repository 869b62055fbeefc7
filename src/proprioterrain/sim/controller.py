"""A weight-free trot controller for the simulated Spot: gait clock, Raibert foot placement, analytic leg IK.

Not Spot's own controller (which is not public): a classical one, enough to walk the terrains at the speeds of
Spot's speed settings while following a commanded twist (forward, lateral, yaw rate). It runs at 100 Hz against
500 Hz physics (the servos hold the last set point in between).

- **Gait.** Trot: diagonal pairs (fl+hr, fr+hl) half a period apart, period 0.35 s, duty factor 0.6, swing
  height 12 cm, hip-to-foot height 0.42 m. (Duty 0.55, the prototype's, fell more often on rocks and grass.)
- **Cadence with speed** (the wide variety; the narrow one keeps the fixed trot above). A quadruped trots faster
  mostly by lengthening its stride, its stride frequency rising only slowly with speed, and its duty factor falls
  (Heglund & Taylor 1988, J. Exp. Biol. 138: within a gait, frequency rises little, stride length most). Here the
  period is 0.35 s × (1 m/s ÷ v)^0.3 and the duty 0.6 + 0.08 × (1 m/s − v), v the commanded speed (at least
  0.3 m/s): at 0.5 / 1.0 / 1.5 m/s, 2.32 / 2.86 / 3.22 strides/s, strides of 0.22 / 0.35 / 0.47 m, duty
  0.64 / 0.60 / 0.56. The 1 m/s trot is the one tuned above; the gait clock integrates the phase, so the cadence
  follows speed changes on the operator course without a jump.
- **Towards the flying trot.** Above 1.1 m/s the duty factor falls a further 0.3 per m/s: 0.44 at 1.5 m/s and
  0.40 at 1.6 m/s (Spot's top speed), so that at 1.5 m/s each diagonal pair's stance is shorter than half the period
  and the trunk flies briefly (6 % of the period, ~19 ms, twice per stride) between them: a flying trot. A trotting
  quadruped's duty factor keeps falling with speed until it drops below 0.5 (dogs: Maes et al. 2008, J. Exp. Biol.
  211, 138–149); the same weight on a shorter stance, landing after a flight, means higher peak foot forces, harder
  impacts and faster joint motion, which is how speed moves the windowed energy features away from those of the
  1 m/s training walk (the paper's explanation of its fast-speed loss). Up to 1.1 m/s (a 1 m/s command and the
  operator's wobble) the gait is the one above, unchanged. (The slope was 0.15 before, duty 0.50 at 1.5 m/s and no
  flight: on demo seeds 10–11, 0.3 lowered the 1.5 m/s accuracy by a further 12–16 points.) The cost: more falls
  on rough ground at 1.5 m/s (7 falls in the 16 grass and rock runs of 15 s of demo seeds 10–11, against 2 with
  0.15; none on concrete), cut and reported.
- **Stance.** Each stance foot sweeps backwards in the trunk frame at the velocity its hip should have over the
  ground (commanded twist + feedback below).
- **Attitude.** Targets live in the trunk frame, rotated by −0.3 × (roll, pitch): stiff legs then hold the trunk
  nearly parallel to the feet (what keeps pitch and roll stable: full levelling in a gravity frame left pitch
  neutrally stable in the prototype), while on rocks the legs on the high side still reach down (without it a
  tilted trunk stood on one foot and rolled over). Roll-rate damping through the targets excited a fast roll mode
  and was dropped.
- **Swing.** A cosine blend from lift-off to the Raibert touchdown point
  ``neutral + ½·v_hip·T_stance + k·(v_measured − v_commanded)``, re-aimed every tick, with a sine lift; in turns
  the footholds also move outward by (h/g)·(ω × v), the centripetal feed-forward of a linear inverted pendulum.
- **Feedback.** Integral action on the (low-passed) velocity error, forward and lateral (without it the robot
  makes 72–77 % of the command); heading held by a PI on the yaw error (the commanded yaw rate integrated).
- **Servo feed-forward.** Set points carry the IK joint velocity (``ctrl = q + kv/kp·q̇``), so the PD servos track
  a moving target instead of dragging behind it.
- **Tilt reflex** (wide variety). Beyond a dead band of 12° of roll or pitch (a normal trot over rubble stays
  within it: up to ~11°) the swing feet land 1 m per rad of the excess towards the side the trunk falls to (at
  most 12 cm: a capture step, what a legged robot does when pushed) and the stance legs level half the excess (the
  low side extends). Without it a trunk rolling off the top of a rock kept rolling at ~50°/s through several
  steps and tipped over. Inside the dead band the controller is exactly the one above.
- **Stance width** (wide variety). Each foot's neutral point sits 4 cm further out than under its hip
  (±0.205 m instead of ±0.165 m from the trunk's centre line): a support 24 % wider against rolling. On soft
  ground a diagonal sinks, the trunk rocks about it and, with feet under the hips, the rocking grew until the
  trunk tipped (long wet grass under a heavy payload, the acceptance's failing row). A wider base is the plain
  static remedy (the roll margin grows with the support's half-width); it is this controller's choice, not a
  measured Spot stance. Chosen on seeds 20–39, never the
  acceptance's 0–9: long wet grass at 0.5 m/s fell in 8 of 20 20 s runs with the feet under the hips, 2 of 20 with
  them 4 cm out (3 and 8 cm: 1 of 10 and 3 of 10 on seeds 20–29, against 5 of 10); the largest rocks at
  0.5 / 1.0 m/s 2 / 1 of 10 → 0 / 0, long wet grass at 1.0 m/s 3 → 1 of 10 (seeds 20–29).
- **Start.** Standing still for 0.5 s, then the command ramps in over 1 s (at the start and after a fall).

Per-leg arithmetic is plain Python on floats: for four legs, numpy's per-call overhead (µs) costs more than the
arithmetic itself, and this loop is most of the simulator's Python time.

Every run perturbs the gait (period ±4 %, duty ±0.02, swing height ±10 %, height ±1.5 %, Raibert gain ±15 %)
from its seed, so two runs never share a gait. Which legs get stiff or compliant servo gains is the run loop's
business (:mod:`proprioterrain.sim.run`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from proprioterrain.sim.model import LegGeometry

__all__ = ["WIDE_GAIT", "GaitParams", "TrotController", "leg_fk", "leg_ik"]

JOINT_LOW = (-0.785398, -0.898845, -2.7929)
JOINT_HIGH = (0.785398, 2.24363, -0.255648)
PHASE_OFFSET = (0.0, 0.5, 0.5, 0.0)  # fl fr hl hr
MIN_GAIT_SPEED = 0.3  # m/s: below it (standing up, ramping in) the cadence stays that of 0.3 m/s
FAST_SPEED = 1.1  # m/s: above it the duty factor falls faster (beyond the 1 m/s command plus the operator's wobble)
FAST_DUTY_SLOPE = 0.3  # per m/s, on top of duty_slope
DUTY_RANGE = (0.4, 0.7)  # the duty factor stays within this at any speed
REFLEX_STEP_LIMIT = 0.12  # m: the reflex's largest foothold shift (within the leg's reach)
WIDE_GAIT = {
    "cadence_exponent": 0.3,
    "duty_slope": 0.08,
    "fast_speed": FAST_SPEED,
    "fast_duty_slope": FAST_DUTY_SLOPE,
    "reflex_deadband": math.radians(12.0),
    "reflex_step": 1.0,
    "reflex_level": 0.5,
    "stance_widen": 0.04,
}


@dataclass(frozen=True)
class GaitParams:
    """Trot parameters; :meth:`perturbed` draws a run's own set."""

    period: float = 0.35
    duty: float = 0.6
    swing_height: float = 0.12
    height: float = 0.42
    raibert_gain: float = 0.15
    velocity_ki: float = 1.0
    velocity_tau: float = 0.2
    yaw_kp: float = 1.5
    yaw_ki: float = 0.5
    integral_limit: float = 0.6
    level_gain: float = 0.3
    #: the tilt reflex (0, 0: off, the narrow variety): beyond ``reflex_deadband`` rad of roll or pitch, swing feet
    #: land ``reflex_step`` m per rad of the excess towards the fall and stance legs level the excess ``reflex_level``
    reflex_deadband: float = 0.0
    reflex_step: float = 0.0
    reflex_level: float = 0.0
    #: the neutral feet this far (m) outside the hips' lines (0: under them, the narrow variety)
    stance_widen: float = 0.0
    #: cadence and stride with speed (0 and 0: the narrow variety's fixed trot): period ∝ (1 m/s ÷ v)^exponent
    #: and duty + slope·(1 m/s − v), v the commanded speed (≥ MIN_GAIT_SPEED)
    cadence_exponent: float = 0.0
    duty_slope: float = 0.0
    #: above ``fast_speed`` (m/s) the duty falls by ``fast_duty_slope`` per m/s more (towards the flying trot)
    fast_speed: float = 0.0
    fast_duty_slope: float = 0.0

    def at_speed(self, v: float) -> tuple[float, float]:
        """(period, duty) at commanded speed ``v`` (m/s)."""
        v = max(v, MIN_GAIT_SPEED)
        duty = self.duty + self.duty_slope * (1.0 - v)
        if self.fast_speed and v > self.fast_speed:
            duty -= self.fast_duty_slope * (v - self.fast_speed)
        return self.period * v**-self.cadence_exponent, min(max(duty, DUTY_RANGE[0]), DUTY_RANGE[1])

    def perturbed(self, rng: np.random.Generator) -> GaitParams:
        return replace(
            self,
            period=self.period * float(rng.uniform(0.96, 1.04)),
            duty=self.duty + float(rng.uniform(-0.02, 0.02)),
            swing_height=self.swing_height * float(rng.uniform(0.9, 1.1)),
            height=self.height * float(rng.uniform(0.985, 1.015)),
            raibert_gain=self.raibert_gain * float(rng.uniform(0.85, 1.15)),
        )


class _Leg:
    """The analytic inverse kinematics of one leg (constants precomputed)."""

    def __init__(self, geo: LegGeometry, k: int) -> None:
        self.d = float(geo.abduction[k])
        self.tx, self.tz = (float(v) for v in geo.thigh)
        self.l1 = math.hypot(self.tx, self.tz)
        self.l2 = float(geo.shank)
        self.beta = math.atan2(self.tx, -self.tz)
        self.reach_lo = (self.l2 - self.l1 + 1e-3) ** 2
        self.reach_hi = (self.l1 + self.l2 - 1e-3) ** 2

    def ik(self, px: float, py: float, pz: float) -> tuple[float, float, float]:
        """Joint angles putting the foot centre at (px, py, pz) relative to the hx joint (trunk frame).

        Abduction from the foot's distance to the hx axis, then a two-link planar solution with the thigh's x
        offset folded into its effective length; unreachable targets are clipped to the workspace.
        """
        d, l1, l2 = self.d, self.l1, self.l2
        c = -math.sqrt(max(py * py + pz * pz - d * d, 1e-6))
        q1 = math.atan2(pz, py) - math.atan2(c, d)
        reach = min(max(px * px + c * c, self.reach_lo), self.reach_hi)
        cos_k = min(max((reach - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0), 1.0)
        q3 = -math.acos(cos_k) - self.beta
        wx = self.tx - l2 * math.sin(q3)
        wz = self.tz - l2 * math.cos(q3)
        q2 = math.atan2(px, c) - math.atan2(wx, wz)
        q1 = (q1 + math.pi) % (2 * math.pi) - math.pi
        q2 = (q2 + math.pi) % (2 * math.pi) - math.pi
        return (
            min(max(q1, JOINT_LOW[0]), JOINT_HIGH[0]),
            min(max(q2, JOINT_LOW[1]), JOINT_HIGH[1]),
            min(max(q3, JOINT_LOW[2]), JOINT_HIGH[2]),
        )


def leg_ik(geo: LegGeometry, p: ArrayLike) -> NDArray[np.float64]:
    """Joint angles (4, 3) putting each foot centre at ``p`` (4, 3), given relative to its hx joint."""
    pts = np.asarray(p, dtype=float)
    return np.array([_Leg(geo, k).ik(*pts[k].tolist()) for k in range(4)])


def leg_fk(geo: LegGeometry, q: ArrayLike) -> NDArray[np.float64]:
    """Foot centres (4, 3) relative to each hx joint for joint angles ``q`` (4, 3): the inverse of :func:`leg_ik`."""
    qq = np.asarray(q, dtype=float)
    q1, q2, q3 = qq[:, 0], qq[:, 1], qq[:, 2]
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

    def __init__(self, geo: LegGeometry, params: GaitParams, dt: float, servo_lead: Sequence[float]) -> None:
        self.p = params
        self.dt = dt
        self.lead = [float(v) / dt for v in servo_lead]  # kv/kp per joint, per tick
        self.legs = [_Leg(geo, k) for k in range(4)]
        self.hip_xy = [(float(h[0]), float(h[1])) for h in geo.hip]
        self.neutral = [
            (0.0, float(geo.abduction[k]) + math.copysign(params.stance_widen, float(geo.abduction[k])), -params.height)
            for k in range(4)
        ]
        self.reflex_ticks = 0  # ticks with the tilt reflex active (over the whole run, falls included)
        self.q_neutral = [q for k in range(4) for q in self.legs[k].ik(*self.neutral[k])]
        self.reset(0.0, 0.0)

    @property
    def in_stance(self) -> list[bool]:
        return list(self._stance)

    def reset(self, t: float, yaw: float, stand: float = 0.5, ramp: float = 1.0) -> None:
        """Stand on the neutral feet for ``stand`` seconds from ``t``, then trot (the gait clock starts at
        ``t + stand``) with the command ramped in over ``ramp`` seconds; restarts the integrators. At the start
        and after a fall."""
        self.ramp = ramp
        self.target = [list(n) for n in self.neutral]
        self.liftoff = [list(n[:2]) for n in self.neutral]
        self._stance = [True] * 4
        self.vf = [0.0, 0.0]
        self.vi = [0.0, 0.0]
        self.yaw_ref = yaw
        self.yaw_integral = 0.0
        self.t0 = t + stand
        self.phase = 0.0
        self.q_prev: list[float] | None = None

    def step(
        self,
        t: float,
        cmd: Sequence[float],
        v_heading: Sequence[float],
        yaw: float,
        roll: float,
        pitch: float,
        heading_offset: float = 0.0,
    ) -> list[float]:
        """One tick. ``cmd`` = (vx, vy, wz) in the heading frame, ``v_heading`` the measured (vx, vy) in that frame,
        ``yaw``, ``roll``, ``pitch`` the estimated attitude, ``heading_offset`` a perturbation of the heading to
        hold; returns the 12 servo set points (``ctrl``)."""
        p, dt = self.p, self.dt
        if t < self.t0:  # standing: neutral feet, levelled
            return self._servo(self._ik_levelled(self.neutral, roll, pitch))
        cx, cy, cw = cmd
        if t - self.t0 < self.ramp:
            f = (t - self.t0) / self.ramp
            cx, cy, cw = cx * f, cy * f, cw * f
        vf, vi = self.vf, self.vi
        a = dt / p.velocity_tau
        lim = p.integral_limit
        for i in (0, 1):
            vf[i] += (v_heading[i] - vf[i]) * a
            vi[i] = min(max(vi[i] + p.velocity_ki * ((cx, cy)[i] - vf[i]) * dt, -lim), lim)
        self.yaw_ref += cw * dt
        yaw_err = (self.yaw_ref + heading_offset - yaw + math.pi) % (2 * math.pi) - math.pi
        self.yaw_integral = min(max(self.yaw_integral + yaw_err * dt, -0.5), 0.5)
        wz = cw + p.yaw_kp * yaw_err + p.yaw_ki * self.yaw_integral
        vx, vy = cx + vi[0], cy + vi[1]
        fb_x, fb_y = p.raibert_gain * (vf[0] - cx), p.raibert_gain * (vf[1] - cy)
        # centripetal feed-forward: footholds outward by (h/g)·a, a = ω × v, so the feet push the trunk round
        fb_x += p.height / 9.81 * wz * vf[1]
        fb_y -= p.height / 9.81 * wz * vf[0]
        if p.cadence_exponent == 0.0 and p.duty_slope == 0.0:
            period, duty = p.period, p.duty
            base = (t - self.t0) / period
        else:
            period, duty = p.at_speed(math.hypot(cx, cy))
            self.phase += dt / period
            base = self.phase
        t_stance = duty * period
        h, lift = p.height, p.swing_height
        ex_roll, ex_pitch = self._tilt_excess(roll), self._tilt_excess(pitch)
        if ex_roll or ex_pitch:  # the tilt reflex: step towards the fall (roll > 0 falls to −y, pitch > 0 to +x)
            self.reflex_ticks += 1
            lim = REFLEX_STEP_LIMIT
            fb_x += min(max(p.reflex_step * ex_pitch, -lim), lim)
            fb_y -= min(max(p.reflex_step * ex_roll, -lim), lim)
        for k in range(4):
            hx, hy = self.hip_xy[k]
            vhx, vhy = vx - wz * hy, vy + wz * hx  # the hip's velocity over the ground
            phase = (base + PHASE_OFFSET[k]) % 1.0
            tgt = self.target[k]
            if phase < duty:
                tgt[0] -= vhx * dt
                tgt[1] -= vhy * dt
                tgt[2] = -h
                self._stance[k] = True
            else:
                lo = self.liftoff[k]
                if self._stance[k]:
                    lo[0], lo[1] = tgt[0], tgt[1]
                    self._stance[k] = False
                s = (phase - duty) / (1.0 - duty)
                nx, ny, _ = self.neutral[k]
                aim_x = nx + 0.5 * t_stance * vhx + fb_x
                aim_y = ny + 0.5 * t_stance * vhy + fb_y
                blend = 0.5 - 0.5 * math.cos(math.pi * s)
                tgt[0] = lo[0] + (aim_x - lo[0]) * blend
                tgt[1] = lo[1] + (aim_y - lo[1]) * blend
                tgt[2] = -h + lift * math.sin(math.pi * s)
        if ex_roll or ex_pitch:
            roll += p.reflex_level / p.level_gain * ex_roll
            pitch += p.reflex_level / p.level_gain * ex_pitch
        return self._servo(self._ik_levelled(self.target, roll, pitch))

    def _tilt_excess(self, angle: float) -> float:
        """How far ``angle`` (rad) is beyond the reflex's dead band, signed; 0 inside it or with the reflex off."""
        dead = self.p.reflex_deadband
        if not dead or abs(angle) <= dead:
            return 0.0
        return angle - math.copysign(dead, angle)

    def _ik_levelled(self, targets: Sequence[Sequence[float]], roll: float, pitch: float) -> list[float]:
        """Joint angles for the foot targets rotated by −level_gain × (roll, pitch): partial levelling, so that
        on uneven ground the legs on the high side still reach down (full levelling leaves pitch neutral)."""
        g = self.p.level_gain
        cr, sr = math.cos(-g * roll), math.sin(-g * roll)
        cp, sp = math.cos(-g * pitch), math.sin(-g * pitch)
        q: list[float] = []
        for k in range(4):
            x, y, z = targets[k]
            y, z = y * cr - z * sr, y * sr + z * cr
            x, z = x * cp + z * sp, z * cp - x * sp
            q.extend(self.legs[k].ik(x, y, z))
        return q

    def _servo(self, q: list[float]) -> list[float]:
        prev = self.q_prev
        self.q_prev = q
        if prev is None:
            return list(q)
        return [qi + lead * (qi - pi) for qi, pi, lead in zip(q, prev, self.lead, strict=True)]
