"""Real Spot recordings in: driver bags and SDK logs → labelled :class:`~proprioterrain.signals.Recording`.

Sources (see the Spot interface notes, followed to the letter):

- ROS 1 ``spot_ros`` ``.bag`` files, with either FootState layout (with or without the terrain block; the layout
  is read from the bag's own definitions);
- ROS 2 ``spot_ros2`` bags (folders, or bare ``.db3``/``.mcap`` files) with a robot namespace and optionally
  prefixed joint names; Humble-era sqlite3 bags embed no definitions, and then the shipped
  :mod:`proprioterrain.spot.msgs` ones are used;
- Boston Dynamics SDK ``RobotState`` logs (``.bddf``; needs the optional ``bosdyn`` extra).

One module per step: :mod:`.decode` (messages of one byte layout decoded together with numpy),
:mod:`.ros1_scan` (the indexed ROS 1 reader), :mod:`.bag` (bag → streams → recording), :mod:`.assemble`
(streams → columns, time matching, finishing), :mod:`.bddf` (SDK logs), :mod:`.labels` (interval files) and
:mod:`.batch` (many inputs → Parquet files).

Every recording follows the same rules: joints are matched by name (``front_left_hip_x`` ... with or without a
``<robot>/`` prefix; arm joints are ignored; ``effort`` is the SDK ``load``); the measured rate (median step)
becomes ``meta.rate_hz``, so :meth:`Recording.segments` never spans a gap; every step longer than two periods is
listed in ``meta.extra["gaps"]``; signal groups a source lacks (e.g. the terrain block in ROS 2) are listed in
``meta.extra["missing"]`` and left out, never zero-filled.
"""

from __future__ import annotations

from proprioterrain.spot.ingest.bag import BAG_SUFFIXES, read_bag
from proprioterrain.spot.ingest.batch import INPUT_SUFFIXES, describe, expand_inputs, ingest, output_name, read_input
from proprioterrain.spot.ingest.bddf import read_bddf
from proprioterrain.spot.ingest.labels import Interval, Labels, label_recordings, read_labels

__all__ = [
    "BAG_SUFFIXES",
    "INPUT_SUFFIXES",
    "Interval",
    "Labels",
    "describe",
    "expand_inputs",
    "ingest",
    "label_recordings",
    "output_name",
    "read_bag",
    "read_bddf",
    "read_input",
    "read_labels",
]
