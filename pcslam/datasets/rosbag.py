"""ROS bags: write a run as a ROS 2 bag (MCAP storage), read any ROS 1 / ROS 2 bag as Frames.

Layout of a bag written here (docs/formats.md): a rosbag2 folder (``metadata.yaml`` and
``<name>.mcap``, zstd-compressed chunks) with

- ``sensor_msgs/msg/LaserScan`` on ``cfg.topics.scan_horizontal`` and ``cfg.topics.scan_vertical``;
- ``nav_msgs/msg/Odometry`` on ``cfg.topics.odom`` (wheels, in ``cfg.frames.odom``) and on
  ``cfg.topics.ground_truth`` (in ``cfg.frames.world``) when the run has ground truth;
- ``tf2_msgs/msg/TFMessage`` on :data:`TF_TOPIC`: ``odom -> base`` of the wheel odometry at
  every frame, as a robot's driver publishes it;
- ``tf2_msgs/msg/TFMessage`` on ``cfg.topics.tf_static``: one message with the scanners'
  mounts, offered with transient-local durability like a real ``/tf_static``;
- ``pcslam.yaml`` next to ``metadata.yaml``: the producer's metadata (world spec, seed,
  config), also stored as the bag's ``custom_data["pcslam"]``.

The MCAP file carries CRC32s of its chunks (of their uncompressed records), its data
section and its summary (rosbags writes them as 0; :func:`write_mcap_crcs` fills them in
before the bag gets its name), so damage to a written bag is an error on reading, not
scans quietly changed: rosbags' reader checks each chunk's CRC as it reads it,
:func:`check_mcap_summary` the summary's on opening. Bags without CRCs (0: "not
available") read as before.

Reading: the scanners' mounts are looked up in ``/tf_static`` by each scan topic's own
``frame_id``, through any chain of transforms to ``cfg.frames.base``; a bag without any
Odometry topic is a scan-only recording (:attr:`DatasetInfo.has_odometry`). With
``cfg.topics.imu`` named, the ``sensor_msgs/msg/Imu`` gyro's yaw rate (its angular
velocity turned into the base frame by the IMU's mount, looked up by its ``frame_id``
as the scans' are) gives the odometry's heading (:mod:`pcslam.datasets.gyro`); its rate
variance is ``angular_velocity_covariance[8]`` where the message gives one (> 0), else
:data:`DEFAULT_GYRO_RATE_VAR`.

Message log times are the header stamps, kept as integer ns from message to message (a
float's seconds of a real date do not hold the nanosecond). LaserScan, Odometry and
TFMessage are serialized to CDR by hand (numpy/struct): rosbags' generic serializer
costs ~20-40 us a message, which alone would exceed the writing budget of a simulated
run (~36k messages in about a second). The hand serializers are checked byte for byte
against rosbags' in the tests; reading has the matching fast path and falls back to
rosbags for anything else (ROS 1, big-endian CDR).
"""

from __future__ import annotations

import bisect
import contextlib
import logging
import math
import os
import shutil
import struct
import zlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import lz4.frame as lz4_frame
import numpy as np
import yaml
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag1 import ReaderError as Reader1Error
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.rosbag2 import ReaderError as Reader2Error
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_typestore

from pcslam import DatasetError

try:  # (the zstd rosbags reads with: the standard library's from Python 3.14)
    from compression import zstd
except ImportError:  # pragma: no cover - depends on the Python version
    from backports import zstd
from pcslam.config import DatasetConfig, yaml_problem
from pcslam.datasets.gyro import GAP_PERIODS, Gyro, gyrodometry
from pcslam.datasets.protocol import DatasetInfo
from pcslam.geometry import wrap_angle, yaw_from_quaternion
from pcslam.geometry.se3 import quaternion_from_matrix
from pcslam.io.atomic import atomic_path
from pcslam.types import Frame, OdomSample, Scan, ns_from_stamp, stamp_from_ns

__all__ = [
    "BagDataset",
    "METADATA_FILE",
    "COMPRESSIONS",
    "TF_TOPIC",
    "cdr_laserscan",
    "cdr_odometry",
    "cdr_tf_message",
    "check_mcap_summary",
    "read_metadata",
    "write_mcap_crcs",
    "write_bag",
]

LASERSCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
IMU = "sensor_msgs/msg/Imu"

#: The variance of a gyro's yaw-rate sample, (rad/s)^2, where the Imu message gives none
#: (``angular_velocity_covariance`` all zeros: "unknown" in sensor_msgs): a consumer MEMS
#: gyro's white noise at the 100-200 Hz a robot's driver publishes, (0.005 rad/s)^2. Its
#: bias is not in it (a driver that calibrates the gyro at start leaves little).
DEFAULT_GYRO_RATE_VAR = 0.005**2

#: The topic of the moving transforms (tf2's fixed name; the static ones go to
#: ``dataset.topics.tf_static``).
TF_TOPIC = "/tf"

#: Sidecar file with the producer's metadata, inside the bag folder.
METADATA_FILE = "pcslam.yaml"
_CUSTOM_KEY = "pcslam"

#: rosbag2 metadata version: 8 is read by Humble-era tools and by Jazzy alike.
_BAG_VERSION = 8

_CDR_LE = b"\x00\x01\x00\x00"
# Odometry pose covariance rows/cols of (x, y, yaw) in the 6x6 (x, y, z, roll, pitch, yaw).
_COV_IDX = np.array([0, 1, 5])
# Variance given to the axes a planar robot does not estimate (z, roll, pitch): tiny but
# nonzero, so the 6x6 stays positive definite for consumers that invert it.
_TINY_VAR = 1e-9

# rosbag2's "infinite" duration, as `ros2 bag record` writes it for default QoS.
_QOS_INF = QosTime(*divmod(2**63 - 1, 10**9))
#: Latched, as a real ``/tf_static`` (and ``/map``) is offered.
TRANSIENT_LOCAL_QOS = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    _QOS_INF,
    _QOS_INF,
    QosLiveliness.AUTOMATIC,
    _QOS_INF,
    False,
)

_READ_ERRORS = (
    AnyReaderError,
    Reader1Error,
    Reader2Error,
    SerdeError,
    TypesysError,
    OSError,
    # A foreign or damaged file can trip rosbags' parsers in ways it does not wrap (a
    # length beyond 2**63: OverflowError, found by tests/test_fuzz.py).
    struct.error,
    OverflowError,
    ValueError,
    KeyError,
    IndexError,
    TypeError,
    AssertionError,
    # (a channel's QoS profile with an empty field: rosbags calls .upper() on None)
    AttributeError,
    UnicodeDecodeError,
    # A damaged compressed chunk fails to decompress before its CRC is compared.
    zstd.ZstdError,
    RuntimeError,  # (lz4's)
)

log = logging.getLogger(__name__)

# rosbags reads a record's length from the file and allocates it: a damaged length asks
# for terabytes (found by tests/test_fuzz.py).
_OUT_OF_MEMORY = (
    "{path}: reading the bag ran out of memory: a damaged length field in it asks for more "
    "than there is (or the bag is larger than this machine's memory)."
)

_typestore = None


def _ros2_typestore():
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_HUMBLE)
    return _typestore


# --------------------------------------------------------------------------------------
# CDR (little endian) by hand
# --------------------------------------------------------------------------------------

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_SCAN_FIELDS = struct.Struct("<7fI")
_ZERO_U32 = _U32.pack(0)
_string_cache: dict[str, bytes] = {}


def _cdr_string(s: str) -> bytes:
    """Length-prefixed, NUL-terminated CDR string (padding is the caller's)."""
    b = _string_cache.get(s)
    if b is None:
        raw = s.encode("utf-8") + b"\x00"
        b = _string_cache[s] = _U32.pack(len(raw)) + raw
    return b


def _pad(offset: int, align: int) -> bytes:
    return b"\x00" * (-offset % align)


def _split_ns(ns: int) -> tuple[int, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return sec, nsec


def cdr_laserscan(scan: Scan, ns: int | None = None) -> bytes:
    """Serialize a scan as a ``sensor_msgs/msg/LaserScan`` in little-endian CDR.

    Byte-identical to rosbags' ``serialize_cdr``. ``angle_max`` is
    ``angle_min + (n - 1) * angle_increment``; ``intensities`` is empty.

    Parameters
    ----------
    scan : Scan — ``ranges`` (n,) are stored as float32 (m), the angles (rad) and times
        (s) as float32, the stamp as integer ns.
    ns : the header stamp, ns; default the scan's own stamp.

    Returns
    -------
    bytes — the serialized message, starting with the CDR header ``00 01 00 00``.
    """
    ranges = np.ascontiguousarray(scan.ranges, dtype="<f4")
    n = ranges.size
    # Alignment counts from the end of the 4-byte CDR header.
    ns = ns_from_stamp(scan.stamp) if ns is None else ns
    head = _STAMP.pack(*_split_ns(ns)) + _cdr_string(scan.frame_id)
    angle_max = scan.angle_min + (n - 1) * scan.angle_increment if n else scan.angle_min
    return b"".join(
        (
            _CDR_LE,
            head,
            _pad(len(head), 4),
            _SCAN_FIELDS.pack(
                scan.angle_min,
                angle_max,
                scan.angle_increment,
                scan.time_increment,
                scan.scan_time,
                scan.range_min,
                scan.range_max,
                n,
            ),
            ranges.tobytes(),
            _ZERO_U32,
        )
    )


# Odometry body = 85 float64: pose (7), pose covariance (36), twist (6), twist covariance
# (36). A template with the tiny variances in place saves work per message.
_BODY_TEMPLATE = np.zeros(85)
_BODY_TEMPLATE[[7 + 14, 7 + 21, 7 + 28]] = _TINY_VAR
_BODY_COV = 7 + (6 * _COV_IDX[:, None] + _COV_IDX[None, :]).ravel()


def cdr_odometry(
    sample: OdomSample, frame_id: str, child_frame_id: str, ns: int | None = None
) -> bytes:
    """Serialize an odometry sample as a ``nav_msgs/msg/Odometry`` in little-endian CDR.

    Byte-identical to rosbags' ``serialize_cdr``.

    Parameters
    ----------
    sample : OdomSample — pose ``(x, y, theta)`` (m, rad) at height ``z`` (m); its (3, 3)
        covariance goes to rows/cols 0, 1, 5 of the 6x6 pose covariance, the other
        diagonal entries get a tiny variance; twist ``(v, omega)`` becomes ``linear.x``
        and ``angular.z`` (m/s, rad/s), with zero twist covariance.
    frame_id : the pose's frame (``odom`` or ``world``).
    child_frame_id : the robot's base frame.
    ns : the header stamp, ns; default the sample's own stamp.

    Returns
    -------
    bytes
    """
    ns = ns_from_stamp(sample.stamp) if ns is None else ns
    head = _STAMP.pack(*_split_ns(ns)) + _cdr_string(frame_id)
    head += _pad(len(head), 4) + _cdr_string(child_frame_id)
    x, y, th = sample.pose
    # As pcslam.geometry.quaternion_from_yaw, in scalar math: this runs per message.
    half = 0.5 * float(th)
    body = _BODY_TEMPLATE.copy()
    body[:7] = (x, y, sample.z, 0.0, 0.0, math.sin(half), math.cos(half))
    body[_BODY_COV] = np.asarray(sample.covariance, dtype=float).ravel()
    body[43] = sample.twist[0]
    body[48] = sample.twist[1]
    return b"".join((_CDR_LE, head, _pad(len(head), 8), body.astype("<f8", copy=False).tobytes()))


_TRANSFORM = struct.Struct("<7d")

#: One transform of a ``tf2_msgs/msg/TFMessage``: stamp (ns), parent frame, child frame,
#: translation ``(x, y, z)`` (m), rotation quaternion ``(x, y, z, w)``.
Transform = tuple[int, str, str, tuple[float, float, float], tuple[float, float, float, float]]


def cdr_tf_message(transforms: Iterable[Transform]) -> bytes:
    """Serialize transforms as a ``tf2_msgs/msg/TFMessage`` in little-endian CDR.

    Byte-identical to rosbags' ``serialize_cdr`` (a simulated run writes one message
    per frame on ``/tf``; rosbags' generic serializer would cost more than the scans).
    """
    parts = []
    off = 4  # after the sequence length; alignment counts from the end of the CDR header
    for ns, parent, child, xyz, quat in transforms:
        part = _STAMP.pack(*_split_ns(ns)) + _cdr_string(parent)
        part += _pad(off + len(part), 4) + _cdr_string(child)
        part += _pad(off + len(part), 8) + _TRANSFORM.pack(*xyz, *quat)
        parts.append(part)
        off += len(part)
    return b"".join((_CDR_LE, _U32.pack(len(parts)), *parts))


def transform_of(ns: int, parent: str, child: str, m: np.ndarray) -> Transform:
    """The transform ``parent_T_child`` (a 4x4 matrix) as a :data:`Transform`."""
    q = quaternion_from_matrix(m[:3, :3])
    return (
        int(ns),
        parent,
        child,
        (float(m[0, 3]), float(m[1, 3]), float(m[2, 3])),
        (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
    )


def planar_transform(ns: int, parent: str, child: str, pose, z: float = 0.0) -> Transform:
    """The transform of a planar pose ``(x, y, theta)`` at height ``z`` as a
    :data:`Transform` (scalar math: it runs per frame)."""
    x, y, th = pose
    half = 0.5 * float(th)
    return (
        int(ns),
        parent,
        child,
        (float(x), float(y), float(z)),
        (0.0, 0.0, math.sin(half), math.cos(half)),
    )


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def _dump_metadata(metadata: dict, where: Path) -> str:
    try:
        return yaml.safe_dump(metadata, sort_keys=False)
    except yaml.YAMLError as exc:
        raise DatasetError(
            f"{where}: metadata is not plain YAML data ({exc}). Pass dicts, lists, str, "
            "int, float and bool only (e.g. cfg.model_dump(mode='json'))."
        ) from None


def _check_extrinsics(
    extrinsics: dict, base: str, where: Path
) -> dict[str, tuple[str, np.ndarray]]:
    """``child -> (parent, parent_T_child)`` from a mapping whose values are a matrix (the
    parent is the base frame) or a ``(parent, matrix)`` pair."""
    out = {}
    for frame_id, value in extrinsics.items():
        parent, m = value if isinstance(value, tuple) else (base, value)
        m = np.asarray(m, dtype=float)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise DatasetError(
                f"{where}: extrinsic {frame_id!r} must be a finite 4x4 matrix, got shape {m.shape}."
            )
        out[str(frame_id)] = (str(parent), m)
    return out


#: ``compression`` of :func:`write_bag`: rosbag2's, chunk by chunk inside the MCAP file.
COMPRESSIONS = ("zstd", "none")


@contextlib.contextmanager
def mcap_writer(
    final: Path,
    *,
    folder: bool = True,
    compression: str = "zstd",
    custom_data: dict[str, str] | None = None,
    extra: dict[str, str] | None = None,
) -> Iterator[Writer]:
    """A rosbags ``Writer`` (MCAP storage) whose output appears at ``final`` atomically,
    with its CRCs filled in (:func:`write_mcap_crcs`).

    ``folder``: ``final`` is a rosbag2 folder (``metadata.yaml``, ``<name>.mcap`` and
    the ``extra`` files: name -> text), else the one ``.mcap`` file (its rosbag2
    metadata is inside it, as in every MCAP bag). ``custom_data`` goes to the bag's
    metadata (``metadata.yaml`` and the MCAP file's own).
    An exception leaves nothing at ``final`` (an existing entry is kept).
    """
    if compression not in COMPRESSIONS:
        raise DatasetError(
            f"{final}: unknown bag compression {compression!r}; use one of {COMPRESSIONS}."
        )
    if not folder and final.suffix != ".mcap":
        raise DatasetError(f"{final}: an MCAP file's name must end in .mcap.")
    try:
        with atomic_path(final, kind=None if folder else "file") as tmp:
            # rosbags names the storage file after the bag folder; writing into a folder
            # of the final name (inside the temporary entry) gives `<name>/<name>.mcap`,
            # with consistent metadata, not a file named after the temporary folder.
            if folder:
                tmp.mkdir()
                inner = tmp / final.name
            else:
                inner = tmp.parent / final.stem
            writer = Writer(inner, version=_BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
            if compression == "zstd":
                writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            for key, text in (custom_data or {}).items():
                writer.set_custom_data(key, text)
            with writer:
                yield writer
            mcap = inner / f"{inner.name}.mcap"
            write_mcap_crcs(mcap)
            if not folder:
                os.replace(mcap, tmp)
                shutil.rmtree(inner)
                return
            for child in inner.iterdir():
                os.replace(child, tmp / child.name)
            inner.rmdir()
            for name, text in (extra or {}).items():
                (tmp / name).write_text(text, encoding="utf-8")
    except WriterError as exc:
        raise DatasetError(f"{final}: cannot write bag: {exc}") from None
    except OSError as exc:
        raise DatasetError(f"{final}: cannot write bag: {exc.strerror or exc}") from exc


def write_bag(
    path: str | os.PathLike,
    frames: Iterable[Frame],
    *,
    extrinsics: dict,
    cfg: DatasetConfig,
    metadata: dict | None = None,
    total: int | None = None,
    progress: Callable[[int], Any] | None = None,
    stamp_offset_ns: int = 0,
    compression: str = "zstd",
    tf: bool = True,
) -> Path:
    """Write frames as a ROS 2 bag (MCAP storage), atomically.

    The bag is a folder ``path`` holding ``metadata.yaml``, ``<name>.mcap`` and, with
    ``metadata``, ``pcslam.yaml``. It is produced under a temporary name and renamed into
    place, so an exception (also one raised by ``frames``) leaves no folder at ``path``
    (an existing one is kept), and a complete bag replaces it.

    Parameters
    ----------
    path : the bag folder to create (replaced if it exists).
    frames : the run, in time order. Vertical scans and ground truth are optional per frame;
        their topics exist only if some frame has them.
    extrinsics : sensor frame id -> (4, 4) ``base_T_sensor`` (m), or -> ``(parent,
        parent_T_sensor)`` for a chain of mounts (a real robot's ``base_footprint ->
        base_link -> base_scan``); written to ``cfg.topics.tf_static`` at the first
        frame's stamp.
    cfg : topic and frame names.
    metadata : plain YAML data stored with the bag (world spec, seed, config).
    total : number of frames expected, if known; only used to call ``progress`` about
        200 times instead of once per frame.
    progress : called as ``progress(n_done)`` with the number of frames written.
    stamp_offset_ns : added to every stamp (a simulated run's time starts at 0; its bag
        at ``experimental.recording.start_time``), exactly, in integer ns.
    compression : ``"zstd"`` (each MCAP chunk compressed) or ``"none"``.
    tf : also write the wheel odometry as ``cfg.frames.odom -> cfg.frames.base`` on
        :data:`TF_TOPIC`, one transform per frame, as a robot's driver does.

    Returns
    -------
    Path — ``path``.

    Raises
    ------
    DatasetError
        Bad metadata or extrinsics, or the bag cannot be written.
    """
    final = Path(path)
    meta_text = _dump_metadata(metadata, final) if metadata is not None else None
    ext = _check_extrinsics(extrinsics, cfg.frames.base, final)
    custom = extra = None
    if meta_text is not None:
        custom, extra = {_CUSTOM_KEY: meta_text}, {METADATA_FILE: meta_text}
    with mcap_writer(final, compression=compression, custom_data=custom, extra=extra) as writer:
        _write_frames(writer, frames, ext, cfg, total, progress, int(stamp_offset_ns), tf)
    return final


def connections(writer: Writer) -> Callable[..., Any]:
    """``conn(topic, msgtype, qos=())``: the writer's connection for a topic, added on
    first use (so topics without messages are not in the bag)."""
    ts = _ros2_typestore()
    conns: dict[tuple[str, str], Any] = {}

    def conn(topic: str, msgtype: str, qos=()):
        c = conns.get((topic, msgtype))
        if c is None:
            c = conns[topic, msgtype] = writer.add_connection(
                topic, msgtype, typestore=ts, offered_qos_profiles=list(qos)
            )
        return c

    return conn


def _write_frames(writer, frames, ext, cfg, total, progress, offset, tf) -> int:
    conn = connections(writer)
    every = max(1, total // 200) if total else 1
    odom_frame, base = cfg.frames.odom, cfg.frames.base
    n = 0
    for frame in frames:
        if n == 0 and ext:
            ns0 = ns_from_stamp(frame.stamp) + offset
            static = [transform_of(ns0, parent, child, m) for child, (parent, m) in ext.items()]
            writer.write(
                conn(cfg.topics.tf_static, TFMESSAGE, [TRANSIENT_LOCAL_QOS]),
                ns0,
                cdr_tf_message(static),
            )
        h = frame.scan_h
        ns = ns_from_stamp(h.stamp) + offset
        writer.write(conn(cfg.topics.scan_horizontal, LASERSCAN), ns, cdr_laserscan(h, ns))
        v = frame.scan_v
        if v is not None:
            ns = ns_from_stamp(v.stamp) + offset
            writer.write(conn(cfg.topics.scan_vertical, LASERSCAN), ns, cdr_laserscan(v, ns))
        o = frame.odom
        ns = ns_from_stamp(o.stamp) + offset
        writer.write(conn(cfg.topics.odom, ODOMETRY), ns, cdr_odometry(o, odom_frame, base, ns))
        if tf:
            writer.write(
                conn(TF_TOPIC, TFMESSAGE),
                ns,
                cdr_tf_message([planar_transform(ns, odom_frame, base, o.pose, o.z)]),
            )
        g = frame.truth
        if g is not None:
            ns = ns_from_stamp(g.stamp) + offset
            writer.write(
                conn(cfg.topics.ground_truth, ODOMETRY),
                ns,
                cdr_odometry(g, cfg.frames.world, base, ns),
            )
        n += 1
        if progress is not None and n % every == 0:
            progress(n)
    if progress is not None and n % every != 0:
        progress(n)
    return n


# --------------------------------------------------------------------------------------
# MCAP checksums
# --------------------------------------------------------------------------------------

# MCAP record opcodes and the fixed offsets of their CRC fields (after opcode + length).
_OP_CHUNK, _OP_DATA_END, _OP_FOOTER = 0x06, 0x0F, 0x02
_MAGIC = b"\x89MCAP0\r\n"
_REC_HEAD = struct.Struct("<BQ")
# A chunk: message_start_time, message_end_time, uncompressed_size, then its CRC.
_CHUNK_CRC_AT = 24
_FOOTER = struct.Struct("<QQI")  # summary_start, summary_offset_start, summary_crc


_DECOMPRESS: dict[bytes, Callable[[bytes], bytes]] = {
    b"": bytes,
    b"zstd": zstd.decompress,
    b"lz4": lz4_frame.decompress,
}


def write_mcap_crcs(path: str | os.PathLike) -> None:
    """Fill in the CRC32s an MCAP file written without them leaves 0: each chunk's (of
    its uncompressed records), the data section's and the summary's (MCAP spec).

    rosbags' writer has no option for them, and without them a damaged chunk reads
    as valid messages (a scan's beams turned to 0 or NaN); with them, rosbags' reader
    (and the MCAP tools) refuse it. A compressed chunk (zstd, lz4) is decompressed for
    its CRC, which covers the uncompressed records; a chunk of another compression keeps
    0 ("not available").
    """
    with open(path, "r+b") as fh:
        if fh.read(len(_MAGIC)) != _MAGIC:
            raise DatasetError(f"{path}: not an MCAP file.")
        data_crc = zlib.crc32(_MAGIC)
        while True:
            pos = fh.tell()
            head = fh.read(_REC_HEAD.size)
            if len(head) < _REC_HEAD.size:
                raise DatasetError(f"{path}: the MCAP file ends before its data end record.")
            op, length = _REC_HEAD.unpack(head)
            if op == _OP_DATA_END:
                fh.write(_U32.pack(data_crc))
                break
            body = bytearray(fh.read(length))
            if op == _OP_CHUNK:
                (clen,) = _U32.unpack_from(body, _CHUNK_CRC_AT + 4)
                compression = bytes(body[_CHUNK_CRC_AT + 8 : _CHUNK_CRC_AT + 8 + clen])
                start = _CHUNK_CRC_AT + 8 + clen + 8
                records = _DECOMPRESS.get(compression, lambda _: None)(body[start:])
                if records is not None:
                    _U32.pack_into(body, _CHUNK_CRC_AT, zlib.crc32(records))
                    fh.seek(pos + _REC_HEAD.size + _CHUNK_CRC_AT)
                    fh.write(body[_CHUNK_CRC_AT : _CHUNK_CRC_AT + 4])
                    fh.seek(pos + _REC_HEAD.size + length)
            data_crc = zlib.crc32(head + body, data_crc)
        end = fh.seek(0, os.SEEK_END)
        footer_at = end - len(_MAGIC) - _REC_HEAD.size - _FOOTER.size
        fh.seek(footer_at)
        op, _ = _REC_HEAD.unpack(fh.read(_REC_HEAD.size))
        summary_start, offsets_start, _ = _FOOTER.unpack(fh.read(_FOOTER.size))
        if op != _OP_FOOTER or not summary_start:
            return
        fh.seek(summary_start)
        summary = fh.read(footer_at + _REC_HEAD.size + 16 - summary_start)
        fh.seek(footer_at + _REC_HEAD.size + 16)
        fh.write(_U32.pack(zlib.crc32(summary)))


def check_mcap_summary(path: str | os.PathLike) -> None:
    """Raise :class:`DatasetError` when an MCAP file's summary (its index of chunks,
    channels and counts) does not match the CRC its footer gives; nothing when the
    footer gives none (0) or the file has no footer (rosbags says what is wrong then).

    The chunks' own CRCs are checked by rosbags' reader as it reads each chunk."""
    with open(path, "rb") as fh:
        end = fh.seek(0, os.SEEK_END)
        footer_at = end - len(_MAGIC) - _REC_HEAD.size - _FOOTER.size
        if footer_at < len(_MAGIC):
            return
        fh.seek(footer_at)
        op, length = _REC_HEAD.unpack(fh.read(_REC_HEAD.size))
        summary_start, _, crc = _FOOTER.unpack(fh.read(_FOOTER.size))
        if op != _OP_FOOTER or length != _FOOTER.size or not crc or not summary_start:
            return
        if summary_start > footer_at:
            raise DatasetError(f"{path}: the MCAP footer points past the end of the file.")
        fh.seek(summary_start)
        summary = fh.read(footer_at + _REC_HEAD.size + 16 - summary_start)
    if zlib.crc32(summary) != crc:
        raise DatasetError(
            f"{path}: the bag is corrupt: its summary (the index of its chunks) does not "
            "match its checksum; the file was damaged after it was written."
        )


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------


def _scan_from_cdr(raw: bytes | memoryview) -> Scan:
    """Fast path: a little-endian CDR LaserScan (the inverse of :func:`cdr_laserscan`)."""
    sec, nsec = _STAMP.unpack_from(raw, 4)
    (slen,) = _U32.unpack_from(raw, 12)
    frame_id = bytes(raw[16 : 16 + slen - 1]).decode("utf-8")
    rel = 12 + slen
    rel += -rel % 4
    amin, _amax, ainc, tinc, stime, rmin, rmax, n = _SCAN_FIELDS.unpack_from(raw, 4 + rel)
    start = 4 + rel + _SCAN_FIELDS.size
    ranges = np.frombuffer(raw, dtype="<f4", count=n, offset=start).astype(np.float32)
    return Scan(
        stamp=stamp_from_ns(sec * 1_000_000_000 + nsec),
        ranges=ranges,
        angle_min=amin,
        angle_increment=ainc,
        time_increment=tinc,
        scan_time=stime,
        range_min=rmin,
        range_max=rmax,
        frame_id=frame_id,
    )


def _f32(x) -> float:
    return float(np.float32(x))


def _scan_from_msg(msg) -> Scan:
    st = msg.header.stamp
    return Scan(
        stamp=stamp_from_ns(st.sec * 1_000_000_000 + st.nanosec),
        ranges=np.asarray(msg.ranges, dtype=np.float32).copy(),
        angle_min=_f32(msg.angle_min),
        angle_increment=_f32(msg.angle_increment),
        time_increment=_f32(msg.time_increment),
        scan_time=_f32(msg.scan_time),
        range_min=_f32(msg.range_min),
        range_max=_f32(msg.range_max),
        frame_id=msg.header.frame_id,
    )


_ODOM_BODY = struct.Struct("<85d")


def _odom_from_cdr(raw: bytes | memoryview) -> tuple[int, np.ndarray]:
    """Fast path: ``(stamp ns, (85,) float64 body)`` of a little-endian CDR Odometry."""
    sec, nsec = _STAMP.unpack_from(raw, 4)
    (slen,) = _U32.unpack_from(raw, 12)
    rel = 12 + slen
    rel += -rel % 4
    (clen,) = _U32.unpack_from(raw, 4 + rel)
    rel += 4 + clen
    rel += -rel % 8
    return sec * 1_000_000_000 + nsec, np.frombuffer(raw, "<f8", 85, 4 + rel)


def _odom_from_msg(msg) -> tuple[int, np.ndarray]:
    st = msg.header.stamp
    p, t = msg.pose, msg.twist
    body = np.zeros(85)
    body[:3] = (p.pose.position.x, p.pose.position.y, p.pose.position.z)
    o = p.pose.orientation
    body[3:7] = (o.x, o.y, o.z, o.w)
    body[7:43] = np.asarray(p.covariance, dtype=float).ravel()
    body[43:46] = (t.twist.linear.x, t.twist.linear.y, t.twist.linear.z)
    body[46:49] = (t.twist.angular.x, t.twist.angular.y, t.twist.angular.z)
    return st.sec * 1_000_000_000 + st.nanosec, body


# Imu body = 37 float64: orientation (4), its covariance (9), angular velocity (3), its
# covariance (9), linear acceleration (3), its covariance (9).
_IMU_BODY = 37
_GYRO = slice(13, 16)
_GYRO_COV = slice(16, 25)


def _imu_from_cdr(raw: bytes | memoryview) -> tuple[int, str, np.ndarray]:
    """Fast path: ``(stamp ns, frame_id, (37,) float64 body)`` of a little-endian CDR
    Imu."""
    sec, nsec = _STAMP.unpack_from(raw, 4)
    (slen,) = _U32.unpack_from(raw, 12)
    frame_id = bytes(raw[16 : 16 + slen - 1]).decode("utf-8")
    rel = 12 + slen
    rel += -rel % 8
    return sec * 1_000_000_000 + nsec, frame_id, np.frombuffer(raw, "<f8", _IMU_BODY, 4 + rel)


def _imu_from_msg(msg) -> tuple[int, str, np.ndarray]:
    st = msg.header.stamp
    body = np.zeros(_IMU_BODY)
    o, w = msg.orientation, msg.angular_velocity
    body[0:4] = (o.x, o.y, o.z, o.w)
    body[4:13] = np.asarray(msg.orientation_covariance, dtype=float).ravel()
    body[_GYRO] = (w.x, w.y, w.z)
    body[_GYRO_COV] = np.asarray(msg.angular_velocity_covariance, dtype=float).ravel()
    a = msg.linear_acceleration
    body[25:28] = (a.x, a.y, a.z)
    body[28:37] = np.asarray(msg.linear_acceleration_covariance, dtype=float).ravel()
    return st.sec * 1_000_000_000 + st.nanosec, msg.header.frame_id, body


def _yaw_rates(bodies: np.ndarray, base_r_imu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The base frame's yaw rate (rad/s) and its variance ((rad/s)^2) of each Imu body
    ``(m, 37)``: the angular velocity turned into the base frame (its z row), and the
    covariance likewise where the message gives the z variance (> 0), else
    :data:`DEFAULT_GYRO_RATE_VAR`."""
    r = np.asarray(base_r_imu, dtype=float)[2]
    rate = bodies[:, _GYRO] @ r
    cov = bodies[:, _GYRO_COV].reshape(-1, 3, 3)
    var = np.einsum("i,kij,j->k", r, cov, r)
    given = (cov[:, 2, 2] > 0) & np.isfinite(var) & (var > 0)
    return rate, np.where(given, var, DEFAULT_GYRO_RATE_VAR)


class _Track:
    """A pose stream (wheel odometry or ground truth), sampled at arbitrary stamps; with
    :meth:`with_gyro`, the wheels' with a gyro's heading."""

    def __init__(self, stamps_ns: list[int], bodies: list[np.ndarray]):
        order = np.argsort(np.asarray(stamps_ns, dtype=np.int64), kind="stable")
        b = np.array(bodies, dtype=float).reshape(-1, 85)[order]
        self.ns = np.asarray(stamps_ns, dtype=np.int64)[order]
        self.xy = b[:, 0:2]
        self.z = b[:, 2]
        self.yaw = yaw_from_quaternion(b[:, 3:7])
        self.cov = b[:, 7:43].reshape(-1, 6, 6)[:, _COV_IDX][:, :, _COV_IDX]
        self.twist = b[:, [43, 48]]
        self.heading_var: np.ndarray | None = None
        self.wheel_time = np.zeros(self.ns.size)

    @classmethod
    def still(cls, stamps_ns: np.ndarray) -> _Track:
        """A robot standing at the origin at each stamp (a gyro's stamps, without wheels)."""
        bodies = np.zeros((len(stamps_ns), 85))
        bodies[:, 6] = 1.0
        return cls(list(stamps_ns), bodies)

    def with_gyro(self, gyro: Gyro) -> tuple[_Track, int]:
        """This track with its heading from ``gyro`` (:func:`gyrodometry`; the pose
        covariance stays the wheels' own) and the number of steps where the gyro had no
        samples."""
        g = gyrodometry(self.ns, self.xy, self.yaw, self.twist[:, 1], gyro)
        out = object.__new__(_Track)
        out.__dict__.update(self.__dict__)
        out.xy, out.yaw = g.xy, g.yaw
        out.twist = np.column_stack([self.twist[:, 0], g.rate])
        out.heading_var, out.wheel_time = g.heading_var, g.wheel_time
        return out, g.uncovered

    def __len__(self) -> int:
        return self.ns.size

    def _gyro_at(self, i: int, j: int | None = None, f: float = 0.0) -> dict:
        """The gyro's fields of the sample at ``i`` (or ``f`` of the way to ``j``): both
        accumulate over time, so they interpolate linearly."""
        if self.heading_var is None:
            return {}
        j = i if j is None else j
        return {
            "heading_var": float((1 - f) * self.heading_var[i] + f * self.heading_var[j]),
            "wheel_time": float((1 - f) * self.wheel_time[i] + f * self.wheel_time[j]),
        }

    def sample(self, ns: int) -> OdomSample | None:
        """The sample at ``ns``: exact if a reading has that stamp, else interpolated
        between the bracketing readings; ``None`` outside the recorded span."""
        i = int(np.searchsorted(self.ns, ns, side="right")) - 1
        if i < 0:
            return None
        stamp = stamp_from_ns(ns)
        if self.ns[i] == ns:
            return OdomSample(
                stamp=stamp,
                pose=np.array([self.xy[i, 0], self.xy[i, 1], self.yaw[i]]),
                covariance=self.cov[i].copy(),
                twist=self.twist[i].copy(),
                z=float(self.z[i]),
                **self._gyro_at(i),
            )
        if i + 1 >= self.ns.size:
            return None
        j = i + 1
        f = (ns - int(self.ns[i])) / (int(self.ns[j]) - int(self.ns[i]))
        xy = self.xy[i] + f * (self.xy[j] - self.xy[i])
        yaw = wrap_angle(self.yaw[i] + f * wrap_angle(self.yaw[j] - self.yaw[i]))
        return OdomSample(
            stamp=stamp,
            pose=np.array([xy[0], xy[1], yaw]),
            # A convex combination of covariances stays a covariance.
            covariance=(1 - f) * self.cov[i] + f * self.cov[j],
            twist=(1 - f) * self.twist[i] + f * self.twist[j],
            z=float((1 - f) * self.z[i] + f * self.z[j]),
            **self._gyro_at(i, j, f),
        )


class _StandingStill:
    """The odometry of a scan-only bag: the origin at every stamp, not moving (scan
    matching alone tells the motion; :attr:`DatasetInfo.has_odometry` says so)."""

    def sample(self, ns: int) -> OdomSample:
        return OdomSample(stamp=stamp_from_ns(ns), pose=np.zeros(3))


def _rigid_inverse(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


class _TfTree:
    """Static transforms as tf2 keeps them: ``edges`` child -> (parent, parent_T_child)."""

    def __init__(self, edges: dict[str, tuple[str, np.ndarray]]):
        self.edges = edges

    def _up(self, node: str, stop: str | None = None) -> tuple[str, np.ndarray]:
        """Walk from ``node`` towards the root, to ``stop`` if it is on the way:
        ``(where the walk ended, that frame's T node)``."""
        m, seen = np.eye(4), set()
        while node in self.edges and node not in seen and node != stop:
            seen.add(node)
            parent, pm = self.edges[node]
            m = pm @ m
            node = parent
        return node, m

    def root(self, node: str) -> str:
        return self._up(node)[0]

    def all_to(self, base: str) -> dict[str, np.ndarray]:
        """``child -> base_T_child`` of every frame below ``base`` (a real robot's
        base -> mount -> laser chains, composed)."""
        out = {}
        for child in self.edges:
            end, m = self._up(child, base)
            if end == base:
                out[child] = m
        return out

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """``target_T_source``, through their common ancestor if ``target`` is not above
        ``source`` (a base frame that is a child of ``base_link``); None when the two are
        not linked."""
        end, m = self._up(source, target)
        if end == target:
            return m
        r_source, m_source = self._up(source)
        r_target, m_target = self._up(target)
        if r_source != r_target:
            return None
        return _rigid_inverse(m_target) @ m_source


def _matrix_from_quaternion(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n if n > 0 else 0.0
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    )


def _describe(exc: BaseException) -> str:
    text = str(exc)
    # One line: rosbags quotes YAML parser errors with their multi-line context.
    text = " ".join(text.split()).rstrip(".") or type(exc).__name__
    return text


def read_metadata(path: str | os.PathLike) -> dict | None:
    """The producer's metadata stored with a bag, or ``None`` if it has none.

    Looks for the ``pcslam.yaml`` sidecar in the bag folder (or next to a ``.mcap`` /
    ``.db3`` file inside one), then for ``custom_data["pcslam"]`` in ``metadata.yaml``.

    Raises
    ------
    DatasetError
        The path does not exist or the sidecar is not valid YAML.
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder.")
    folder = path if path.is_dir() else path.parent
    if not path.is_dir() and not (folder / "metadata.yaml").is_file():
        return None
    sidecar = folder / METADATA_FILE
    if sidecar.is_file():
        return _load_yaml_mapping(sidecar.read_text(encoding="utf-8"), sidecar)
    meta = folder / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))
            text = info["rosbag2_bagfile_information"]["custom_data"][_CUSTOM_KEY]
        except (yaml.YAMLError, UnicodeDecodeError, KeyError, TypeError):
            return None
        return _load_yaml_mapping(text, meta)
    return None


def _load_yaml_mapping(text: str, where: Path) -> dict:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise DatasetError(f"{where}: metadata is not valid YAML ({yaml_problem(exc)}).") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise DatasetError(f"{where}: metadata should be a mapping, got {type(data).__name__}.")
    return data


class BagDataset:
    """A ROS 1 or ROS 2 bag with LaserScan + Odometry topics, as a :class:`Dataset`.

    Opening reads the bag's summary and ``/tf_static``; :meth:`frames` streams the scans.

    Parameters
    ----------
    path : a ROS 2 bag folder, a ``.mcap`` / ``.db3`` file or a ROS 1 ``.bag`` file.
    cfg : topic and frame names (``dataset.*`` in the config).

    Attributes
    ----------
    skipped : dict[str, int] — scans the last complete :meth:`frames` pass dropped, by
        reason (``scan_outside_odometry``, ``scan_stamp_not_after``,
        ``vertical_unpaired``).
    reordered : int — horizontal scans that pass put back in stamp order.

    Raises
    ------
    DatasetError
        The path does not exist; the file is not a bag, or truncated or corrupt (an MCAP
        file's summary checksum is checked on opening); the bag is
        empty; the horizontal-scan or odometry topic is missing (the message lists the
        LaserScan and Odometry topics the bag has); the IMU topic named is missing, not
        an Imu or gives no angular velocity (the message lists the Imu topics).
    """

    def __init__(self, path: str | os.PathLike, cfg: DatasetConfig | None = None):
        self.path = Path(path)
        self.cfg = cfg if cfg is not None else DatasetConfig()
        if not self.path.exists():
            raise DatasetError(f"{self.path}: no such file or folder.")
        self.skipped: dict[str, int] = {}
        self.reordered = 0
        mcaps = [self.path] if self.path.is_file() else sorted(self.path.glob("*.mcap"))
        for mcap in mcaps:
            if mcap.suffix.lower() == ".mcap":
                try:
                    check_mcap_summary(mcap)
                except OSError as exc:
                    raise DatasetError(f"{mcap}: cannot read ({exc.strerror or exc}).") from None
        with self._reader() as reader:
            self._info = self._summarize(reader)

    # -- opening -----------------------------------------------------------------------

    @contextlib.contextmanager
    def _reader(self) -> Iterator[AnyReader]:
        try:
            reader = AnyReader([self.path])
            reader.open()
        except FileNotFoundError as exc:
            raise DatasetError(f"{self.path}: not a readable bag ({_describe(exc)}).") from None
        except _READ_ERRORS as exc:
            raise DatasetError(
                f"{self.path}: not a readable bag, or truncated or corrupt ({_describe(exc)})."
            ) from None
        except MemoryError:
            raise DatasetError(_OUT_OF_MEMORY.format(path=self.path)) from None
        try:
            yield reader
        except _READ_ERRORS as exc:
            raise DatasetError(
                f"{self.path}: the bag is truncated or corrupt ({_describe(exc)})."
            ) from None
        except MemoryError:
            raise DatasetError(_OUT_OF_MEMORY.format(path=self.path)) from None
        finally:
            with contextlib.suppress(Exception):
                reader.close()

    def _summarize(self, reader: AnyReader) -> DatasetInfo:
        cfg = self.cfg
        topics = reader.topics
        types = {name: (t.msgtype or "?") for name, t in topics.items()}
        counts = {name: int(t.msgcount) for name, t in topics.items()}
        if reader.message_count == 0:
            raise DatasetError(f"{self.path}: the bag is empty (no messages).")
        self._check_topic(cfg.topics.scan_horizontal, LASERSCAN, "scan_horizontal", types, counts)
        # A bag with no odometry at all is a scan-only recording (scan matching gives the
        # motion); one with odometry under other names is a misnamed topic.
        odometry = [t for t, m in types.items() if m == ODOMETRY and t != cfg.topics.ground_truth]
        self._has_odom = cfg.topics.odom in types or bool(odometry)
        if self._has_odom:
            self._check_topic(cfg.topics.odom, ODOMETRY, "odom", types, counts)
        self._has_vertical = types.get(cfg.topics.scan_vertical) == LASERSCAN and bool(
            counts.get(cfg.topics.scan_vertical)
        )
        self._has_truth = types.get(cfg.topics.ground_truth) == ODOMETRY and bool(
            counts.get(cfg.topics.ground_truth)
        )
        others = sorted(
            t
            for t, m in types.items()
            if m == LASERSCAN and t != cfg.topics.scan_horizontal and counts.get(t)
        )
        if not self._has_vertical and others:
            log.warning(
                "%s: no scans on %s (dataset.topics.scan_vertical), so the map is the "
                "horizontal scanner's alone; the bag has LaserScan topics %s too: if one is "
                "a vertical scanner, name it with --vertical-topic.",
                self.path,
                cfg.topics.scan_vertical,
                ", ".join(others),
            )
        scan_frames = {"horizontal": self._first_scan_frame(reader, cfg.topics.scan_horizontal)}
        if self._has_vertical:
            scan_frames["vertical"] = self._first_scan_frame(reader, cfg.topics.scan_vertical)
        tree = _TfTree(self._read_tf_static(reader, types))
        extrinsics = self._mounts(tree, scan_frames)
        if self._has_odom:
            self._check_odometry_frame(reader, tree)
        # base_R_imu of the gyro whose yaw rate turns the odometry (None: the wheels').
        self._gyro_r = self._check_imu(reader, types, counts, tree, extrinsics)
        start_ns, end_ns = reader.start_time, reader.end_time - 1
        try:
            metadata = read_metadata(self.path)
        except DatasetError:
            metadata = None
        is2 = getattr(reader, "is2", True)
        return DatasetInfo(
            path=self.path,
            format="rosbag2" if is2 else "rosbag1",
            topics=types,
            counts=counts,
            start=stamp_from_ns(start_ns),
            end=stamp_from_ns(end_ns),
            duration=stamp_from_ns(end_ns - start_ns),
            n_scans=counts[cfg.topics.scan_horizontal],
            has_truth=self._has_truth,
            has_vertical=self._has_vertical,
            extrinsics=extrinsics,
            metadata=metadata,
            has_odometry=self._has_odom,
            scan_frames=scan_frames,
            gyro=cfg.topics.imu if self._gyro_r is not None else None,
        )

    def _check_topic(self, topic, msgtype, key, types, counts, *, missing=None, have=None):
        """The topic is in the bag, of ``msgtype``, with messages; else a DatasetError
        saying so (``missing``: the whole message when it is not there) and what the bag
        has (``have``; by default its LaserScan and Odometry topics)."""
        if topic not in types:
            raise DatasetError(
                missing or self._missing(topic, f"dataset.topics.{key}", types, counts)
            )
        have = self._available(types, counts) if have is None else have
        if types[topic] != msgtype:
            raise DatasetError(
                f"{self.path}: topic {topic} has type {types[topic]}, expected {msgtype}. {have}"
            )
        if counts[topic] == 0:
            raise DatasetError(f"{self.path}: the bag has no messages on {topic}.")

    @staticmethod
    def _listing(types: dict[str, str], counts: dict[str, int], msgtype: str) -> str:
        names = [f"{t} ({counts[t]} msgs)" for t, m in sorted(types.items()) if m == msgtype]
        return ", ".join(names) if names else "none"

    def _available(self, types: dict[str, str], counts: dict[str, int]) -> str:
        return (
            f"The bag has LaserScan topics: {self._listing(types, counts, LASERSCAN)}; "
            f"Odometry topics: {self._listing(types, counts, ODOMETRY)}."
        )

    def _check_imu(self, reader, types, counts, tree: _TfTree, extrinsics) -> np.ndarray | None:
        """``base_R_imu`` of the IMU on ``dataset.topics.imu`` (its mount looked up by its
        messages' ``frame_id``, as the scans' are, and added to ``extrinsics``); None when
        no IMU topic is named (an Imu topic the bag has anyway is said, not guessed)."""
        topic = self.cfg.topics.imu
        if not topic:
            unused = [t for t, m in sorted(types.items()) if m == IMU and counts.get(t)]
            if unused:
                log.warning(
                    "%s: the bag has Imu topics (%s), not used: the odometry's heading is "
                    "the wheels'. To take it from the gyro, name the topic with --imu-topic "
                    "%s (dataset.topics.imu).",
                    self.path,
                    self._listing(types, counts, IMU),
                    unused[0],
                )
            return None
        imus = f"The bag has Imu topics: {self._listing(types, counts, IMU)}."
        missing = f"{self.path}: no topic {topic} (--imu-topic, dataset.topics.imu). {imus}"
        self._check_topic(topic, IMU, "imu", types, counts, missing=missing, have=imus)
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            _, frame, body = self._decode_imu(reader, conn, raw)
            break
        if body[_GYRO_COV][0] == -1:
            raise DatasetError(
                f"{self.path}: the Imu messages on {topic} carry no angular velocity "
                "(angular_velocity_covariance[0] is -1, sensor_msgs' 'no estimate'), so "
                "there is no gyro to take the heading from; drop --imu-topic."
            )
        what = f"the IMU messages on {topic}"
        assumed = (
            "the IMU is taken to be aligned with the base (its z up), so a turned or "
            "upside-down mount turns the heading wrong"
        )
        return self._mount(tree, extrinsics, frame, what, assumed)[:3, :3]

    def _missing(self, topic, key, types, counts) -> str:
        return (
            f"{self.path}: no topic {topic} (config key {key}). "
            f"{self._available(types, counts)} Name the bag's topics with --scan-topic / "
            "--odom-topic (dataset.topics.scan_horizontal / dataset.topics.odom in a "
            "config file)."
        )

    def _first_scan_frame(self, reader: AnyReader, topic: str) -> str:
        """The frame id of the first scan on ``topic`` (where its mount is looked up)."""
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            return self._decode_scan(reader, conn, raw)[1].frame_id
        return ""

    def _read_tf_static(
        self, reader: AnyReader, types: dict[str, str]
    ) -> dict[str, tuple[str, np.ndarray]]:
        """``child -> (parent, parent_T_child)`` of every transform on the static topic
        (a later one for a child replaces an earlier one, as in tf2)."""
        topic = self.cfg.topics.tf_static
        if types.get(topic) != TFMESSAGE:
            return {}
        edges: dict[str, tuple[str, np.ndarray]] = {}
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            for tf in msg.transforms:
                tr, rot = tf.transform.translation, tf.transform.rotation
                m = np.eye(4)
                m[:3, :3] = _matrix_from_quaternion((rot.x, rot.y, rot.z, rot.w))
                m[:3, 3] = (tr.x, tr.y, tr.z)
                edges[tf.child_frame_id.lstrip("/")] = (tf.header.frame_id.lstrip("/"), m)
        return edges

    def _mounts(self, tree: _TfTree, scan_frames: dict[str, str]) -> dict[str, np.ndarray]:
        """``frame -> base_T_frame`` of every frame the static transforms link to the base
        frame, and of each scanner's frame (looked up by the scans' own ``frame_id``).

        A scanner whose frame the transforms link elsewhere is an error (the base frame
        is misnamed); one whose frame they do not name at all is taken to sit at the base
        origin, with a warning.
        """
        cfg = self.cfg
        out = tree.all_to(cfg.frames.base.lstrip("/"))
        topics = {"horizontal": cfg.topics.scan_horizontal, "vertical": cfg.topics.scan_vertical}
        assumed = (
            "the laser is taken to sit at the base origin, facing forward, so the map is "
            "off by its real mount"
        )
        for role, frame in scan_frames.items():
            self._mount(tree, out, frame, f"the scans on {topics[role]}", assumed)
        return out

    def _mount(self, tree: _TfTree, out: dict, frame: str, what: str, assumed: str) -> np.ndarray:
        """``base_T_frame`` of the sensor frame ``frame`` of ``what`` (added to ``out``):
        an error when the transforms link it elsewhere than the base frame, the identity
        with a warning (saying what is ``assumed``) when they do not name it at all."""
        cfg = self.cfg
        base = cfg.frames.base.lstrip("/")
        key = frame.lstrip("/")
        m = out.get(key)
        if m is None:
            m = tree.lookup(base, key)
        if m is None and key in tree.edges:
            raise DatasetError(
                f"{self.path}: {what} are in frame {frame!r}, which "
                f"{cfg.topics.tf_static} links to {tree.root(key)!r}, not to the base "
                f"frame {base!r} (dataset.frames.base). Name the robot's base frame with "
                f"--base-frame (e.g. --base-frame {tree.root(key)})."
            )
        if m is None:
            known = ", ".join(sorted(tree.edges)) or "none"
            log.warning(
                "%s: no transform from the base frame %s to frame %r of %s in %s (frames "
                "there: %s); %s. Record the mount in %s (a robot's robot_state_publisher "
                "does), or name the base frame with --base-frame.",
                self.path,
                base,
                frame,
                what,
                cfg.topics.tf_static,
                known,
                assumed,
                cfg.topics.tf_static,
            )
            m = np.eye(4)
        out[key] = out[frame] = m
        return m

    def _check_odometry_frame(self, reader: AnyReader, tree: _TfTree) -> None:
        """Warn when the odometry is of another frame than the base the mounts are
        relative to (unless the transforms say the two coincide)."""
        cfg = self.cfg
        conns = [c for c in reader.connections if c.topic == cfg.topics.odom]
        child = None
        for conn, _, raw in reader.messages(connections=conns):
            child = reader.deserialize(raw, conn.msgtype).child_frame_id.lstrip("/")
            break
        base = cfg.frames.base.lstrip("/")
        if not child or child == base:
            return
        m = tree.lookup(base, child)
        if m is not None and np.allclose(m, np.eye(4), atol=1e-9):
            return
        log.warning(
            "%s: the odometry on %s is of frame %r, but the laser mounts are taken relative "
            "to the base frame %r (dataset.frames.base)%s; pass --base-frame %s so the "
            "mounts and the odometry describe the same frame.",
            self.path,
            cfg.topics.odom,
            child,
            base,
            " and the two differ" if m is not None else "",
            child,
        )

    # -- the protocol --------------------------------------------------------------------

    @property
    def info(self) -> DatasetInfo:
        """Counts per topic, time span, topics, has_truth / has_vertical, extrinsics,
        metadata."""
        return self._info

    def __repr__(self) -> str:
        return f"BagDataset({str(self.path)!r}, {self._info.n_scans} scans)"

    def frames(self) -> Iterator[Frame]:
        """Yield time-ordered frames, one per horizontal scan.

        ``odom`` (and ``truth``) is the reading at the scan stamp: the exact sample when
        the stamps coincide, otherwise x, y and the wrapped yaw (and covariance, twist, z)
        interpolated linearly between the bracketing readings. Scans outside the span of
        the odometry, and scans stamped at or before the frame before (the filter needs
        increasing stamps), are dropped; outside the span of ground truth, ``truth`` is
        None. ``scan_v`` is the unused vertical scan nearest to the horizontal one within
        half a scan period (``scan_time``, or the mean horizontal interval), else None.
        Scans that arrive after a later-stamped one are put back in stamp order within
        that window. A pass that reaches the end leaves its counts in :attr:`skipped` and
        :attr:`reordered`, and logs a warning with each count. With an IMU
        (:attr:`DatasetInfo.gyro`) the odometry's heading is the gyro's
        (:mod:`pcslam.datasets.gyro`; without wheels, at the origin over the gyro's
        span), and ``odom.heading_var`` / ``odom.wheel_time`` carry its noise.

        Raises
        ------
        DatasetError
            The bag turns out to be corrupt while reading (with chunk CRCs, as the bags
            :func:`write_bag` writes carry them: any damaged chunk); the IMU has fewer
            than two usable samples.
        """
        cfg = self.cfg
        with self._reader() as reader:
            odom = self._odometry(reader)
            truth = self._read_track(reader, cfg.topics.ground_truth) if self._has_truth else None
            topics = {cfg.topics.scan_horizontal}
            if self._has_vertical:
                topics.add(cfg.topics.scan_vertical)
            conns = [c for c in reader.connections if c.topic in topics]
            n = max(self._info.n_scans - 1, 1)
            fallback_half = max(int(ns_from_stamp(self._info.duration) / n) // 2, 1)

            pending: list[tuple[int, int, Scan]] = []  # (stamp ns, seq, scan), sorted
            vbuf: deque[tuple[int, Scan]] = deque()
            latest_v = None
            seq = 0
            counts = {"scan_reordered": 0}
            last = [None]  # stamp (ns) of the last frame yielded

            def settle(h_ns, h, half):
                if last[0] is not None and h_ns <= last[0]:
                    counts["scan_stamp_not_after"] = counts.get("scan_stamp_not_after", 0) + 1
                    return None
                frame = self._frame(h, h_ns, half, vbuf, odom, truth, counts)
                if frame is not None:
                    last[0] = h_ns
                return frame

            for conn, _, raw in reader.messages(connections=conns):
                # The stamp as the message's integer ns: seconds of a real date in a
                # float do not round-trip to the nanosecond the odometry is stamped at.
                ns, scan = self._decode_scan(reader, conn, raw)
                if conn.topic == cfg.topics.scan_horizontal:
                    if pending and ns < pending[-1][0]:
                        counts["scan_reordered"] += 1
                    bisect.insort(pending, (ns, seq, scan))
                    seq += 1
                else:
                    vbuf.append((ns, scan))
                    latest_v = ns if latest_v is None else max(latest_v, ns)
                # A horizontal scan is settled once vertical scans beyond its pairing
                # window have arrived (or there is no vertical scanner).
                while pending:
                    h_ns, _, h = pending[0]
                    half = self._half(h, fallback_half)
                    if self._has_vertical and (latest_v is None or latest_v <= h_ns + half):
                        break
                    pending.pop(0)
                    frame = settle(h_ns, h, half)
                    if frame is not None:
                        yield frame
            for h_ns, _, h in pending:
                frame = settle(h_ns, h, self._half(h, fallback_half))
                if frame is not None:
                    yield frame
            if vbuf:
                counts["vertical_unpaired"] = counts.get("vertical_unpaired", 0) + len(vbuf)
        self._report(counts)

    def _report(self, counts: dict[str, int]) -> None:
        """Keep a finished pass's counts (:attr:`skipped`, :attr:`reordered`) and say them."""
        self.reordered = counts.pop("scan_reordered")
        self.skipped = {k: v for k, v in sorted(counts.items()) if v}
        n = self._info.n_scans
        what = {
            "scan_outside_odometry": f"of {n} scans outside the odometry's time span",
            "scan_stamp_not_after": f"of {n} scans stamped at or before the scan before",
            "vertical_unpaired": "vertical scans with no horizontal scan within half a period",
        }
        for reason, count in self.skipped.items():
            log.warning("%s: dropped %d %s (%s)", self.path, count, what[reason], reason)
        if self.reordered:
            log.warning(
                "%s: %d of %d scans arrived after a later-stamped one and were put back "
                "in stamp order",
                self.path,
                self.reordered,
                n,
            )

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    # -- helpers -------------------------------------------------------------------------

    @staticmethod
    def _half(scan: Scan, fallback_ns: int) -> int:
        return ns_from_stamp(scan.scan_time) // 2 if scan.scan_time > 0 else fallback_ns

    @staticmethod
    def _frame(h, h_ns, half, vbuf, odom, truth, counts) -> Frame | None:
        while vbuf and vbuf[0][0] < h_ns - half:
            vbuf.popleft()
            counts["vertical_unpaired"] = counts.get("vertical_unpaired", 0) + 1
        best, best_dt = None, None
        for k, (v_ns, _) in enumerate(vbuf):
            dt = abs(v_ns - h_ns)
            if dt <= half and (best_dt is None or dt < best_dt):
                best, best_dt = k, dt
        scan_v = None
        if best is not None:
            scan_v = vbuf[best][1]
            del vbuf[best]
        o = odom.sample(h_ns)
        if o is None:
            counts["scan_outside_odometry"] = counts.get("scan_outside_odometry", 0) + 1
            return None
        g = truth.sample(h_ns) if truth is not None else None
        return Frame(stamp=h.stamp, scan_h=h, scan_v=scan_v, odom=o, truth=g)

    @staticmethod
    def _fast(reader: AnyReader, raw) -> bool:
        return getattr(reader, "is2", True) and bytes(raw[:2]) == b"\x00\x01"

    def _decode_scan(self, reader: AnyReader, conn, raw) -> tuple[int, Scan]:
        """``(header stamp in ns, scan)`` of a LaserScan message."""
        if self._fast(reader, raw):
            sec, nsec = _STAMP.unpack_from(raw, 4)
            return sec * 1_000_000_000 + nsec, _scan_from_cdr(raw)
        msg = reader.deserialize(raw, conn.msgtype)
        st = msg.header.stamp
        return st.sec * 1_000_000_000 + st.nanosec, _scan_from_msg(msg)

    def _decode_imu(self, reader: AnyReader, conn, raw) -> tuple[int, str, np.ndarray]:
        """``(header stamp in ns, frame_id, (37,) body)`` of an Imu message."""
        if self._fast(reader, raw):
            return _imu_from_cdr(raw)
        return _imu_from_msg(reader.deserialize(raw, conn.msgtype))

    def _read_gyro(self, reader: AnyReader) -> Gyro:
        """The yaw rates of the IMU on ``dataset.topics.imu``, in the base frame."""
        topic = self.cfg.topics.imu
        conns = [c for c in reader.connections if c.topic == topic]
        stamps, bodies = [], []
        for conn, _, raw in reader.messages(connections=conns):
            ns, _, body = self._decode_imu(reader, conn, raw)
            stamps.append(ns)
            bodies.append(body)
        rate, var = _yaw_rates(np.array(bodies).reshape(-1, _IMU_BODY), self._gyro_r)
        gyro = Gyro.of(stamps, rate, var)
        if gyro.ns.size < 2:
            raise DatasetError(
                f"{self.path}: the IMU on {topic} has {gyro.ns.size} usable gyro sample(s) "
                "(finite, one per stamp); the heading needs at least two. Drop --imu-topic."
            )
        return gyro

    def _odometry(self, reader: AnyReader):
        """What the frames' ``odom`` is sampled from: the wheels, with the gyro's heading
        where an IMU is named (without wheels, the gyro's heading at the origin), or,
        with neither, the origin standing still."""
        cfg = self.cfg
        track = self._read_track(reader, cfg.topics.odom) if self._has_odom else None
        if self._gyro_r is None:
            return track if track is not None else _StandingStill()
        gyro = self._read_gyro(reader)
        base = track if track is not None else _Track.still(gyro.ns)
        out, uncovered = base.with_gyro(gyro)
        if uncovered:
            span = (int(base.ns[-1]) - int(base.ns[0])) / 1e9
            log.warning(
                "%s: the gyro on %s has no samples over %d of %d %s steps (%.3g s of %.3g s: "
                "before its first sample, after its last, or in gaps of more than %g sample "
                "periods); there the heading is %s.",
                self.path,
                cfg.topics.imu,
                uncovered,
                len(base) - 1,
                "odometry" if track is not None else "gyro",
                float(out.wheel_time[-1]),
                span,
                GAP_PERIODS,
                "the wheels'" if track is not None else "held (there are no wheels)",
            )
        return out

    def _read_track(self, reader: AnyReader, topic: str) -> _Track:
        conns = [c for c in reader.connections if c.topic == topic]
        stamps, bodies = [], []
        for conn, _, raw in reader.messages(connections=conns):
            if self._fast(reader, raw):
                ns, body = _odom_from_cdr(raw)
            else:
                ns, body = _odom_from_msg(reader.deserialize(raw, conn.msgtype))
            stamps.append(ns)
            bodies.append(body)
        return _Track(stamps, bodies)
