"""The Spot robot's adapters: driver message definitions, bag writing, ingest, ROS nodes.

Everything here depends on the core (:mod:`proprioterrain.schema`, :mod:`proprioterrain.signals`, ...); the core
never imports from here.
"""
