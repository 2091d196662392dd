#!/usr/bin/env python3
"""Scan-to-mesh: a bag with LaserScan + Odometry in, a surface mesh out. No ground truth.

EKF-SLAM on the bag's horizontal scans and wheel odometry, a second pass against the final
landmark map, the vertical (and horizontal) scans placed by those poses into a registered
cloud, and the configured surface reconstruction (TSDF by default) written to the mesh
file. The cloud and the trajectory can be written too.

Topic names, the meshing method and every other setting come from a pcslam config
(`pcslam config dump -o my.yaml`, edit the `dataset:` section for your topic names).

Examples
--------
    python scripts/scan_to_mesh.py run.mcap -o mesh.ply
    python scripts/scan_to_mesh.py my_robot.bag -o site.glb --cloud site.las -c my.yaml
    python scripts/scan_to_mesh.py run.mcap -o mesh.ply --method poisson --voxel 0.03
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from pcslam import PcslamError
from pcslam.cli import _setup_logging, progress_bars
from pcslam.config import load_config, override
from pcslam.datasets import open_dataset
from pcslam.io.atomic import check_target
from pcslam.io.cloud import write_registered_cloud
from pcslam.io.mesh import write_mesh
from pcslam.io.trajectory import write_tum
from pcslam.pipeline import build_map, build_mesh, for_dataset, slam_frames


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__[__doc__.index("Examples") :],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("dataset", type=Path, help="bag (ROS 2 folder/.mcap/.db3, ROS 1 .bag)")
    ap.add_argument("-o", "--output", type=Path, required=True, help="mesh: .ply .obj .glb .stl")
    ap.add_argument("--cloud", type=Path, help="also write the cloud: .ply .pcd .las .laz")
    ap.add_argument("--trajectory", type=Path, help="also write the poses used (TUM)")
    ap.add_argument("--method", help="poisson | ball_pivoting | alpha | tsdf")
    ap.add_argument("--voxel", type=float, help="meshing voxel size, m")
    ap.add_argument("-c", "--config", type=Path, help="pcslam YAML config")
    ap.add_argument("--seed", type=int, help="seed of every random draw")
    args = ap.parse_args(argv)
    _setup_logging(logging.WARNING)  # (a missing laser mount is a warning: it must be seen)
    try:
        if not args.dataset.exists():
            raise PcslamError(f"{args.dataset}: dataset not found.")
        for target in (args.output, args.cloud, args.trajectory):  # before the work
            if target is not None:
                check_target(target, kind="file", what="scan_to_mesh")
        cfg = load_config(args.config)
        meshing = {}
        if args.method:
            meshing["method"] = args.method
        if args.voxel:
            meshing["voxel_size"] = args.voxel
        sections = {"meshing": meshing} if meshing else {}
        if args.seed is not None:
            sections["top"] = {"seed": args.seed}
        cfg = override(cfg, **sections) if sections else cfg
        with progress_bars() as cb:
            ds = open_dataset(args.dataset, cfg.dataset, seed=cfg.seed)
            cfg = for_dataset(cfg, ds)  # the lasers' frames as the bag names them
            if not ds.info.has_vertical:
                raise PcslamError(
                    f"{args.dataset}: no vertical scanner topic "
                    f"({cfg.dataset.topics.scan_vertical!r}); a surface needs it. Set "
                    "dataset.topics.scan_vertical in the config."
                )
            slam = slam_frames(
                cfg, ds.frames(), ds.info.extrinsics, total=ds.info.n_scans, progress=cb
            )
            maps = build_map(cfg, ds, slam, progress=cb)  # no world: nothing scored
            mesh = build_mesh(cfg, maps.cloud, cb)
        write_mesh(args.output, mesh.vertices, mesh.triangles)
        if args.cloud:
            write_registered_cloud(args.cloud, maps.cloud)
        if args.trajectory:
            write_tum(args.trajectory, slam.stamps, maps.poses, slam.z)
    except PcslamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(
        f"{len(slam.stamps)} frames, {len(maps.cloud)} cloud points ({maps.choice} poses), "
        f"{mesh.n_triangles} triangles ({mesh.info['method']}, {mesh.info['seconds']:.1f} s) "
        f"-> {args.output}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
