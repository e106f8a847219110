"""The ROS 2 message types a recorded run uses, and the rosbags typestore that defines them.

One module so that the mapping (agentnet/ros_messages.py), the hand-written encoders (agentnet/rosbags_fast.py),
the bag's files (agentnet/splitbag.py) and the reader (agentnet/replay.py) agree on one distribution: a bag
declares the definitions and type hashes of STORE, and a type named here is always that distribution's.
Only standard types, so that Foxglove, PlotJuggler, rviz2 and `ros2 bag` need no custom definitions.
"""

from __future__ import annotations

import functools

from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

STORE = Stores.ROS2_JAZZY  # message definitions and type hashes of this distribution (an LTS)

WORLD = "visualization_msgs/msg/MarkerArray"
STRING = "std_msgs/msg/String"
BYTES = "std_msgs/msg/UInt8MultiArray"
CODES = "std_msgs/msg/Int8MultiArray"
ROWS = "std_msgs/msg/Int32MultiArray"
DIAG = "diagnostic_msgs/msg/DiagnosticArray"


@functools.cache
def typestore() -> Typestore:
    """rosbags' typestore of STORE (built once: it takes a moment)."""
    return get_typestore(STORE)
