"""Meshing: time and quality of every reconstruction method on one office cloud.

The cloud is the office route's registered cloud (both scanners, voxel-reduced as the
mapping stage does, >= 1 M points); the reference for completeness is the same beams'
noise-free hits on the world mesh (``pcslam.mapping.truth_hits``), accuracy is measured
against the world mesh itself. Prints one row per method: seconds, accuracy (mean and
median), completeness@5cm, F@5cm, F@10cm, Chamfer-L1, triangles, edge-manifold. Each
method runs with the meshing sections' defaults (``MeshingConfig``, ``SurfaceConfig``);
wall time depends on what else the machine runs, CPU time (all threads) less so.

    python scripts/bench/meshing.py [--methods tsdf poisson ...] [--poses truth|slam]
        [--cache /tmp/office_cloud.npz] [--voxel 0.03] [--samples 200000]

``--poses truth`` (default) places the scans by the true path so that the table compares
the methods alone; ``--poses slam`` runs EKF-SLAM first and uses its path, which is what
a run delivers. A cache file keeps the cloud between invocations.

The TSDF is the default: it meets every surface target (accuracy <= 3 cm,
completeness@5cm >= 0.9, F@5cm and F@10cm >= 0.9) at a fraction of Poisson's CPU time
(docs/benchmarks.md has the figures).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

METHODS = ["tsdf", "poisson", "ball_pivoting", "alpha"]


def make_cloud(poses: str, seed: int):
    """Simulate the office route; return (points, origins, observed, world V, world F)."""
    from pcslam.config import PcslamConfig, override
    from pcslam.mapping import register_scans, truth_hits
    from pcslam.pipeline import simulate_world, slam_frames

    cfg = override(PcslamConfig(), top={"seed": seed})
    t0 = time.perf_counter()
    sim = simulate_world(cfg)
    print(f"simulated {len(sim.frames)} frames in {time.perf_counter() - t0:.1f} s")
    stamps = np.asarray(sim.stamps, dtype=float)
    truth = np.array([f.truth.pose for f in sim.frames])
    z = np.array([f.truth.z for f in sim.frames])
    if poses == "slam":
        t0 = time.perf_counter()
        est = slam_frames(cfg, sim.frames, sim.extrinsics, world=sim.world).poses
        print(f"EKF-SLAM in {time.perf_counter() - t0:.1f} s")
    else:
        est = truth
    t0 = time.perf_counter()
    cloud = register_scans(
        sim.frames,
        est,
        stamps,
        sim.extrinsics,
        z=z,
        horizontal=cfg.experimental.mapping.horizontal,
        voxel_size=cfg.mapping.voxel_size,
    )
    observed = truth_hits(
        sim.world,
        truth,
        stamps,
        sim.frames,
        sim.extrinsics,
        z=z,
        horizontal=cfg.experimental.mapping.horizontal,
        echoes_only=True,
        voxel_size=cfg.mapping.voxel_size,
    )
    print(
        f"registered {len(cloud)} points, {len(observed)} observed-surface points "
        f"({cfg.mapping.voxel_size} m voxels) in {time.perf_counter() - t0:.1f} s"
    )
    mesh = sim.world.mesh
    return (
        cloud.points,
        cloud.origins,
        observed.points,
        np.asarray(mesh.vertices, dtype=float),
        np.asarray(mesh.faces, dtype=np.int64),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=METHODS)
    parser.add_argument("--poses", choices=["truth", "slam"], default="truth")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", type=Path, default=None, help="npz to keep the cloud in")
    parser.add_argument("--voxel", type=float, default=None, help="voxel_size for every method")
    parser.add_argument("--samples", type=int, default=200_000, help="evaluation samples")
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra method option (repeatable), e.g. --option min_weight=0.5",
    )
    parser.add_argument("--out", type=Path, default=None, help="write each mesh here (.ply)")
    args = parser.parse_args()

    if args.cache is not None and args.cache.is_file():
        data = np.load(args.cache)
        points, origins, observed = data["points"], data["origins"], data["observed"]
        wv, wf = data["world_vertices"], data["world_triangles"]
        print(f"cloud from {args.cache}: {len(points)} points")
    else:
        points, origins, observed, wv, wf = make_cloud(args.poses, args.seed)
        if args.cache is not None:
            np.savez(
                args.cache,
                points=points,
                origins=origins,
                observed=observed,
                world_vertices=wv,
                world_triangles=wf,
            )

    from pcslam.config import MeshingConfig, SurfaceConfig
    from pcslam.meshing import method_options, reconstruct
    from pcslam.scoring import MeshDistance, mesh_metrics

    extra = {}
    for item in args.option:
        key, _, value = item.partition("=")
        extra[key] = None if value == "None" else float(value) if "." in value else int(value)

    defaults, surface = MeshingConfig(), SurfaceConfig()
    MeshDistance(wv, wf)  # warm the imports out of the first timing
    header = (
        f"{'method':14s} {'wall s':>7s} {'cpu s':>6s} {'acc mean':>9s} {'acc med':>8s} "
        f"{'comp@5':>7s} {'F@5cm':>6s} {'F@10cm':>6s} {'chamfer':>8s} {'triangles':>10s} "
        f"{'manifold':>8s}"
    )
    print(f"\n{len(points)} points; accuracy/Chamfer in cm\n{header}\n{'-' * len(header)}")
    for method in args.methods:
        # The options a run would use: the meshing section's defaults.
        opts = method_options(defaults, surface, method)
        if args.voxel is not None:
            opts["voxel_size"] = args.voxel
        opts.update(extra)
        t0, c0 = time.perf_counter(), time.process_time()
        mesh = reconstruct(
            points,
            origins,
            method=method,
            min_component_triangles=defaults.min_component_triangles,
            **opts,
        )
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        m = mesh_metrics(mesh.vertices, mesh.triangles, wv, wf, observed, n_samples=args.samples)
        print(
            f"{method:14s} {seconds:7.1f} {cpu:6.1f} {100 * m['accuracy_mean_m']:9.2f} "
            f"{100 * m['accuracy_median_m']:8.2f} {m['completeness@5cm']:7.3f} "
            f"{m['fscore@5cm']:6.3f} {m['fscore@10cm']:6.3f} {100 * m['chamfer_l1_m']:8.2f} "
            f"{mesh.n_triangles:10d} {str(mesh.info['edge_manifold']):>8s}",
            flush=True,
        )
        if args.out is not None:
            from pcslam.io.mesh import write_mesh

            write_mesh(args.out / f"office_{method}.ply", mesh.vertices, mesh.triangles)


if __name__ == "__main__":
    main()
