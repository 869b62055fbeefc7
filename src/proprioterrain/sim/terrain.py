"""Terrains, course layouts and the terrain geometry that follows the robot.

The ground is a grid of 1 m × 1 m cells. A *layout* says which terrain each cell is (one terrain everywhere, strips
along the course, or a patchwork); a cell's geometry and contact parameters are drawn deterministically from the
run's seed and the cell's index, so a course is unbounded and identical wherever and whenever it is visited.

Only the 3 × 3 cells around the robot exist in the physics model at any time: a fixed *pool* of geoms (per slot one
height field, one base box and :data:`ROCKS_PER_CELL` spheres) is re-assigned as the robot walks. Cells leave the
pool at least 1 m behind the trunk centre, where no foot reaches. Cost per physics step is therefore independent of
course length (static geoms cost ~0.07 µs each per step; a 90 m rock corridor would be 4000 of them).

Terrain parameters (friction = MuJoCo sliding coefficient; solref/solimp = MuJoCo contact softness):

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
  that touched no rock, ``rock_windows_without_rock``).

The *visual* ground (what Spot's cameras would estimate, the reference of the penetration signals) is modelled per
cell: on height fields it is the surface plus, on grass, a canopy of 0–1 cm (the camera sees the blade tips); on a
rock field it is the cell's mean rock-envelope height (a stereo map cannot resolve 10 cm stones) with the envelope's
spread as its uncertainty. Each run adds a bias (σ 5 mm) and each cell another (σ 3 mm).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from proprioterrain.errors import InputError
from proprioterrain.sim.model import TERRAIN_BIT, import_mujoco
from proprioterrain.spot_msgs import LEGS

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
    """Terrains in strips across the x axis: ``terrains[k]`` from ``starts[k]`` (whole metres) to the next."""

    starts: tuple[int, ...]
    terrains: tuple[int, ...]

    def cells(self, ix: NDArray[np.int64], iy: NDArray[np.int64]) -> NDArray[np.int64]:
        k = np.searchsorted(np.asarray(self.starts), ix, side="right") - 1
        return np.asarray(self.terrains)[np.clip(k, 0, None)]

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "strips",
            "strips": [
                {"from_x": None if k == 0 else s, "terrain": TERRAINS[t]}
                for k, (s, t) in enumerate(zip(self.starts, self.terrains, strict=True))
            ],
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
    rocks: NDArray[np.float64] | None = None  # (ROCKS_PER_CELL, 4) x, y, z, r, rock field only
    rock_friction: NDArray[np.float64] | None = None
    visual_offset: float = 0.0  # canopy + cell bias (m)
    visual_level: float = 0.0  # rock field: visual ground height (m)
    visual_sd: float = 0.0


@dataclass
class TerrainWorld:
    """Everything a seed fixes about the ground: layout, per-run parameter draws and the per-cell generator."""

    layout: TerrainLayout
    seed: int
    friction_shift: NDArray[np.float64] = field(init=False)  # per terrain
    roughness_scale: float = field(init=False)
    visual_bias: float = field(init=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng([self.seed, 101])
        self.friction_shift = rng.normal(0.0, 0.03, len(TERRAINS))
        self.roughness_scale = float(rng.uniform(0.5, 1.5))
        self.visual_bias = float(rng.normal(0.0, 0.005))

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
            return np.asarray(amp * self.roughness_scale * fine)
        # grass: half fine noise, half a bilinear 1 m-lattice swell
        gx, gy = vx / (HF_N - 1), vy / (HF_N - 1)
        x0, y0 = np.floor(gx).astype(np.int64), np.floor(gy).astype(np.int64)
        fx, fy = gx - x0, gy - y0
        c = [2.0 * hash_uniform(self.seed, 21, x0 + a, y0 + b) - 1.0 for a in (0, 1) for b in (0, 1)]
        swell = (c[0] * (1 - fx) + c[2] * fx) * (1 - fy) + (c[1] * (1 - fx) + c[3] * fx) * fy
        return np.asarray(amp * (0.5 * fine + 0.5 * swell))

    def cell(self, ix: int, iy: int) -> Cell:
        """Draw cell (ix, iy)."""
        terrain = int(self.layout.cells(np.array(ix), np.array(iy)))
        p = PARAMS[TERRAINS[terrain]]
        rng = np.random.default_rng([self.seed, 202, ix + _OFFSET, iy + _OFFSET])
        friction = float(p.friction + self.friction_shift[terrain] + rng.normal(0.0, 0.04 if terrain == 0 else 0.05))
        cell_bias = float(rng.normal(0.0, 0.003))
        solref = p.solref
        if terrain == GRASS:
            solref = (p.solref[0] * float(rng.uniform(0.8, 1.25)), p.solref[1])
        cell = Cell(ix, iy, terrain, max(friction, 0.2), solref, p.solimp, visual_sd=p.visual_sd)
        if terrain in (CONCRETE, GRASS):
            n = HF_N - 1
            vy, vx = np.meshgrid(np.arange(HF_N) + iy * n, np.arange(HF_N) + ix * n, indexing="ij")
            cell.heights = self._vertex_heights(terrain, vx, vy)
            canopy = float(rng.uniform(0.0, 0.01)) if terrain == GRASS else 0.0
            cell.visual_offset = canopy + cell_bias
        else:
            k = np.arange(ROCK_GRID)
            gy, gx = np.meshgrid(k, k, indexing="ij")
            jitter = rng.uniform(-0.06, 0.06, (2, ROCKS_PER_CELL))
            x = ix * CELL + (gx.ravel() + 0.5) / ROCK_GRID * CELL + jitter[0]
            y = iy * CELL + (gy.ravel() + 0.5) / ROCK_GRID * CELL + jitter[1]
            r = rng.uniform(0.06, 0.12, ROCKS_PER_CELL)
            cap = rng.uniform(0.02, 0.05, ROCKS_PER_CELL)
            cell.rocks = np.column_stack([x, y, cap - r, r])
            cell.rock_friction = np.clip(friction + rng.normal(0.0, 0.08, ROCKS_PER_CELL), 0.3, 1.2)
            envelope = self._rock_envelope(cell.rocks, ix, iy)
            cell.visual_level = float(envelope.mean())
            cell.visual_sd = float(envelope.std())
            cell.visual_offset = cell_bias
        return cell

    @staticmethod
    def _rock_envelope(rocks: NDArray[np.float64], ix: int, iy: int, n: int = 12) -> NDArray[np.float64]:
        """Heights of the rock field's top surface on an n × n grid over the cell."""
        g = (np.arange(n) + 0.5) / n * CELL
        px, py = np.meshgrid(ix * CELL + g, iy * CELL + g)
        d2 = (px.ravel()[:, None] - rocks[:, 0]) ** 2 + (py.ravel()[:, None] - rocks[:, 1]) ** 2
        top = rocks[:, 2] + np.sqrt(np.clip(rocks[:, 3] ** 2 - d2, 0.0, None))
        top = np.where(d2 < rocks[:, 3] ** 2, top, 0.0)
        return np.asarray(np.maximum(top.max(axis=1), 0.0))

    def surface_height(self, cell: Cell, x: float, y: float) -> float:
        """Height of the height-field surface at (x, y) in ``cell`` (bilinear), 0 on the rock field's base."""
        if cell.heights is None:
            return 0.0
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
        if cell.rocks is None:
            return self.surface_height(cell, x, y)
        rocks = cell.rocks
        d = np.maximum(np.hypot(rocks[:, 0] - x, rocks[:, 1] - y) - radius, 0.0)
        inside = d < rocks[:, 3]
        if not inside.any():
            return 0.0
        tops = rocks[inside, 2] + np.sqrt(rocks[inside, 3] ** 2 - d[inside] ** 2)
        return max(0.0, float(tops.max()))

    def visual_ground(self, cell: Cell, x: float, y: float) -> float:
        """The visually estimated ground height at (x, y): the reference of the penetration signals."""
        base = cell.visual_level if cell.terrain == ROCKS else self.surface_height(cell, x, y)
        return base + cell.visual_offset + self.visual_bias


def straight_layout(terrain: str) -> Uniform:
    if terrain not in TERRAINS:
        raise InputError(f"unknown terrain {terrain!r} (use {', '.join(TERRAINS)})")
    return Uniform(TERRAINS.index(terrain))


def strips_layout(terrains: Sequence[str], lengths: Sequence[float], start: float = 0.0) -> Strips:
    """Strips of the given lengths (rounded to whole cells) starting at ``start``; the last one is unbounded."""
    starts, x = [], start
    for length in lengths:
        starts.append(math.floor(x))
        x += length
    starts[0] = -(1 << 40)
    return Strips(tuple(starts), tuple(TERRAINS.index(t) for t in terrains))


# ---------------------------------------------------------------------------------------------- geom pool
class TerrainPool:
    """The 3 × 3 cells around the robot, as re-assigned pool geoms in the model's world body."""

    def __init__(self, world: TerrainWorld) -> None:
        self.world = world
        self.loaded: dict[tuple[int, int], int] = {}  # cell → slot
        self.cells: dict[tuple[int, int], Cell] = {}
        self._centre: tuple[int, int] | None = None

    @staticmethod
    def add_to(spec: Any) -> None:
        """Declare the pool's geoms and height fields in ``spec`` (before compiling)."""
        mujoco = import_mujoco()
        for s in range(N_SLOTS):
            spec.add_hfield(
                name=f"hf{s}",
                nrow=HF_N,
                ncol=HF_N,
                size=[CELL / 2, CELL / 2, 2 * HF_AMPLITUDE, 0.05],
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
            adr = m.hfield_adr[self.hf_id[slot]]
            data = (cell.heights + HF_AMPLITUDE) / (2 * HF_AMPLITUDE)
            m.hfield_data[adr : adr + HF_N * HF_N] = np.clip(data, 0.0, 1.0).ravel()
            m.geom_pos[hf] = [cx, cy, -HF_AMPLITUDE]
            pairs = self.hf_pairs[slot]
            m.pair_friction[pairs, :2] = cell.friction
            m.pair_solref[pairs] = cell.solref
            m.pair_solimp[pairs, :3] = cell.solimp
            m.pair_solreffriction[pairs] = RIGID_FRICTION
            self.friction_of[hf] = cell.friction
            return
        assert cell.rocks is not None and cell.rock_friction is not None
        m.geom_pos[base] = [cx, cy, -0.05]
        m.geom_friction[base, 0] = cell.friction
        m.geom_solref[base] = cell.solref
        m.geom_solimp[base, :3] = cell.solimp
        m.geom_contype[base] = TERRAIN_BIT
        self.friction_of[base] = cell.friction
        r = cell.rocks[:, 3]
        m.geom_pos[rocks] = cell.rocks[:, :3]
        m.geom_size[rocks, 0] = r
        m.geom_rbound[rocks] = r
        m.geom_aabb[rocks, 3:] = r[:, None]
        m.geom_friction[rocks, 0] = cell.rock_friction
        m.geom_solref[rocks] = cell.solref
        m.geom_solimp[rocks, :3] = cell.solimp
        m.geom_contype[rocks] = TERRAIN_BIT
        for g, mu in zip(rocks.tolist(), cell.rock_friction.tolist(), strict=True):
            self.friction_of[g] = mu
