# Shipped terrain profiles of proprioterrain (package data; override with --profiles FILE).
#
# One entry per terrain a model may predict, plus `unknown`. Every entry has exactly these keys:
#   cost                  traversability cost, 0 (easiest) to 1 (avoid): the node's terrain/cost output
#   ground_mu_hint        friction hint for Spot's gait, 0.2-0.8 (the SDK's documented range)
#   grated_surfaces_mode  off / on / auto (spot_msgs/TerrainParams GRATED_SURFACES_MODE_OFF=1, ON=2, AUTO=3)
#   speed_limit           maximum walking speed, m/s, above 0 and at most 1.6 (Spot's top speed)
#
# Where the values come from (be wary: several are judgements, not measurements):
# - cost: the values the streaming classifier had before profiles existed (concrete 0.2, grass 0.4, rocks 0.7,
#   unknown 1.0); the BorealTC classes are ranked by the same reasoning (hard and flat < soft < slippery). A
#   judgement, ordering terrains by how hard they are to walk on.
# - ground_mu_hint: textbook rubber-on-surface friction coefficients, clipped to the SDK's 0.2-0.8: rubber on dry
#   concrete or asphalt 0.6-0.85 -> 0.8 (the SDK's default and maximum); on grass 0.35-0.6 (wet grass at the low
#   end) -> 0.5; on gravel / rock 0.5-0.7 -> 0.6; on indoor flooring (vinyl, tile) 0.5-0.7 -> 0.6; on sandy loam
#   0.4-0.6 -> 0.5; on packed snow 0.2-0.4 -> 0.3; on ice 0.05-0.2 -> 0.2 (the SDK's minimum). The simulator's
#   families span the same ranges (concrete 0.95->0.65, grass 0.70->0.40, rocks 0.55->0.75, see
#   proprioterrain.sim.terrain). A hint errs low: a low hint makes the gait careful, a high one on a slippery
#   surface makes it slip.
# - grated_surfaces_mode: auto everywhere. Proprioception cannot tell a grate from a floor and no class here is
#   a grate, so the robot's own detection is left on; a profile for a trained `grating` class would say `on`.
#   Quote on/off: unquoted they are YAML booleans (read as on/off all the same).
# - speed_limit: Spot's top speed is 1.6 m/s (Boston Dynamics' specification); the lower limits are judgements
#   scaled by how much a slip or a stumble is to be expected (grass 1.0, rocks 0.6, snow 0.5, ice 0.3).
# - unknown: cost 1, and a careful walk (0.5 m/s, hint 0.4). When the decision is a switch to unknown the nodes
#   use the *most cautious* profile instead: the lowest speed limit and the lowest friction hint among the
#   model's terrains and unknown (see proprioterrain.mobility.Profiles.cautious).
terrains:
  concrete: {cost: 0.2, ground_mu_hint: 0.8, grated_surfaces_mode: auto, speed_limit: 1.6}
  grass: {cost: 0.4, ground_mu_hint: 0.5, grated_surfaces_mode: auto, speed_limit: 1.0}
  rocks: {cost: 0.7, ground_mu_hint: 0.6, grated_surfaces_mode: auto, speed_limit: 0.6}
  # BorealTC's classes (Spot recordings from a boreal forest; folder names as labels)
  ASPHALT: {cost: 0.2, ground_mu_hint: 0.8, grated_surfaces_mode: auto, speed_limit: 1.6}
  FLOORING: {cost: 0.2, ground_mu_hint: 0.6, grated_surfaces_mode: auto, speed_limit: 1.2}
  SANDY_LOAM: {cost: 0.5, ground_mu_hint: 0.5, grated_surfaces_mode: auto, speed_limit: 0.8}
  SNOW: {cost: 0.7, ground_mu_hint: 0.3, grated_surfaces_mode: auto, speed_limit: 0.5}
  ICE: {cost: 0.9, ground_mu_hint: 0.2, grated_surfaces_mode: auto, speed_limit: 0.3}
  unknown: {cost: 1.0, ground_mu_hint: 0.4, grated_surfaces_mode: auto, speed_limit: 0.5}
