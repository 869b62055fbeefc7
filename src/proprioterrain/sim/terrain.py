"""Terrains, course layouts and the terrain geometry that follows the robot.

The ground is a grid of 1 m × 1 m cells. A *layout* says which terrain each cell is (one terrain everywhere, strips
along the course, or a patchwork); a cell's geometry and contact parameters are drawn deterministically from the
run's seed and the cell's index, so a course is unbounded and identical wherever and whenever it is visited.

Only the 3 × 3 cells around the robot exist in the physics model at any time: a fixed *pool* of geoms (per slot one
height field, one base box and :data:`ROCKS_PER_CELL` spheres) is re-assigned as the robot walks. Cells leave the
pool at least 1 m behind the trunk centre, where no foot reaches. Cost per physics step is therefore independent of
course length (static geoms cost ~0.07 µs each per step; a 90 m rock corridor would be 4000 of them).

Two *varieties*. **narrow** (``SimOptions(variety="narrow")``, ``--variety narrow``) is the first simulator's three
point terrains, kept exactly for tests and comparisons. **wide** (the default) draws each terrain from a *family*:
every run draws one position f ∈ [0, 1] per terrain (0 the mild end, 1 the hard end; ``SimOptions.family`` pins
it), every cell moves it by N(0, 0.2) (clipped: a field is patchy, its cells span much of the family), and every
family parameter is interpolated linearly between its two ends at the cell's f, so stiffness, damping, canopy,
friction and stone size vary *together*, as they do in a real field. The families overlap on purpose: short dry
turf is nearly as hard as concrete, a fine gravel bed nearly as flat.

Narrow terrain parameters (friction = MuJoCo sliding coefficient; solref/solimp = MuJoCo contact softness):

========  ===========================  ========  =====================================  ===========================
terrain   geometry                     friction  contact                                per-run / per-cell variation
========  ===========================  ========  =====================================  ===========================
concrete  height field, 0.25 m grid,   0.90      rigid: solref 0.004 1,                 friction ±0.03 per run,
          roughness ±1.5 mm                      solimp 0.9 0.99 0.002 (~1 mm sinkage)  ±0.04 per cell; roughness
                                                                                        ×0.5–1.5 per run
grass     height field, 0.25 m grid,   0.60      soft: solref 0.01 2, solimp 0.7 0.95   friction ±0.03 / ±0.05;
          smooth noise ±1.5 cm                   0.02 (sinks ~15 mm); friction          stiffness ×0.8–1.25 per cell
                                                 directions rigid (solref 0.004 1)
rocks     rigid base + a rock field:   0.75      rigid (as concrete)                    friction ±0.03 per run,
          49 spheres per m² on a                                                        ±0.08 per rock; every rock
          jittered 1/7 m grid, radius                                                   drawn anew
          6–12 cm, caps 2–5 cm above
          the base
========  ===========================  ========  =====================================  ===========================

Wide families, mild end (f = 0) → hard end (f = 1), and where each range comes from:

- **grass**, short dry turf → long wet grass over soft soil. Contact solref time constant 4 → 9.5 ms, damping
  ratio 1.5 → 2.2, solimp dmin 0.9 → 0.7 and width 6 → 35 mm: stance sinkage ~4 mm → ~25 mm (measured with
  Spot's 0–14 kg payload). Mown turf on firm soil yields a few mm under a ~7 cm foot; wet grassland soil sinks
  centimetres under foot pressures of 100–200 kPa (Bekker-type pressure–sinkage measurements of soft soils).
  Beyond ~25 mm the elastic contact made this stiff-legged trot bounce and fall (time constant 15 ms fell at
  once), so the deepest grass stops there: the hard end is "soft", not the deepest mud. Friction 0.70 → 0.40
  (rubber on dry vs wet grass, the spread of sports-turf traction studies). Canopy 2 → 15 cm (lawn mowing
  heights of 2–5 cm to uncut grass), of which 20–50 % (per cell) lies above the visually estimated ground (a
  stereo camera sees into a sparse sward). Ground undulation under the sward ±0.6 → ±3 cm (a run's f only: heights
  must match across cell borders). Hidden stones 0.1 → 0.6 per m² (radius 3–6 cm, tops 0.5–2 cm above the soil,
  rigid, friction 0.7 ± 0.08): a rigid surprise under a soft foot, labelled grass.
- **rocks**, fine gravel → cobbles and rubble (Wentworth's scale: gravel 2–64 mm, cobbles 64–256 mm). Stones on
  the jittered 1/7 m grid, each grid place holding one with a per-cell probability 0.6–1.0 (density per cell);
  radius 1.2–2.5 cm → 7–12.5 cm, tops 0.6–1.2 cm → 2.5–5 cm above the base (the hard end is the narrow rock
  field, the largest stones this trot walks reliably). The pool holds at most 49 stones per m², far fewer than a
  real fine gravel's thousands, so the fine end's texture comes mostly from its bed: the base yields like a loose
  gravel bed (solref 9 → 4 ms, solimp width 15 → 2 mm: ~1 cm of sinkage, as a foot sinks into loose pea gravel,
  to rigid ground under rubble). Friction 0.55 → 0.75 (fine loose gravel rolls under a foot; angular rubble
  interlocks), ±0.08 per stone. Stones do not move (loose stones would need free bodies in
  the pool: not within the speed budget).
- **concrete**, broom-finished → smooth troweled, dry or wet. Friction 0.95 → 0.65 dry, × (1 − 0.3 × wetness) on
  the 35 % of runs that are wet (wetness 0.3–1): down to ~0.45 (pedestrian slip-resistance surveys: rubber on
  dry concrete 0.6–1.0 by finish, 20–40 % less wet). Slabs between joints every 3–6 m per run (contraction-joint
  spacing of 24–36 slab thicknesses, ACI 302/360), each slab up to ±3 mm off its neighbours (faulting; the joint
  groove itself, 1–2 cm wide, is narrower than a foot and not modelled, the step rises over one 0.25 m grid
  interval). Roughness as narrow.
- **the ground shape** under every terrain: a long plane wave, grade 0–3 % (gentle: accessibility rules cap a
  walkway's running slope at 5 %), wavelength 8–16 m, direction and phase per run. Height fields follow it
  exactly; a rock cell's base is the plane tangent to it at the cell centre (the kink at a cell border is
  < 3 mm), its stones sit on that plane.

Why these choices, beyond the prototype's values:

- **Grass is overdamped** (solref 0.01 2: the stiffness of the prototype's 0.02 1 with twice the damping): grass
  absorbs energy, and with critical damping the stiff-legged trot bounced off it (all four feet airborne at
  0.5 m/s) and fell about once a minute.
- **Friction on height fields is rigid.** MuJoCo applies a contact's softness to its friction directions too, so
  a soft grass contact let stance feet creep 2.7 cm per step and the robot fell within seconds. Height fields
  therefore touch the feet through explicit contact pairs, whose ``solreffriction`` keeps the tangential
  directions rigid while the normal direction stays soft. Rock-field geoms collide normally, with priority 2
  over the feet's 1 so that the terrain's parameters win.
- **The rock field is dense.** A sparse one (6 rocks/m², the prototype's) left ~90 % of stance contacts on the
  flat base, so "rocks" was mostly concrete. Here about 80 % of stance contacts on a rock cell touch a rock; each
  run measures and reports it (``meta.extra["rock_contact_fraction"]``, and the fraction of 9-sample windows
  that touched no rock, ``rock_windows_without_rock``). In the wide families it runs from ~20 % (fine gravel:
  small stones, the foot mostly on the bed) to ~70 % (the largest rocks, with gaps).

The *visual* ground (what Spot's cameras would estimate, the reference of the penetration signals) is modelled per
cell: on height fields it is the surface plus, on grass, part of the canopy (narrow: 0–1 cm; the camera sees into
the sward); on a rock field it is the cell's mean rock-envelope height above its base (a stereo map cannot resolve
10 cm stones) with the envelope's spread as its uncertainty. Each run adds a bias (σ 5 mm) and each cell another
(σ 3 mm). The map's uncertainty (``visual_sd``, part of ``penetration_std``) is fixed per terrain in the narrow
variety (2 mm concrete, 8 mm grass, the envelope's spread on rocks). In the wide one it follows the surface: a 2 mm
floor (stereo depth on textured matte ground at Spot's stepping range of ~1 m; the narrow concrete's value) on
every terrain, plus, on grass, 10 % of the canopy height (4 mm on short turf → 17 mm on long grass: the top of a
sward is a rough, wind-moved surface that stereo matches only loosely, the rougher the taller), and on rock fields
the envelope's spread combined with that floor (``hypot``). With one fixed value per terrain the best single
feature was this uncertainty itself (``penetration_std``, K = 1 of ``tune``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from proprioterrain.errors import InputError
from proprioterrain.schema import LEGS
from proprioterrain.sim.model import TERRAIN_BIT, import_mujoco

__all__ = [
    "CELL",
    "ROCKS",
    "ROCKS_PER_CELL",
    "TERRAINS",
    "VARIETIES",
    "Patchwork",
    "Strips",
    "TerrainLayout",
    "TerrainParams",
    "TerrainPool",
    "TerrainWorld",
    "Uniform",
]

TERRAINS = ("concrete", "grass", "rocks")
CONCRETE, GRASS, ROCKS = range(3)
CELL = 1.0
HF_N = 5  # height-field vertices per cell side (0.25 m grid)
HF_AMPLITUDE = 0.02  # height-field heights live in ±HF_AMPLITUDE
ROCK_GRID = 7
ROCKS_PER_CELL = ROCK_GRID * ROCK_GRID
WINDOW = 1  # cells each side of the robot's cell
N_SLOTS = (2 * WINDOW + 1) ** 2
_PARK = -50.0  # z of unused pool geoms (they are also collision-disabled)
_OFFSET = 1 << 31  # cell indices → non-negative seed words
RIGID_FRICTION = (0.004, 1.0)  # solref of the friction directions on height fields (see the module doc)
VARIETIES = ("wide", "narrow")
CELL_FAMILY_SD = 0.2  # per-cell spread of the family position around the run's: a field is patchy

# The wide families (module doc): (mild, hard) ends of each parameter, interpolated at the cell's family position.
HF_AMPLITUDE_WIDE = 0.06  # a cell's heights live in ±this around the cell's mean height
MAX_GRADE = 0.03  # steepest grade of the swell under every terrain
FRICTION = {"concrete": (0.95, 0.65), "grass": (0.70, 0.40), "rocks": (0.55, 0.75)}
WET_SHARE = 0.35  # share of runs on wet concrete
WET_FRICTION_LOSS = 0.3  # friction × (1 − this × wetness)
SLAB_STEP = 0.003  # concrete slabs sit up to ± this off their neighbours at the joints
GRASS_TIMECONST = (0.004, 0.0095)  # solref time constant (s)
GRASS_DAMPRATIO = (1.5, 2.2)
GRASS_DMIN = (0.9, 0.7)  # solimp dmin: the impedance at first touch
GRASS_WIDTH = (0.006, 0.035)  # solimp width (m): the depth over which the sward stiffens
GRASS_CANOPY = (0.02, 0.15)  # canopy height (m)
CANOPY_SEEN = (0.2, 0.5)  # share of the canopy above the visually estimated ground
GRASS_UNDULATION = (0.006, 0.03)  # amplitude of the ground under the sward (m)
HIDDEN_STONES = (0.1, 0.6)  # stones per m² hidden in the sward
GRAVEL_TIMECONST = (0.009, 0.004)  # rock-field base: a loose gravel bed yields ~1 cm, rubble lies on rigid ground
GRAVEL_WIDTH = (0.015, 0.002)
ROCK_RADIUS_LO = (0.012, 0.07)
ROCK_RADIUS_HI = (0.025, 0.125)
ROCK_CAP_LO = (0.006, 0.025)  # height of a stone's top above the base (m)
ROCK_CAP_HI = (0.012, 0.05)
ROCK_DENSITY = (0.6, 1.0)  # per cell, the share of the 49 grid places that hold a stone
# the visual ground's uncertainty (wide; module doc): stereo's floor everywhere, growing with a sward's canopy
MAP_SD_FLOOR = 0.002  # m: textured matte ground (broom-finished concrete) at Spot's stepping range
GRASS_MAP_SD = 0.1  # per m of canopy, on top of the floor: a sward's top is a rough, moving surface


@dataclass(frozen=True)
class TerrainParams:
    """Nominal contact and geometry parameters of one terrain (see the module table)."""

    friction: float
    solref: tuple[float, float]
    solimp: tuple[float, float, float]
    roughness: float  # height-field amplitude (m), 0 for the rock field's base
    visual_sd: float  # uncertainty of the visual ground estimate (m)


PARAMS: dict[str, TerrainParams] = {
    "concrete": TerrainParams(0.90, (0.004, 1.0), (0.9, 0.99, 0.002), 0.0015, 0.002),
    "grass": TerrainParams(0.60, (0.01, 2.0), (0.7, 0.95, 0.02), 0.015, 0.008),
    "rocks": TerrainParams(0.75, (0.004, 1.0), (0.9, 0.99, 0.002), 0.0, 0.0),
}


# ---------------------------------------------------------------------------------------------- layouts
class TerrainLayout(Protocol):
    """Which terrain (index into :data:`TERRAINS`) each cell is."""

    def cells(self, ix: NDArray[np.int64], iy: NDArray[np.int64]) -> NDArray[np.int64]: ...

    def describe(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class Uniform:
    """One terrain everywhere."""

    terrain: int

    def cells(self, ix: NDArray[np.int64], iy: NDArray[np.int64]) -> NDArray[np.int64]:
        return np.full(np.shape(ix), self.terrain, dtype=np.int64)

    def describe(self) -> dict[str, Any]:
        return {"kind": "uniform", "terrain": TERRAINS[self.terrain]}


@dataclass(frozen=True)
class Strips:
    """Terrains in strips across the x axis: ``terrains[k]`` from ``starts[k]`` (whole metres) to the next.

    ``ragged`` > 0 makes each border a zone of ``2 · ragged`` cells in which every cell takes the terrain before or
    after the border at random (seeded by ``seed`` and the cell), the later one the more likely the further along:
    a real border interleaves (turf grows into a path's edge, gravel spills onto a lawn)."""

    starts: tuple[int, ...]
    terrains: tuple[int, ...]
    ragged: int = 0
    seed: int = 0

    def cells(self, ix: NDArray[np.int64], iy: NDArray[np.int64]) -> NDArray[np.int64]:
        starts = np.asarray(self.starts)
        k = np.searchsorted(starts, ix, side="right") - 1
        if self.ragged:
            # distance past the nearest border (in cells, border cell = 0), within the zone: −ragged … ragged − 1
            nxt = np.clip(np.searchsorted(starts, ix + self.ragged, side="right") - 1, 0, None)
            past = np.asarray(ix) - starts[nxt]
            zone = (nxt > 0) & (past < self.ragged)
            p_after = (past + self.ragged + 0.5) / (2 * self.ragged)
            after = hash_uniform(self.seed, 41, ix, iy) < p_after
            k = np.where(zone, np.where(after, nxt, nxt - 1), k)
        return np.asarray(self.terrains)[np.clip(k, 0, None)]

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "strips",
            "strips": [
                {"from_x": None if k == 0 else s, "terrain": TERRAINS[t]}
                for k, (s, t) in enumerate(zip(self.starts, self.terrains, strict=True))
            ],
            **({"ragged_m": 2 * self.ragged * CELL} if self.ragged else {}),
        }


@dataclass(frozen=True)
class Patchwork:
    """Square patches of ``size`` cells in diagonal bands of the three terrains (a seed-chosen shift and order):
    neighbouring patches always differ, so any path crosses all three terrains within three patches."""

    seed: int
    size: int = 5

    def cells(self, ix: NDArray[np.int64], iy: NDArray[np.int64]) -> NDArray[np.int64]:
        rng = np.random.default_rng([self.seed, 404])
        order = rng.permutation(len(TERRAINS))
        shift = int(rng.integers(len(TERRAINS)))
        px, py = np.floor_divide(ix, self.size), np.floor_divide(iy, self.size)
        return np.asarray(order[(px - py + shift) % len(TERRAINS)], dtype=np.int64)

    def describe(self) -> dict[str, Any]:
        return {"kind": "patchwork", "patch_m": self.size * CELL, "seed": self.seed}


# ---------------------------------------------------------------------------------------------- noise
def hash_uniform(seed: int, salt: int, i: Any, j: Any) -> NDArray[np.float64]:
    """Uniform [0, 1) numbers that depend only on (seed, salt, i, j): lattice noise, identical on every platform."""
    a = np.asarray(i, dtype=np.int64).astype(np.uint64)
    b = np.asarray(j, dtype=np.int64).astype(np.uint64)
    x = np.uint64((seed * 0x9E3779B1 + salt * 0x85EBCA77) & 0xFFFFFFFFFFFFFFFF)
    with np.errstate(over="ignore"):
        z = a * np.uint64(0xBF58476D1CE4E5B9) ^ b * np.uint64(0x94D049BB133111EB) ^ x
        for _ in range(2):  # splitmix64 finaliser, twice
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            z = z ^ (z >> np.uint64(31))
    return np.asarray((z >> np.uint64(11)).astype(np.float64) / float(1 << 53))


# ---------------------------------------------------------------------------------------------- cells
@dataclass
class Cell:
    """The drawn content of one cell."""

    ix: int
    iy: int
    terrain: int
    friction: float
    solref: tuple[float, float]
    solimp: tuple[float, float, float]
    heights: NDArray[np.float64] | None = None  # (HF_N, HF_N) [row = y, col = x], height fields only
    rocks: NDArray[np.float64] | None = None  # (n, 4) x, y, z, r: the rock field, or stones hidden in grass
    rock_friction: NDArray[np.float64] | None = None
    visual_offset: float = 0.0  # canopy + cell bias (m)
    visual_level: float = 0.0  # rock field: visual ground height above the base (m)
    visual_sd: float = 0.0
    base: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rock field: base plane z = a + b·(x − cx) + c·(y − cy)
    family: float = 0.0  # the cell's position in its terrain family (0 mild … 1 hard); 0 for narrow terrains


@dataclass(frozen=True)
class Swell:
    """The wide variety's ground shape, under every terrain: a long plane wave of height
    ``amplitude·sin(2π·(x cos θ + y sin θ)/wavelength + phase)``; its steepest grade is 2π·amplitude/wavelength."""

    amplitude: float = 0.0
    wavelength: float = 12.0
    direction: float = 0.0
    phase: float = 0.0

    def height(self, x: Any, y: Any) -> Any:
        u = np.asarray(x) * math.cos(self.direction) + np.asarray(y) * math.sin(self.direction)
        return self.amplitude * np.sin(2.0 * math.pi * u / self.wavelength + self.phase)

    def gradient(self, x: float, y: float) -> tuple[float, float]:
        u = x * math.cos(self.direction) + y * math.sin(self.direction)
        k = 2.0 * math.pi / self.wavelength
        g = self.amplitude * k * math.cos(k * u + self.phase)
        return g * math.cos(self.direction), g * math.sin(self.direction)


@dataclass
class TerrainWorld:
    """Everything a seed fixes about the ground: layout, per-run parameter draws and the per-cell generator.

    ``variety`` ``"narrow"`` draws today's three point terrains; ``"wide"`` (default) the families of the module
    doc. ``family`` pins every terrain's per-run family position (0 mild … 1 hard) instead of drawing it.
    """

    layout: TerrainLayout
    seed: int
    variety: str = "wide"
    family: float | None = None
    friction_shift: NDArray[np.float64] = field(init=False)  # per terrain
    roughness_scale: float = field(init=False)
    visual_bias: float = field(init=False)
    position: NDArray[np.float64] = field(init=False)  # per terrain: the run's family position
    swell: Swell = field(init=False)
    wet: float = field(init=False)  # concrete: 0 dry … 1 wet
    joint_spacing: float = field(init=False)  # concrete: slab size (m)

    def __post_init__(self) -> None:
        if self.variety not in VARIETIES:
            raise InputError(f"unknown variety {self.variety!r} (use {', '.join(VARIETIES)})")
        rng = np.random.default_rng([self.seed, 101])
        self.friction_shift = rng.normal(0.0, 0.03, len(TERRAINS))
        self.roughness_scale = float(rng.uniform(0.5, 1.5))
        self.visual_bias = float(rng.normal(0.0, 0.005))
        self.position = np.zeros(len(TERRAINS))
        self.swell, self.wet, self.joint_spacing = Swell(), 0.0, 4.0
        if self.variety == "wide":
            wide = np.random.default_rng([self.seed, 105])
            drawn = wide.uniform(0.0, 1.0, len(TERRAINS))
            self.position = np.full(len(TERRAINS), self.family) if self.family is not None else drawn
            grade = float(wide.uniform(0.0, MAX_GRADE))
            wavelength = float(wide.uniform(8.0, 16.0))
            self.swell = Swell(
                grade * wavelength / (2.0 * math.pi), wavelength, float(wide.uniform(0, 2 * math.pi)),
                float(wide.uniform(0, 2 * math.pi)),
            )  # fmt: skip
            wet = float(wide.uniform(0.3, 1.0)) if wide.random() < WET_SHARE else 0.0
            self.wet = self.family if self.family is not None else wet  # pinned: 0 dry broom-finished … 1 wet smooth
            self.joint_spacing = float(wide.uniform(3.0, 6.0))

    def describe(self) -> dict[str, Any]:
        """The run's draws, for ``meta.extra``."""
        if self.variety == "narrow":
            return {"variety": "narrow"}
        return {
            "variety": "wide",
            "family_position": {t: round(float(v), 3) for t, v in zip(TERRAINS, self.position, strict=True)},
            "concrete_wetness": round(self.wet, 3),
            "concrete_joint_spacing_m": round(self.joint_spacing, 2),
            "swell": {"grade": round(2 * math.pi * self.swell.amplitude / self.swell.wavelength, 4),
                      "wavelength_m": round(self.swell.wavelength, 2)},
        }  # fmt: skip

    @property
    def amplitude(self) -> float:
        """Half the height range a cell's height field may span around its mean."""
        return HF_AMPLITUDE if self.variety == "narrow" else HF_AMPLITUDE_WIDE

    def terrain_at(self, x: Any, y: Any) -> NDArray[np.int64]:
        """Terrain index of the cells holding the points (x, y)."""
        ix = np.floor(np.asarray(x) / CELL).astype(np.int64)
        iy = np.floor(np.asarray(y) / CELL).astype(np.int64)
        return self.layout.cells(ix, iy)

    def _vertex_heights(self, terrain: int, vx: NDArray[np.int64], vy: NDArray[np.int64]) -> NDArray[np.float64]:
        """Heights at the 0.25 m lattice vertices (vx, vy): continuous across cells of the same terrain."""
        amp = PARAMS[TERRAINS[terrain]].roughness
        fine = 2.0 * hash_uniform(self.seed, 11 + terrain, vx, vy) - 1.0
        if terrain == CONCRETE:
            if self.variety == "narrow":
                return np.asarray(amp * self.roughness_scale * fine)
            # slabs between expansion joints, each a few mm off its neighbours (faulting), on the swell
            n = HF_N - 1
            sx = np.floor(vx / n / self.joint_spacing).astype(np.int64)
            sy = np.floor(vy / n / self.joint_spacing).astype(np.int64)
            slab = SLAB_STEP * (2.0 * hash_uniform(self.seed, 31, sx, sy) - 1.0)
            return np.asarray(amp * self.roughness_scale * fine + slab + self.swell.height(vx / n, vy / n))
        # grass: half fine noise, half a bilinear 1 m-lattice swell
        gx, gy = vx / (HF_N - 1), vy / (HF_N - 1)
        x0, y0 = np.floor(gx).astype(np.int64), np.floor(gy).astype(np.int64)
        fx, fy = gx - x0, gy - y0
        c = [2.0 * hash_uniform(self.seed, 21, x0 + a, y0 + b) - 1.0 for a in (0, 1) for b in (0, 1)]
        swell = (c[0] * (1 - fx) + c[2] * fx) * (1 - fy) + (c[1] * (1 - fx) + c[3] * fx) * fy
        if self.variety == "narrow":
            return np.asarray(amp * (0.5 * fine + 0.5 * swell))
        # the undulation grows with the run's family position (the per-cell draw cannot: heights must match
        # across cell borders)
        amp = GRASS_UNDULATION[0] + (GRASS_UNDULATION[1] - GRASS_UNDULATION[0]) * float(self.position[GRASS])
        return np.asarray(amp * (0.5 * fine + 0.5 * swell) + self.swell.height(gx, gy))

    def _family(self, terrain: int, rng: np.random.Generator) -> float:
        """The cell's family position: the run's, moved by a per-cell draw, within [0, 1]."""
        return float(np.clip(self.position[terrain] + rng.normal(0.0, CELL_FAMILY_SD), 0.0, 1.0))

    def cell(self, ix: int, iy: int) -> Cell:
        """Draw cell (ix, iy)."""
        terrain = int(self.layout.cells(np.array(ix), np.array(iy)))
        p = PARAMS[TERRAINS[terrain]]
        rng = np.random.default_rng([self.seed, 202, ix + _OFFSET, iy + _OFFSET])
        friction = float(p.friction + self.friction_shift[terrain] + rng.normal(0.0, 0.04 if terrain == 0 else 0.05))
        cell_bias = float(rng.normal(0.0, 0.003))
        solref, solimp, canopy, fam = p.solref, p.solimp, 0.0, 0.0
        if self.variety == "wide":
            fam = self._family(terrain, rng)
            friction += _lerp(FRICTION[TERRAINS[terrain]], fam) - p.friction
            if terrain == CONCRETE:
                friction *= 1.0 - WET_FRICTION_LOSS * self.wet
            elif terrain == GRASS:
                solref = (_lerp(GRASS_TIMECONST, fam), _lerp(GRASS_DAMPRATIO, fam))
                solimp = (_lerp(GRASS_DMIN, fam), p.solimp[1], _lerp(GRASS_WIDTH, fam))
                canopy = _lerp(GRASS_CANOPY, fam) * float(rng.uniform(*CANOPY_SEEN))
            else:
                solref = (_lerp(GRAVEL_TIMECONST, fam), 1.0)
                solimp = (p.solimp[0], p.solimp[1], _lerp(GRAVEL_WIDTH, fam))
        elif terrain == GRASS:
            solref = (p.solref[0] * float(rng.uniform(0.8, 1.25)), p.solref[1])
            canopy = float(rng.uniform(0.0, 0.01))
        cell = Cell(ix, iy, terrain, max(friction, 0.2), solref, solimp, visual_sd=p.visual_sd, family=fam)
        if self.variety == "wide" and terrain == GRASS:
            cell.visual_sd = MAP_SD_FLOOR + GRASS_MAP_SD * _lerp(GRASS_CANOPY, fam)
        if terrain in (CONCRETE, GRASS):
            n = HF_N - 1
            vy, vx = np.meshgrid(np.arange(HF_N) + iy * n, np.arange(HF_N) + ix * n, indexing="ij")
            cell.heights = self._vertex_heights(terrain, vx, vy)
            cell.visual_offset = canopy + cell_bias
            if terrain == GRASS and self.variety == "wide":
                self._hidden_stones(cell, rng)
            return cell
        if self.variety == "narrow":
            k = np.arange(ROCK_GRID)
            gy, gx = np.meshgrid(k, k, indexing="ij")
            jitter = rng.uniform(-0.06, 0.06, (2, ROCKS_PER_CELL))
            x = ix * CELL + (gx.ravel() + 0.5) / ROCK_GRID * CELL + jitter[0]
            y = iy * CELL + (gy.ravel() + 0.5) / ROCK_GRID * CELL + jitter[1]
            r = rng.uniform(0.06, 0.12, ROCKS_PER_CELL)
            cap = rng.uniform(0.02, 0.05, ROCKS_PER_CELL)
        else:
            x, y, r, cap = self._stones(ix, iy, fam, rng)
        rocks = np.column_stack([x, y, cap - r, r])
        cell.rock_friction = np.clip(friction + rng.normal(0.0, 0.08, len(r)), 0.3, 1.2)
        envelope = self._rock_envelope(rocks, ix, iy)
        cell.visual_level = float(envelope.mean())
        cell.visual_sd = float(envelope.std()) if self.variety == "narrow" else math.hypot(envelope.std(), MAP_SD_FLOOR)
        cell.visual_offset = cell_bias
        cx, cy = (ix + 0.5) * CELL, (iy + 0.5) * CELL
        if self.variety == "wide":  # the base follows the swell: a plane tangent to it at the cell centre
            gx_, gy_ = self.swell.gradient(cx, cy)
            cell.base = (float(self.swell.height(cx, cy)), gx_, gy_)
            rocks[:, 2] += cell.base[0] + gx_ * (x - cx) + gy_ * (y - cy)
        cell.rocks = rocks
        return cell

    @staticmethod
    def _stones(
        ix: int, iy: int, fam: float, rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """A rock-family cell's stones: on the jittered grid, sizes from the family position, some gaps."""
        k = np.arange(ROCK_GRID)
        gy, gx = np.meshgrid(k, k, indexing="ij")
        jitter = rng.uniform(-0.06, 0.06, (2, ROCKS_PER_CELL))
        x = ix * CELL + (gx.ravel() + 0.5) / ROCK_GRID * CELL + jitter[0]
        y = iy * CELL + (gy.ravel() + 0.5) / ROCK_GRID * CELL + jitter[1]
        r = rng.uniform(_lerp(ROCK_RADIUS_LO, fam), _lerp(ROCK_RADIUS_HI, fam), ROCKS_PER_CELL)
        cap = np.minimum(rng.uniform(_lerp(ROCK_CAP_LO, fam), _lerp(ROCK_CAP_HI, fam), ROCKS_PER_CELL), r)
        keep = rng.random(ROCKS_PER_CELL) < rng.uniform(*ROCK_DENSITY)
        return x[keep], y[keep], r[keep], cap[keep]

    def _hidden_stones(self, cell: Cell, rng: np.random.Generator) -> None:
        """A few stones in a grass cell, their tops in the sward: a rigid surprise under a soft foot."""
        n = min(int(rng.poisson(_lerp(HIDDEN_STONES, cell.family))), ROCKS_PER_CELL)
        if n == 0:
            return
        x = cell.ix * CELL + rng.uniform(0.05, 0.95, n) * CELL
        y = cell.iy * CELL + rng.uniform(0.05, 0.95, n) * CELL
        r = rng.uniform(0.03, 0.06, n)
        cap = rng.uniform(0.005, 0.02, n)
        ground = np.array([self.surface_height(cell, a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)])
        cell.rocks = np.column_stack([x, y, ground + cap - r, r])
        cell.rock_friction = np.clip(rng.normal(0.7, 0.08, n), 0.3, 1.2)

    @staticmethod
    def _rock_envelope(rocks: NDArray[np.float64], ix: int, iy: int, n: int = 12) -> NDArray[np.float64]:
        """Heights of the rock field's top surface above its base on an n × n grid over the cell."""
        g = (np.arange(n) + 0.5) / n * CELL
        px, py = np.meshgrid(ix * CELL + g, iy * CELL + g)
        d2 = (px.ravel()[:, None] - rocks[:, 0]) ** 2 + (py.ravel()[:, None] - rocks[:, 1]) ** 2
        top = rocks[:, 2] + np.sqrt(np.clip(rocks[:, 3] ** 2 - d2, 0.0, None))
        top = np.where(d2 < rocks[:, 3] ** 2, top, 0.0)
        return np.asarray(np.maximum(top.max(axis=1, initial=0.0), 0.0))

    def surface_height(self, cell: Cell, x: float, y: float) -> float:
        """Height of the height-field surface at (x, y) in ``cell`` (bilinear), or of the rock field's base."""
        if cell.heights is None:
            a, b, c = cell.base
            return a + b * (x - (cell.ix + 0.5) * CELL) + c * (y - (cell.iy + 0.5) * CELL)
        n = HF_N - 1
        gx = min(max((x / CELL - cell.ix) * n, 0.0), n - 1e-9)
        gy = min(max((y / CELL - cell.iy) * n, 0.0), n - 1e-9)
        i, j = int(gy), int(gx)
        fy, fx = gy - i, gx - j
        h = cell.heights
        top = h[i, j] * (1 - fx) + h[i, j + 1] * fx
        bottom = h[i + 1, j] * (1 - fx) + h[i + 1, j + 1] * fx
        return float(top * (1 - fy) + bottom * fy)

    def ground_height(self, cell: Cell, x: float, y: float, radius: float = 0.0) -> float:
        """The highest solid surface within ``radius`` of (x, y): where a foot of that radius would stand."""
        ground = self.surface_height(cell, x, y)
        if cell.rocks is None or len(cell.rocks) == 0:
            return ground
        rocks = cell.rocks
        d = np.maximum(np.hypot(rocks[:, 0] - x, rocks[:, 1] - y) - radius, 0.0)
        inside = d < rocks[:, 3]
        if not inside.any():
            return ground
        tops = rocks[inside, 2] + np.sqrt(rocks[inside, 3] ** 2 - d[inside] ** 2)
        return max(ground, float(tops.max()))

    def visual_ground(self, cell: Cell, x: float, y: float) -> float:
        """The visually estimated ground height at (x, y): the reference of the penetration signals."""
        level = cell.visual_level if cell.terrain == ROCKS else 0.0
        return self.surface_height(cell, x, y) + level + cell.visual_offset + self.visual_bias


def _lerp(span: tuple[float, float], f: float) -> float:
    return span[0] + (span[1] - span[0]) * f


def straight_layout(terrain: str) -> Uniform:
    if terrain not in TERRAINS:
        raise InputError(f"unknown terrain {terrain!r} (use {', '.join(TERRAINS)})")
    return Uniform(TERRAINS.index(terrain))


def strips_layout(
    terrains: Sequence[str], lengths: Sequence[float], start: float = 0.0, ragged: int = 0, seed: int = 0
) -> Strips:
    """Strips of the given lengths (rounded to whole cells) starting at ``start``; the last one is unbounded;
    ``ragged`` and ``seed`` as in :class:`Strips`."""
    starts, x = [], start
    for length in lengths:
        starts.append(math.floor(x))
        x += length
    starts[0] = -(1 << 40)
    return Strips(tuple(starts), tuple(TERRAINS.index(t) for t in terrains), ragged, seed)


# ---------------------------------------------------------------------------------------------- geom pool
class TerrainPool:
    """The 3 × 3 cells around the robot, as re-assigned pool geoms in the model's world body."""

    def __init__(self, world: TerrainWorld) -> None:
        self.world = world
        self.loaded: dict[tuple[int, int], int] = {}  # cell → slot
        self.cells: dict[tuple[int, int], Cell] = {}
        self._centre: tuple[int, int] | None = None

    @staticmethod
    def add_to(spec: Any, amplitude: float = HF_AMPLITUDE) -> None:
        """Declare the pool's geoms and height fields in ``spec`` (before compiling); ``amplitude`` is
        :attr:`TerrainWorld.amplitude`."""
        mujoco = import_mujoco()
        for s in range(N_SLOTS):
            spec.add_hfield(
                name=f"hf{s}",
                nrow=HF_N,
                ncol=HF_N,
                size=[CELL / 2, CELL / 2, 2 * amplitude, 0.05],
                userdata=[0.5] * (HF_N * HF_N),
            )
            common = {"priority": 2, "condim": 3, "contype": 0, "conaffinity": 0, "pos": [0, 0, _PARK]}
            spec.worldbody.add_geom(name=f"hf{s}", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=f"hf{s}", **common)
            for leg in LEGS:
                spec.add_pair(name=f"hf{s}_{leg}", geomname1=f"hf{s}", geomname2=f"{leg}_foot", condim=3)
            spec.worldbody.add_geom(
                name=f"base{s}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[CELL / 2, CELL / 2, 0.05], **common
            )
            for k in range(ROCKS_PER_CELL):
                spec.worldbody.add_geom(
                    name=f"rock{s}_{k}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.1, 0, 0], **common
                )

    def bind(self, model: Any) -> None:
        """Look up the pool's ids in the compiled model."""
        mujoco = import_mujoco()
        gid = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)  # noqa: E731
        self.model = model
        # the broad phase filters on each body's OR of its geoms' bits, fixed at compile time (pool geoms start
        # disabled): the world body must advertise the terrain bit
        model.body_contype[0] |= TERRAIN_BIT
        self.hf_geom = np.array([gid(f"hf{s}") for s in range(N_SLOTS)])
        self.base_geom = np.array([gid(f"base{s}") for s in range(N_SLOTS)])
        self.rock_geom = np.array([[gid(f"rock{s}_{k}") for k in range(ROCKS_PER_CELL)] for s in range(N_SLOTS)])
        self.hf_pairs = np.array(
            [
                [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_PAIR, f"hf{s}_{leg}") for leg in LEGS]
                for s in range(N_SLOTS)
            ]
        )
        self.hf_id = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, f"hf{s}") for s in range(N_SLOTS)])
        terrain = np.zeros(model.ngeom, dtype=bool)
        terrain[np.concatenate([self.hf_geom, self.base_geom, self.rock_geom.ravel()])] = True
        rock = np.zeros(model.ngeom, dtype=bool)
        rock[self.rock_geom.ravel()] = True
        self.is_terrain: list[bool] = terrain.tolist()
        self.is_rock: list[bool] = rock.tolist()
        self.friction_of: list[float] = [0.0] * model.ngeom
        self.loaded.clear()
        self.cells.clear()
        self._centre = None

    def update(self, x: float, y: float) -> None:
        """Make sure the 3 × 3 cells around (x, y) are in the model."""
        centre = (math.floor(x / CELL), math.floor(y / CELL))
        if centre == self._centre:
            return
        self._centre = centre
        wanted = {
            (centre[0] + a, centre[1] + b) for a in range(-WINDOW, WINDOW + 1) for b in range(-WINDOW, WINDOW + 1)
        }
        for key in [k for k in self.loaded if k not in wanted]:
            del self.loaded[key]
            del self.cells[key]
        used = set(self.loaded.values())
        free = [s for s in range(N_SLOTS) if s not in used]
        for key in sorted(wanted - set(self.loaded)):
            slot = free.pop()
            cell = self.world.cell(*key)
            self._write(slot, cell)
            self.loaded[key] = slot
            self.cells[key] = cell

    def cell_at(self, x: float, y: float) -> Cell | None:
        return self.cells.get((math.floor(x / CELL), math.floor(y / CELL)))

    def _write(self, slot: int, cell: Cell) -> None:
        """Move slot ``slot``'s geoms to ``cell`` and give them its parameters; park what the cell does not use."""
        m = self.model
        hf, base, rocks = int(self.hf_geom[slot]), int(self.base_geom[slot]), self.rock_geom[slot]
        everything = np.concatenate([[hf, base], rocks])
        m.geom_contype[everything] = 0
        m.geom_conaffinity[everything] = 0
        m.geom_pos[everything, 2] = _PARK
        cx, cy = (cell.ix + 0.5) * CELL, (cell.iy + 0.5) * CELL
        if cell.heights is not None:
            # height fields collide through explicit foot pairs (contype stays 0), see the module doc
            amp = self.world.amplitude
            z0 = 0.0 if self.world.variety == "narrow" else float(cell.heights.mean())
            adr = m.hfield_adr[self.hf_id[slot]]
            data = (cell.heights - z0 + amp) / (2 * amp)
            m.hfield_data[adr : adr + HF_N * HF_N] = np.clip(data, 0.0, 1.0).ravel()
            m.geom_pos[hf] = [cx, cy, z0 - amp]
            pairs = self.hf_pairs[slot]
            m.pair_friction[pairs, :2] = cell.friction
            m.pair_solref[pairs] = cell.solref
            m.pair_solimp[pairs, :3] = cell.solimp
            m.pair_solreffriction[pairs] = RIGID_FRICTION
            self.friction_of[hf] = cell.friction
            if cell.rocks is not None:  # stones hidden in grass: rigid
                self._write_rocks(rocks[: len(cell.rocks)], cell, (0.004, 1.0), (0.9, 0.99, 0.002))
            return
        assert cell.rocks is not None and cell.rock_friction is not None
        a, gx, gy = cell.base
        nrm = np.array([-gx, -gy, 1.0]) / math.sqrt(gx * gx + gy * gy + 1.0)
        m.geom_pos[base] = np.array([cx, cy, a]) - 0.05 * nrm  # the box's top face through the base plane
        axis = np.cross([0.0, 0.0, 1.0], nrm)
        half = 0.5 * math.acos(min(1.0, float(nrm[2])))
        norm = float(np.linalg.norm(axis))
        m.geom_quat[base] = [math.cos(half), *(math.sin(half) * axis / norm)] if norm > 0 else [1.0, 0.0, 0.0, 0.0]
        m.geom_friction[base, 0] = cell.friction
        m.geom_solref[base] = cell.solref
        m.geom_solimp[base, :3] = cell.solimp
        m.geom_contype[base] = TERRAIN_BIT
        self.friction_of[base] = cell.friction
        self._write_rocks(rocks[: len(cell.rocks)], cell, cell.solref, cell.solimp)

    def _write_rocks(
        self, rocks: NDArray[np.int64], cell: Cell, solref: tuple[float, float], solimp: tuple[float, float, float]
    ) -> None:
        assert cell.rocks is not None and cell.rock_friction is not None
        m = self.model
        r = cell.rocks[:, 3]
        m.geom_pos[rocks] = cell.rocks[:, :3]
        m.geom_size[rocks, 0] = r
        m.geom_rbound[rocks] = r
        m.geom_aabb[rocks, 3:] = r[:, None]
        m.geom_friction[rocks, 0] = cell.rock_friction
        m.geom_solref[rocks] = solref
        m.geom_solimp[rocks, :3] = solimp
        m.geom_contype[rocks] = TERRAIN_BIT
        for g, mu in zip(rocks.tolist(), cell.rock_friction.tolist(), strict=True):
            self.friction_of[g] = mu
