"""Plain helpers shared by the tests: tiny worlds built in memory, the SLAM settings.

Test modules import these (``from helpers import ...``); fixtures live in conftest.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from pcslam.worlds.world import World

#: Real data beside the checkout (absent on a user's fresh clone: tests skip).
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

ROOM = (10.0, 6.0, 3.0)  # x, y, z extent of the analytic room, centred on x, y; floor at 0


def box_room_mesh(size=ROOM) -> trimesh.Trimesh:
    """A closed box seen from inside: faces wound so normals point into the room."""
    room = trimesh.creation.box(size)
    room.apply_translation((0.0, 0.0, size[2] / 2))
    room.invert()
    return room


#: The box room's closed rectangular route (from the start at (-3, -1.5)).
ROOM_ROUTE = np.array([[3.0, -1.5], [3.0, 1.5], [-3.0, 1.5], [-3.0, -1.5]])


def box_room_world(route=ROOM_ROUTE) -> World:
    """10 x 6 x 3 m empty room, floor at z = 0, starting at (-3, -1.5) along ``route``."""
    return World(
        name="box_room",
        mesh=box_room_mesh(),
        start=np.array([-3.0, -1.5, 0.0]),
        route=np.asarray(route, dtype=float),
        source={"generator": "test_box_room"},
    )


def slam_settings(changes: dict | None = None, **sections):
    """The SLAM stage's settings (``auto`` resolved) of the default config with these
    changes (dotted keys or sections, as :func:`pcslam.config.override` takes them)."""
    from pcslam.config import PcslamConfig, SlamSettings, override

    return SlamSettings.resolve(override(PcslamConfig(), changes or {}, **sections))


#: Coarser than the defaults, so a whole `pcslam run` takes seconds; a test that needs
#: other formats adds its own ``export:`` line.
LIGHT = """
mapping: {voxel_size: 0.05}
meshing: {voxel_size: 0.06}
experimental: {evaluation: {samples: 5000, view_triangles: 2000}}
"""


# ---------------------------------------------------------------------- robots' bags


def truth_tum(sim, cfg, path: Path) -> Path:
    """A simulated run's true path as a TUM file in its bag's time."""
    from pcslam.io import write_tum
    from pcslam.pipeline import recorded_stamps

    n = len(sim.frames)
    stamps = recorded_stamps(sim.stamps, cfg)
    return write_tum(path, stamps, sim.trajectory.poses[:n], sim.base_z[:n])


def robot_bag(sim, cfg, path: Path, scan_frames: tuple[str, str], extrinsics, dataset) -> Path:
    """A simulated run recorded as another robot's driver records it: the horizontal and
    vertical scans in the frames ``scan_frames``, the mounts ``extrinsics`` (child ->
    (parent, 4x4)) in /tf_static, the topics of ``dataset`` (a DatasetConfig), no truth;
    stamped from the run's configured start time."""
    import dataclasses

    from pcslam.datasets import rosbag

    def renamed(f):
        return dataclasses.replace(
            f,
            scan_h=dataclasses.replace(f.scan_h, frame_id=scan_frames[0]),
            scan_v=dataclasses.replace(f.scan_v, frame_id=scan_frames[1]),
            truth=None,
        )

    return rosbag.write_bag(
        path,
        [renamed(f) for f in sim.frames],
        extrinsics=extrinsics,
        cfg=dataset,
        stamp_offset_ns=bag_offset_ns(cfg),
    )


def bag_offset_ns(cfg) -> int:
    """The ns a recorded bag's stamps start at (``experimental.recording.start_time``)."""
    return cfg.experimental.recording.start_time * 1_000_000_000


def rewrite_bag(src: Path, dst: Path, *, drop=(), add=(), frames: int | None = None) -> Path:
    """``src``'s messages as another recorder writes them: without the topics ``drop``,
    with ``add`` (``(ns, topic, msgtype, CDR bytes)``) in time order and, with ``frames``,
    only the messages up to the ``frames``-th scan on ``/scan`` (``/tf_static`` whole)."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    from pcslam.datasets import rosbag

    ts = rosbag._ros2_typestore()
    with AnyReader([src]) as reader, Writer(dst, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        msgs = [(t, c.topic, c.msgtype, bytes(raw)) for c, t, raw in reader.messages()]
        scans = [t for t, topic, _, _ in msgs if topic == "/scan"]
        stop = scans[frames - 1] if frames else None
        msgs += list(add)
        conns = {}
        for t, topic, msgtype, raw in sorted(msgs, key=lambda m: m[0]):
            if topic in drop or (stop is not None and t > stop and topic != "/tf_static"):
                continue
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], t, raw)
    return dst
