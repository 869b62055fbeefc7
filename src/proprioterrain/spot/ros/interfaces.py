"""``spot_msgs`` definitions in the forms ROS itself needs, made from :mod:`proprioterrain.spot.msgs`.

ROS 2 wants ``.msg`` files in an interface package (built by ``tools/setup_ros2.sh``, which runs this module as
``python -m proprioterrain.spot.ros.interfaces DEST``); ROS 1's ``genpy`` wants a full ROS 1 definition text with the
dependencies appended. Both come from the one copy of the text in :mod:`proprioterrain.spot.msgs`.

The same holds for the mobility outputs: the ``nav2_msgs`` package (SpeedLimit only) for ROS 2
(``--package nav2_msgs``), and for ROS 1 the ``spot_msgs/SetTerrainParams`` service's halves and
``nav2_msgs/SpeedLimit`` (:func:`ros1_mobility_definition`, :func:`ros1_service_md5`).
"""

from __future__ import annotations

import argparse
import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

from proprioterrain.spot.msgs import NAV2_DEFINITIONS, FootStateLayout, definitions, mobility_typestore, typestore_for

__all__ = [
    "PACKAGES",
    "ros1_definition",
    "ros1_mobility_definition",
    "ros1_service_md5",
    "ros2_msg_files",
    "write_ros2_msg_files",
]

PACKAGES = ("spot_msgs", "nav2_msgs")
"""The interface packages ``tools/setup_ros2.sh`` builds."""


def ros2_msg_files(layout: FootStateLayout = "ros2", package: str = "spot_msgs") -> dict[str, str]:
    """File name (``FootState.msg``) → text of the ``spot_msgs`` (or ``nav2_msgs``) interface package's messages."""
    defs = NAV2_DEFINITIONS if package == "nav2_msgs" else definitions(layout)
    return {f"{name.rsplit('/', 1)[-1]}.msg": text for name, text in defs.items()}


def write_ros2_msg_files(
    dest: str | os.PathLike[str], layout: FootStateLayout = "ros2", package: str = "spot_msgs"
) -> list[Path]:
    """Write the ``.msg`` files into ``dest`` (created if needed); return their paths."""
    folder = Path(dest)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in sorted(ros2_msg_files(layout, package).items()):
        path = folder / name
        path.write_text(text)
        written.append(path)
    return written


def ros1_definition(typename: str = "spot_msgs/FootStateArray", layout: FootStateLayout = "terrain") -> tuple[str, str]:
    """ROS 1 full definition text (dependencies appended) and MD5 sum of ``typename`` in ``layout``."""
    pkg, _, name = typename.partition("/")
    text, md5 = typestore_for(layout).generate_msgdef(f"{pkg}/msg/{name}", ros_version=1)
    return text, md5


def ros1_mobility_definition(typename: str) -> tuple[str, str]:
    """ROS 1 full definition text and MD5 sum of a mobility type (``nav2_msgs/SpeedLimit``,
    ``spot_msgs/SetTerrainParamsRequest``, ...; see :data:`proprioterrain.spot.msgs.MOBILITY_DEFINITIONS`)."""
    pkg, _, name = typename.partition("/")
    text, md5 = mobility_typestore().generate_msgdef(f"{pkg}/msg/{name}", ros_version=1)
    return text, md5


def _md5_text(typename: str) -> str:
    """genmsg's MD5 text of a message: constants, then fields with nested types replaced by their MD5 sum."""
    store = mobility_typestore()
    constants, fields = store.fielddefs[typename]
    lines = [f"{typ} {name}={value}" for name, typ, value in constants]
    for name, desc in fields:
        _, arg = desc
        if isinstance(arg, str):  # a nested message
            lines.append(f"{store.generate_msgdef(arg, ros_version=1)[1]} {name}")
        elif isinstance(arg, tuple) and isinstance(arg[0], str) and not isinstance(arg[1], tuple):
            lines.append(f"{arg[0]} {name}")
        else:  # arrays: not in the mobility types
            raise ValueError(f"{typename}.{name}: arrays are not supported here")
    return "\n".join(lines)


def ros1_service_md5(service: str = "spot_msgs/SetTerrainParams") -> str:
    """A ROS 1 service's MD5 sum, as genmsg computes it: over the request's then the response's MD5 text."""
    pkg, _, name = service.partition("/")
    text = _md5_text(f"{pkg}/msg/{name}Request") + _md5_text(f"{pkg}/msg/{name}Response")
    return hashlib.md5(text.encode()).hexdigest()


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: write the ROS 2 ``.msg`` files into a folder."""
    parser = argparse.ArgumentParser(description="Write the spot_msgs .msg files of the ROS 2 interface package.")
    parser.add_argument("dest", type=Path, help="folder to write FootState.msg, FootStateArray.msg into")
    parser.add_argument("--layout", default="ros2", choices=("ros2", "terrain", "legacy"))
    parser.add_argument("--package", default="spot_msgs", choices=PACKAGES, help="which package (spot_msgs)")
    args = parser.parse_args(argv)
    for path in write_ros2_msg_files(args.dest, args.layout, args.package):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
