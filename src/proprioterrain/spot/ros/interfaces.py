"""``spot_msgs`` definitions in the forms ROS itself needs, made from :mod:`proprioterrain.spot.msgs`.

ROS 2 wants ``.msg`` files in an interface package (built by ``tools/setup_ros2.sh``, which runs this module as
``python -m proprioterrain.spot.ros.interfaces DEST``); ROS 1's ``genpy`` wants a full ROS 1 definition text with the
dependencies appended. Both come from the one copy of the text in :mod:`proprioterrain.spot.msgs`.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path

from proprioterrain.spot.msgs import FootStateLayout, definitions, typestore_for

__all__ = ["ros1_definition", "ros2_msg_files", "write_ros2_msg_files"]


def ros2_msg_files(layout: FootStateLayout = "ros2") -> dict[str, str]:
    """File name (``FootState.msg``) → text of the ``spot_msgs`` interface package's messages."""
    return {f"{name.rsplit('/', 1)[-1]}.msg": text for name, text in definitions(layout).items()}


def write_ros2_msg_files(dest: str | os.PathLike[str], layout: FootStateLayout = "ros2") -> list[Path]:
    """Write the ``.msg`` files into ``dest`` (created if needed); return their paths."""
    folder = Path(dest)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in sorted(ros2_msg_files(layout).items()):
        path = folder / name
        path.write_text(text)
        written.append(path)
    return written


def ros1_definition(typename: str = "spot_msgs/FootStateArray", layout: FootStateLayout = "terrain") -> tuple[str, str]:
    """ROS 1 full definition text (dependencies appended) and MD5 sum of ``typename`` in ``layout``."""
    pkg, _, name = typename.partition("/")
    text, md5 = typestore_for(layout).generate_msgdef(f"{pkg}/msg/{name}", ros_version=1)
    return text, md5


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: write the ROS 2 ``.msg`` files into a folder."""
    parser = argparse.ArgumentParser(description="Write the spot_msgs .msg files of the ROS 2 interface package.")
    parser.add_argument("dest", type=Path, help="folder to write FootState.msg, FootStateArray.msg into")
    parser.add_argument("--layout", default="ros2", choices=("ros2", "terrain", "legacy"))
    args = parser.parse_args(argv)
    for path in write_ros2_msg_files(args.dest, args.layout):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
