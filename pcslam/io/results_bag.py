"""``results.mcap``: a run's estimate as ROS 2 messages, for Foxglove, RViz or ``ros2 bag play``.

One MCAP file (rosbag2's storage, zstd-compressed chunks with their CRCs, the rosbag2
metadata inside), in the run's time, the frames ROS's REP 105 names:

- ``/tf``: ``map -> odom`` at every frame (the estimate composed with the inverse of the
  odometry it was driven by) and ``odom -> base`` (that odometry), so ``map -> base`` is
  the estimated pose; ``/tf_static``: ``base -> laser`` (the mounts the run used);
- ``/path`` (``nav_msgs/msg/Path``, in ``map``): the estimated trajectory, every pose
  stamped as in ``trajectory.tum``; ``/path/<poses>`` the poses that placed the map when
  those are others (``mapping.poses``); one message each, at the last frame;
- ``/map`` (``nav_msgs/msg/OccupancyGrid``): the occupancy grid as ``map_server`` would
  publish ``map.pgm`` (100 occupied, 0 free, -1 unknown), latched;
- ``/cloud`` (``sensor_msgs/msg/PointCloud2``, ``x y z`` float32): the registered cloud
  thinned for a viewer (to ``experimental.recording.cloud_voxel``, by default the
  meshing voxel; the full cloud is ``cloud.laz``) in chunks of
  :data:`CLOUD_CHUNK` points in the order the scans first saw them, each stamped at the
  last frame it holds, so a player's decay time shows the map growing;
- ``/landmarks`` (``visualization_msgs/msg/MarkerArray``): the wall lines as far as they
  were seen with their 95 % bands (the offset of the line along its normal, at both
  ends), the pillars with their 95 % covariance ellipses.

Everything is in the one ``map`` frame of the estimate: the map, the cloud and the
landmarks sit where ``/tf`` puts the robot.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from pcslam.geometry.se2 import compose, inverse
from pcslam.types import ns_from_stamp

__all__ = ["CLOUD_CHUNK", "MAP_FRAME", "TOPICS", "cloud_voxel", "write_results_bag"]

#: The frame of the estimate (REP 105's ``map``).
MAP_FRAME = "map"
#: Points per ``PointCloud2`` message: small enough for a player to stream, large enough
#: that a few hundred messages hold a building.
CLOUD_CHUNK = 100_000
#: The topics by role.
TOPICS = {
    "path": "/path",
    "map": "/map",
    "cloud": "/cloud",
    "landmarks": "/landmarks",
}
# 95 % of a 2-D Gaussian lies within this many standard deviations (chi-square, 2 dof:
# -2 ln 0.05), of a 1-D one within 1.96.
_K2 = math.sqrt(-2.0 * math.log(0.05))
_K1 = 1.959963984540054

PATH = "nav_msgs/msg/Path"
GRID = "nav_msgs/msg/OccupancyGrid"
CLOUD = "sensor_msgs/msg/PointCloud2"
MARKERS = "visualization_msgs/msg/MarkerArray"


def cloud_voxel(cfg) -> float:
    """The voxel /cloud is thinned to, m: ``experimental.recording.cloud_voxel``, or the
    meshing voxel when that is None."""
    voxel = cfg.experimental.recording.cloud_voxel
    return float(cfg.meshing.voxel_size if voxel is None else voxel)


def write_results_bag(
    path: str | os.PathLike,
    slam,
    cfg,
    extrinsics: dict[str, np.ndarray],
    *,
    maps=None,
) -> Path:
    """Write a run's results as ``path`` (a ``.mcap`` file), atomically.

    Parameters
    ----------
    path : the file to write (replaced if it exists).
    slam : SlamResult — the estimate (stamps, poses, odometry, z, landmarks, sightings).
    cfg : PcslamConfig — frame names (``dataset.frames``), the laser frames, the grid's
        thresholds, ``experimental.recording`` (compression, the cloud's voxel).
    extrinsics : sensor frame -> (4, 4) ``base_T_sensor`` (the dataset's).
    maps : MapProducts or None — the map stage's products (``pcslam slam`` has none):
        the grid, the cloud and the poses that placed them.

    Returns
    -------
    Path — ``path``.

    Raises
    ------
    DatasetError — the file cannot be written.
    """
    from pcslam.datasets.rosbag import (
        TF_TOPIC,
        TFMESSAGE,
        TRANSIENT_LOCAL_QOS,
        cdr_tf_message,
        connections,
        mcap_writer,
        planar_transform,
        transform_of,
    )

    final = Path(path)
    stamps = np.asarray(slam.stamps, dtype=float)
    ns = np.array([ns_from_stamp(t) for t in stamps], dtype=np.int64)
    frames = cfg.dataset.frames
    ts = _typestore()
    with mcap_writer(
        final, folder=False, compression=cfg.experimental.recording.compression
    ) as writer:
        conn = connections(writer)
        if len(ns) == 0:
            return final
        end = int(ns[-1])
        if extrinsics:
            static = [
                transform_of(int(ns[0]), frames.base, child, np.asarray(m, dtype=float))
                for child, m in sorted(extrinsics.items())
                if child and not child.startswith("/")
            ]
            writer.write(
                conn(cfg.dataset.topics.tf_static, TFMESSAGE, [TRANSIENT_LOCAL_QOS]),
                int(ns[0]),
                cdr_tf_message(static),
            )
        # map_T_odom = map_T_base (the estimate) * inverse(odom_T_base) (the odometry).
        map_odom = compose(slam.poses, inverse(slam.odometry))
        tf = conn(TF_TOPIC, TFMESSAGE)
        for k, t in enumerate(ns):
            t = int(t)
            message = cdr_tf_message(
                [
                    planar_transform(t, MAP_FRAME, frames.odom, map_odom[k]),
                    planar_transform(t, frames.odom, frames.base, slam.odometry[k], slam.z[k]),
                ]
            )
            writer.write(tf, t, message)
        if maps is not None:
            cloud = maps.cloud
            if len(cloud):
                cloud = cloud.voxel_down(cloud_voxel(cfg))
            for stamp, part in _cloud_messages(ts, cloud, ns):
                writer.write(conn(TOPICS["cloud"], CLOUD), stamp, part)
            grid = _grid_message(ts, maps.occupancy, end, cfg)
            writer.write(conn(TOPICS["map"], GRID, [TRANSIENT_LOCAL_QOS]), end, grid)
        writer.write(
            conn(TOPICS["path"], PATH), end, _path_message(ts, ns, slam.poses, slam.z, end)
        )
        if maps is not None and maps.choice != "online":
            topic = f"{TOPICS['path']}/{maps.choice}"
            writer.write(conn(topic, PATH), end, _path_message(ts, ns, maps.poses, slam.z, end))
        height = _laser_height(cfg, extrinsics) + (float(slam.z[-1]) if len(slam.z) else 0.0)
        markers = _landmark_markers(ts, slam, cfg, extrinsics, end, height)
        writer.write(conn(TOPICS["landmarks"], MARKERS), end, markers)
    return final


# --------------------------------------------------------------------------------------
# messages
# --------------------------------------------------------------------------------------


def _typestore():
    from pcslam.datasets.rosbag import _ros2_typestore

    return _ros2_typestore()


def _header(ts, ns: int, frame_id: str = MAP_FRAME):
    t = ts.types
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
    )


def _pose(ts, x: float, y: float, z: float, yaw: float):
    t = ts.types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z)),
        orientation=t["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(0.5 * float(yaw)), w=math.cos(0.5 * float(yaw))
        ),
    )


def _path_message(ts, ns: np.ndarray, poses: np.ndarray, z: np.ndarray, end: int) -> bytes:
    t = ts.types
    stamped = [
        t["geometry_msgs/msg/PoseStamped"](
            header=_header(ts, int(ns[k])), pose=_pose(ts, *poses[k, :2], z[k], poses[k, 2])
        )
        for k in range(len(ns))
    ]
    msg = t[PATH](header=_header(ts, end), poses=stamped)
    return bytes(ts.serialize_cdr(msg, PATH))


def _cloud_messages(ts, cloud, ns: np.ndarray):
    """``(log time ns, serialized PointCloud2)`` of the cloud in chunks, in the order of
    the frame that first saw each point."""
    t = ts.types
    field = t["sensor_msgs/msg/PointField"]
    fields = [
        field(name=name, offset=4 * i, datatype=field.FLOAT32, count=1)
        for i, name in enumerate("xyz")
    ]
    order = np.argsort(cloud.frame, kind="stable")
    points = np.ascontiguousarray(cloud.points[order], dtype="<f4")
    first = np.clip(cloud.frame[order], 0, max(len(ns) - 1, 0))
    for start in range(0, len(points), CLOUD_CHUNK):
        part = points[start : start + CLOUD_CHUNK]
        stamp = int(ns[first[start : start + CLOUD_CHUNK].max()])
        msg = t[CLOUD](
            header=_header(ts, stamp),
            height=1,
            width=len(part),
            fields=fields,
            is_bigendian=False,
            point_step=12,
            row_step=12 * len(part),
            data=np.frombuffer(part.tobytes(), dtype=np.uint8),
            is_dense=True,
        )
        yield stamp, bytes(ts.serialize_cdr(msg, CLOUD))


def grid_cells(grid, cfg) -> np.ndarray:
    """An occupancy grid's cells as ``nav_msgs/msg/OccupancyGrid`` data, row 0 the lowest
    y: 100 occupied, 0 free, -1 unknown, by the thresholds ``map.pgm`` is drawn with."""
    from pcslam.io.rosmap import FREE, OCCUPIED, ros_map_image

    g = cfg.experimental.mapping
    img = ros_map_image(grid, occupied_thresh=g.occupied_thresh, free_thresh=g.free_thresh)
    cells = np.full(img.shape, -1, dtype=np.int8)
    cells[img == OCCUPIED] = 100
    cells[img == FREE] = 0
    return cells[::-1].ravel()


def _grid_message(ts, grid, ns: int, cfg) -> bytes:
    t = ts.types
    h, w = grid.shape
    ox, oy, oyaw = (float(v) for v in grid.origin)
    sec, nsec = divmod(int(ns), 1_000_000_000)
    info = t["nav_msgs/msg/MapMetaData"](
        map_load_time=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
        resolution=float(grid.resolution),
        width=w,
        height=h,
        origin=_pose(ts, ox, oy, 0.0, oyaw),
    )
    msg = t[GRID](header=_header(ts, ns), info=info, data=grid_cells(grid, cfg))
    return bytes(ts.serialize_cdr(msg, GRID))


def _laser_height(cfg, extrinsics: dict[str, np.ndarray]) -> float:
    m = extrinsics.get(cfg.lasers.horizontal.frame_id)
    return float(np.asarray(m)[2, 3]) if m is not None else 0.0


_LINE = (0.12, 0.47, 0.71, 1.0)
_POINT = (1.0, 0.5, 0.05, 1.0)
_SIGMA = (0.84, 0.15, 0.16, 0.5)


def _landmark_markers(ts, slam, cfg, extrinsics, ns: int, height: float) -> bytes:
    """The landmark map as markers: a DELETEALL, then per line its seen stretches and
    their 95 % band, per point a pillar and its 95 % ellipse (ids: the landmarks')."""
    from pcslam.slam.result import landmark_geometry

    mk = _Markers(ts, ns, height)
    # Replayed, the array replaces whatever markers an earlier one left.
    out = [dataclasses.replace(mk.marker("", 0, mk.m.ARROW), action=mk.m.DELETEALL)]
    for lm in slam.landmarks:
        if lm["type"] == "point":
            out += mk.pillar(lm)
            continue
        segs, _ = landmark_geometry(dataclasses.replace(slam, landmarks=[lm]), extrinsics, cfg)
        if len(segs):
            out += mk.wall(lm, segs)
    msg = ts.types[MARKERS](markers=out)
    return bytes(ts.serialize_cdr(msg, MARKERS))


class _Markers:
    """visualization_msgs/Marker builders for one MarkerArray at stamp ``ns``, drawn at
    ``height`` above the map plane."""

    def __init__(self, ts, ns: int, height: float) -> None:
        self.ts, self.ns, self.height = ts, ns, height
        self.t = ts.types
        self.m = self.t["visualization_msgs/msg/Marker"]

    def marker(self, ns_name: str, lm_id: int, kind: int, **kw) -> Any:
        t, ts, ns = self.t, self.ts, self.ns
        scale = kw.pop("scale", (1.0, 1.0, 1.0))
        color = kw.pop("color", _LINE)
        return self.m(
            header=_header(ts, ns),
            ns=ns_name,
            id=int(lm_id),
            type=kind,
            action=self.m.ADD,
            pose=kw.pop("pose", _pose(ts, 0.0, 0.0, 0.0, 0.0)),
            scale=t["geometry_msgs/msg/Vector3"](x=scale[0], y=scale[1], z=scale[2]),
            color=t["std_msgs/msg/ColorRGBA"](r=color[0], g=color[1], b=color[2], a=color[3]),
            lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            frame_locked=False,
            points=kw.pop("points", []),
            colors=[],
            texture_resource="",
            texture=t["sensor_msgs/msg/CompressedImage"](
                header=_header(ts, ns), format="", data=np.zeros(0, dtype=np.uint8)
            ),
            uv_coordinates=[],
            text="",
            mesh_resource="",
            mesh_file=t["visualization_msgs/msg/MeshFile"](
                filename="", data=np.zeros(0, dtype=np.uint8)
            ),
            mesh_use_embedded_materials=False,
        )

    def pt(self, xy) -> Any:
        return self.t["geometry_msgs/msg/Point"](x=float(xy[0]), y=float(xy[1]), z=self.height)

    def pillar(self, lm) -> list:
        """A pillar and its 95 % ellipse."""
        lm_id, cov = int(lm["id"]), np.asarray(lm["covariance"], dtype=float)
        x, y = lm["params"]["x"], lm["params"]["y"]
        h = self.height
        vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
        a, b = (_K2 * math.sqrt(max(v, 0.0)) for v in vals[::-1])
        yaw = math.atan2(vecs[1, -1], vecs[0, -1])
        return [
            self.marker(
                "pillars",
                lm_id,
                self.m.CYLINDER,
                pose=_pose(self.ts, x, y, 0.5 * h, 0.0),
                scale=(0.1, 0.1, max(h, 0.1)),
                color=_POINT,
            ),
            self.marker(
                "pillar_ellipses",
                lm_id,
                self.m.CYLINDER,
                pose=_pose(self.ts, x, y, h, yaw),
                scale=(max(2 * a, 1e-4), max(2 * b, 1e-4), 0.005),
                color=_SIGMA,
            ),
        ]

    def wall(self, lm, segs) -> list:
        """A wall's seen stretches ``segs`` and their 95 % band."""
        lm_id, cov = int(lm["id"]), np.asarray(lm["covariance"], dtype=float)
        # The line n(alpha) . p = rho moved by (d rho, d alpha) shifts along its normal by
        # d rho - s d alpha at the point s along d = dn/d alpha from its foot: a variance
        # of J C J^T with J = (1, -s), so the band widens away from the foot.
        rho, alpha = lm["params"]["rho"], lm["params"]["alpha"]
        n = np.array([math.cos(alpha), math.sin(alpha)])
        d = np.array([-n[1], n[0]])
        band = []
        for sign in (1.0, -1.0):
            for a_end, b_end in segs:
                ends = []
                for p in (a_end, b_end):
                    s = float(np.dot(p, d))
                    jac = np.array([1.0, -s])
                    sigma = math.sqrt(max(float(jac @ cov @ jac), 0.0))
                    ends.append(rho * n + s * d + sign * _K1 * sigma * n)
                band += [self.pt(ends[0]), self.pt(ends[1])]
        points = [self.pt(p) for seg in segs for p in seg]
        return [
            self.marker("walls", lm_id, self.m.LINE_LIST, scale=(0.03, 0.0, 0.0), points=points),
            self.marker(
                "wall_bands",
                lm_id,
                self.m.LINE_LIST,
                scale=(0.01, 0.0, 0.0),
                points=band,
                color=_SIGMA,
            ),
        ]
