"""What a recording writes by hand instead of through rosbags' generic code, byte for byte as rosbags writes it.

The writer process spent most of its time in rosbags: its generic CDR serializer for the messages written many
times a step, and the helper calls of its MCAP writer for each Message record. Here are the replacements, kept
apart from what the messages mean (agentnet/ros_messages.py) and from how the bag is split into files
(agentnet/splitbag.py), because they lean on details rosbags does not promise: the attributes of its
McapWriter (pinned at rosbags 0.11.9 in pyproject.toml) and the CDR layout of the types. tests/test_record.py
holds these bytes equal to rosbags' own and a fixed run's bag to a golden hash.

- FastMcap: rosbags' MCAP storage writer with a `write` that packs a Message record in one call.
- connection(): the rosbags Connection of a topic (definition and type hash of agentnet.ros_types.STORE).
- cdr_string, cdr_array: std_msgs String and the {Int8,UInt8,Int32}MultiArrays.
- WorldCdr: the /world MarkerArray, serialized once by rosbags as a template and then patched at offsets.
"""

from __future__ import annotations

import functools
import struct

import numpy as np
from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat
from rosbags.rosbag2.storage_mcap import McapWriter

from agentnet.ros_types import WORLD, typestore

_MESSAGE = struct.Struct("<BQHIQQ")  # an MCAP Message record: opcode, length, channel, sequence, log and publish time


class FastMcap(McapWriter):
    """rosbags' MCAP storage writer with a faster `write`: the same Message record, packed in one call (the
    original's helper calls were the writer's largest cost after serializing)."""

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        cid, chunk = connection.id, self.chunk
        if timestamp < self.message_start_time:
            self.message_start_time = timestamp
        if timestamp > self.message_end_time:
            self.message_end_time = timestamp
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        self.channel_stats[cid] += 1
        bio = chunk.bio
        chunk.msgs[cid].append((timestamp, bio.tell()))
        bio.write(_MESSAGE.pack(0x05, 22 + len(data), cid, 0, timestamp, timestamp))
        bio.write(data)
        if bio.tell() > 2**20:
            self.close_chunk()


@functools.cache
def _definition(msgtype: str) -> tuple[MessageDefinition, str]:
    ts = typestore()
    text, _ = ts.generate_msgdef(msgtype, ros_version=2)
    return MessageDefinition(MessageDefinitionFormat.MSG, text), ts.hash_rihs01(msgtype)


def connection(cid: int, topic: str, msgtype: str) -> Connection:
    """The rosbags Connection of `topic` (id `cid`), with the message definition and type hash of STORE."""
    msgdef, digest = _definition(msgtype)
    return Connection(id=cid, topic=topic, msgtype=msgtype, msgdef=msgdef, digest=digest, msgcount=0,
                      ext=ConnectionExtRosbag2(serialization_format="cdr", offered_qos_profiles=[]), owner=None)


# CDR by hand for the messages written many times a step: rosbags' generic serializer took most of the
# recorder's time. Alignment counts from the payload's start, after the 4-byte encapsulation header.
ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian


def _pad(out: bytearray, n: int) -> None:
    out += b"\0" * (-len(out) % n)


def _cdr_str(out: bytearray, text: str) -> None:
    b = text.encode()
    _pad(out, 4)
    out += struct.pack("<I", len(b) + 1) + b + b"\0"


def cdr_string(text: str) -> bytes:
    """std_msgs/msg/String."""
    out = bytearray()
    _cdr_str(out, text)
    return ENCAPSULATION + bytes(out)


def cdr_array(dims: list[tuple[str, int]], data, cache: bool = True) -> bytes:
    """std_msgs/msg/{Int8,UInt8,Int32}MultiArray: the layout (label and size per dimension) and the data
    (bytes for the 8-bit kinds, a '<i4' array for Int32)."""
    raw = data if isinstance(data, bytes) else data.tobytes()
    count = len(raw) if isinstance(data, bytes) else data.size
    dims = tuple(dims)
    return (_layout_cached(dims) if cache else _layout(dims)) + struct.pack("<I", count) + raw


def _layout(dims: tuple[tuple[str, int], ...]) -> bytes:
    """The encapsulation header, the MultiArrayLayout and data_offset: everything before the data's length."""
    out = bytearray(struct.pack("<I", len(dims)))
    stride, strides = 1, []
    for _, size in reversed(dims):
        stride *= size
        strides.append(stride)
    for (label, size), st in zip(dims, reversed(strides), strict=True):
        _cdr_str(out, label)
        _pad(out, 4)
        out += struct.pack("<II", size, st)
    _pad(out, 4)
    out += struct.pack("<I", 0)  # data_offset
    return ENCAPSULATION + bytes(out)


_layout_cached = functools.lru_cache(maxsize=256)(_layout)  # the layouts that recur every step


class WorldCdr:
    """The /world MarkerArray of an n-defender, m-intruder game as bytes. Its layout is the same every step, so
    it is serialized once (by rosbags) with marked values, and each step writes its numbers at their offsets."""

    TEXT = 72  # the status text, padded to a fixed width

    def __init__(self, n: int, m: int):
        self.shape = (n, m)
        T = typestore().types
        M = T["visualization_msgs/msg/Marker"]
        P, Q, V, C = (T[x] for x in ("geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion",
                                      "geometry_msgs/msg/Vector3", "std_msgs/msg/ColorRGBA"))

        def header(k: int):
            return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0x5A000000 + k,
                                                                                     nanosec=0x5B000000 + k),
                                            frame_id="world")

        def marker(k: int, ns: str, i: int, kind: int, xy, scale, color, text: str = ""):
            return M(header=header(k), ns=ns, id=i, type=kind, action=0x5C000000 + k,
                     pose=T["geometry_msgs/msg/Pose"](position=P(x=xy[0], y=xy[1], z=0.0),
                                                      orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)),
                     scale=V(x=scale[0], y=scale[1], z=scale[2]), color=C(r=color[0], g=color[1], b=color[2],
                                                                          a=color[3]),
                     lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False, points=[],
                     colors=[], texture_resource="",
                     texture=T["sensor_msgs/msg/CompressedImage"](
                         header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                                         frame_id=""), format="", data=np.zeros(0, np.uint8)),
                     uv_coordinates=[], text=text, mesh_resource="",
                     mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
                     mesh_use_embedded_materials=False)

        ball = (0.09, 0.09, 0.09)
        marks = [marker(0, "perimeter", 0, M.CYLINDER, (0.0, 0.0), (2.0, 2.0, 0.002), (0.6, 0.6, 0.6, 0.35))]
        marks += [marker(1 + k, "defenders", k, M.SPHERE, (1e6 + 2 * k, 2e6 + 2 * k), ball, (0.15, 0.35, 0.95, 1.0))
                  for k in range(n)]
        marks += [marker(1 + n + j, "intruders", j, M.SPHERE, (3e6 + 2 * j, 4e6 + 2 * j), ball, (0.9, 0.15, 0.1, 1.0))
                  for j in range(m)]
        marks.append(marker(1 + n + m, "status", 0, M.TEXT_VIEW_FACING, (0.0, 2.2), (0.12, 0.12, 0.12),
                            (1.0, 1.0, 1.0, 1.0), "~" * self.TEXT))
        raw = bytes(typestore().serialize_cdr(T[WORLD](markers=marks), WORLD))

        def at(fmt: str, v) -> int:
            b = struct.pack(fmt, v)
            if raw.count(b) != 1:
                raise RuntimeError(f"world template: marker value {v!r} found {raw.count(b)} times")
            return raw.index(b)

        k_all = range(n + m + 2)
        self.sec = [at("<I", 0x5A000000 + k) for k in k_all]
        self.nsec = [at("<I", 0x5B000000 + k) for k in k_all]
        self.action = [at("<i", 0x5C000000 + k) for k in k_all]
        self.dx = [at("<d", 1e6 + 2 * k) for k in range(n)]
        self.dy = [at("<d", 2e6 + 2 * k) for k in range(n)]
        self.ix = [at("<d", 3e6 + 2 * j) for j in range(m)]
        self.iy = [at("<d", 4e6 + 2 * j) for j in range(m)]
        self.text = raw.index(b"~" * self.TEXT)
        self.template = bytearray(raw)
        for off in (self.action[0], self.action[-1]):
            struct.pack_into("<i", self.template, off, M.ADD)
        self.ADD, self.DELETE = M.ADD, M.DELETE

    def fill(self, stamp: int, text: str, dx: np.ndarray, dy: np.ndarray, d_alive: np.ndarray, p: np.ndarray,
             i_alive: np.ndarray) -> bytes:
        """The message at `stamp` (ns): defender k at (dx[k], dy[k]), intruder j at p[j]; DELETE for those out."""
        b = bytearray(self.template)
        sec, nsec = stamp // 10**9, stamp % 10**9
        for o in self.sec:
            struct.pack_into("<I", b, o, sec)
        for o in self.nsec:
            struct.pack_into("<I", b, o, nsec)
        add, delete = self.ADD, self.DELETE
        for k in range(len(self.dx)):
            struct.pack_into("<d", b, self.dx[k], dx[k])
            struct.pack_into("<d", b, self.dy[k], dy[k])
            struct.pack_into("<i", b, self.action[1 + k], add if d_alive[k] else delete)
        n = len(self.dx)
        for j in range(len(self.ix)):
            struct.pack_into("<d", b, self.ix[j], p[j, 0])
            struct.pack_into("<d", b, self.iy[j], p[j, 1])
            struct.pack_into("<i", b, self.action[1 + n + j], add if i_alive[j] else delete)
        t = text.encode()[: self.TEXT].ljust(self.TEXT)
        b[self.text:self.text + self.TEXT] = t
        return bytes(b)
