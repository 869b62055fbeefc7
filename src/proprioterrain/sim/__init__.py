"""Spot in MuJoCo: a terrain-labelled proprioceptive data source (simulated; not a real robot)."""

from proprioterrain.sim.run import COURSES, SimJob, SimOptions, simulate, simulate_many
from proprioterrain.sim.terrain import TERRAINS

__all__ = ["COURSES", "TERRAINS", "SimJob", "SimOptions", "simulate", "simulate_many"]
