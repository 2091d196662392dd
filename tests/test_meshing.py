"""Surface reconstruction of synthetic scans of a box room, and the mesh clean-up."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from helpers import box_room_mesh

from pcslam import PcslamError
from pcslam.config import MeshingConfig, SurfaceConfig
from pcslam.evaluation.mesh import sample_surface
from pcslam.meshing import METHODS, Mesher, SurfaceMesh, method_options, reconstruct
from pcslam.meshing.cleanup import (
    clean_mesh,
    edge_report,
    orient_towards_origins,
    remove_non_manifold_edges,
)
from pcslam.meshing.normals import estimate_normals
from pcslam.meshing.simplify import cloud_scatter, first_collapse_planes
from pcslam.meshing.tsdf import integrate
from pcslam.scoring import mesh_metrics, point_mesh_distance

SIZE = (4.0, 3.0, 2.5)
LO = np.array([-2.0, -1.5, 0.0])
HI = LO + SIZE
ORIGINS = [(-1.0, -0.5, 1.0), (1.0, 0.5, 1.3), (0.0, 0.0, 0.8)]


def scan_room(origin, n, *, noise=0.004, seed=0, half_space=False):
    """Beams from ``origin`` in random directions to the inside of the room.

    Returns noisy echoes, their origins and the noise-free hits.
    """
    rng = np.random.default_rng(seed)
    o = np.asarray(origin, dtype=float)
    d = rng.normal(size=(n, 3))
    if half_space:
        d[:, 0] = np.abs(d[:, 0])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore"):
        t = np.where(d > 0, (HI - o) / d, (LO - o) / d).min(axis=1)
    truth = o + d * t[:, None]
    noisy = o + d * (t + rng.normal(0.0, noise, n))[:, None]
    return noisy, np.tile(o, (n, 1)), truth


@pytest.fixture(scope="module")
def room_scans():
    parts = [scan_room(o, 8000, seed=i) for i, o in enumerate(ORIGINS)]
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))


@pytest.fixture(scope="module")
def room():
    return box_room_mesh(SIZE)


def _inward_normal(points):
    # Normal of the nearest wall of the room, pointing into the room.
    gaps = np.concatenate([points - LO, HI - points], axis=1)
    k = np.argmin(np.abs(gaps), axis=1)
    n = np.zeros((len(points), 3))
    n[np.arange(len(points)), k % 3] = np.where(k < 3, 1.0, -1.0)
    return n


OPTIONS = {
    "tsdf": {"voxel_size": 0.08},
    "poisson": {"voxel_size": 0.1},
    "ball_pivoting": {"voxel_size": 0.08},
}


@pytest.mark.parametrize("method", sorted(OPTIONS))
def test_method_rebuilds_the_room_facing_the_sensors(method, room_scans, room):
    points, origins, truth = room_scans
    if method != "tsdf":
        # Every other beam is plenty for the point-interpolating methods (and quicker).
        points, origins = points[::2], origins[::2]
    mesh = reconstruct(points, origins, method=method, **OPTIONS[method])
    assert isinstance(mesh, SurfaceMesh)
    assert mesh.vertices.dtype == np.float64 and mesh.triangles.dtype == np.int64
    d = point_mesh_distance(mesh.vertices, room.vertices, room.faces)
    assert np.quantile(d, 0.95) < 0.03
    m = mesh_metrics(
        mesh.vertices, mesh.triangles, room.vertices, room.faces, truth, n_samples=20000
    )
    assert m["accuracy_mean_m"] < 0.02
    assert m["fscore@5cm"] > 0.9
    assert m["fscore@10cm"] > 0.95
    # Normals point into the room, toward the scanners.
    centroid = mesh.vertices[mesh.triangles].mean(axis=1)
    facing = np.einsum("ij,ij->i", mesh.face_normals, _inward_normal(centroid))
    assert np.mean(facing > 0.5) > 0.95
    assert mesh.info["method"] == method and mesh.info["edge_manifold"]


def test_alpha_shape_runs_and_lies_on_the_surface(room_scans, room):
    points, origins, _ = room_scans
    mesh = reconstruct(points, origins, method="alpha", voxel_size=0.08)
    d = point_mesh_distance(mesh.vertices, room.vertices, room.faces)
    assert np.quantile(d, 0.95) < 0.03
    assert "edge_manifold" in mesh.info


def test_tsdf_makes_no_surface_where_no_beam_went(room):
    points, origins, _ = scan_room((0.0, 0.0, 1.2), 30000, half_space=True, seed=7)
    mesh = reconstruct(points, origins, method="tsdf", voxel_size=0.06)
    # Beams only went toward +x: the -x wall was never seen, and nothing is made there.
    assert mesh.vertices[:, 0].min() > -0.3
    assert mesh.vertices[:, 0].max() > 1.9  # the +x wall is there


def test_tsdf_signs_and_weights():
    points, origins, _ = scan_room((0.0, 0.0, 1.2), 20000, noise=0.0, seed=1)
    vol = integrate(points, origins, None, voxel_size=0.05, truncation=0.15)
    c = vol.centres()
    inside = np.all((c > LO) & (c < HI), axis=1)
    # Voxel centres in the room (the sensor side) are positive, those behind walls negative.
    assert np.all(vol.sdf[inside & (vol.sdf < 0)] > -0.05)
    assert np.all(vol.sdf[~inside] <= 0.05)
    assert np.all(vol.weight > 0) and np.all(np.abs(vol.sdf) <= 0.15 + 1e-6)


@pytest.mark.parametrize("simplify", [False, True])
def test_reconstruction_is_deterministic(room_scans, simplify):
    points, origins, _ = room_scans
    a = reconstruct(points, origins, method="tsdf", voxel_size=0.08, simplify=simplify)
    b = reconstruct(points, origins, method="tsdf", voxel_size=0.08, simplify=simplify)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.triangles, b.triangles)


def test_cleanup_removes_small_detached_piece_and_junk():
    big = trimesh.creation.icosphere(3)  # 1280 triangles
    tiny = trimesh.creation.icosphere(0, radius=0.05)  # 20 triangles
    tiny.apply_translation((5.0, 0.0, 0.0))
    v = np.vstack([big.vertices, tiny.vertices, [[9.0, 9.0, 9.0]]])  # + a loose vertex
    nb = len(big.vertices)
    t = np.vstack(
        [
            big.faces,
            tiny.faces + nb,
            big.faces[:3],  # duplicates
            big.faces[:2, ::-1],  # duplicates, other winding
            [[0, 0, 1]],  # degenerate
        ]
    )
    cv, ct, normals, report = clean_mesh(v, t, min_component_triangles=50)
    assert len(ct) == len(big.faces)
    assert len(cv) == len(big.vertices)
    assert report["small_components_removed"] == 1
    assert report["duplicates_removed"] == 5
    assert report["degenerate_removed"] == 1
    assert report["unreferenced_vertices_removed"] == len(tiny.vertices) + 1
    assert report["components"] == 1 and report["watertight"] and report["oriented"]
    assert normals.shape == cv.shape
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)


def test_non_manifold_edge_keeps_the_two_largest():
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -2, 0], [0.5, 0, 0.3]], float)
    t = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])  # three triangles on edge 0-1
    assert not edge_report(t)["edge_manifold"]
    kept = remove_non_manifold_edges(v, t)
    np.testing.assert_array_equal(kept, t[:2])  # the 0.3-high one is the smallest
    assert edge_report(kept)["edge_manifold"]


def test_orientation_follows_the_sensor():
    sphere = trimesh.creation.icosphere(2)
    inside = np.zeros((len(sphere.vertices), 3))  # seen from the centre
    t, flipped = orient_towards_origins(sphere.vertices, sphere.faces, sphere.vertices, inside)
    assert flipped == len(sphere.faces)  # outward winding all turned inward
    np.testing.assert_array_equal(t, sphere.faces[:, ::-1])
    assert edge_report(t)["oriented"]


def test_facade_errors_and_config(room_scans):
    points, origins, _ = room_scans
    with pytest.raises(PcslamError, match="unknown meshing method"):
        reconstruct(points, origins, method="marching_squares")
    with pytest.raises(PcslamError, match="origins must match"):
        reconstruct(points, origins[:10], method="tsdf")
    with pytest.raises(PcslamError, match="bad option"):
        reconstruct(points, origins, method="tsdf", depth=3)
    mesher = Mesher(MeshingConfig(), SurfaceConfig())
    assert mesher.method in METHODS
    assert set(METHODS) == {"poisson", "ball_pivoting", "alpha", "tsdf"}


@pytest.mark.parametrize("method", ["poisson", "ball_pivoting", "alpha", "tsdf"])
def test_config_options_reach_the_method(method, room_scans):
    cfg = MeshingConfig(method=method, voxel_size=0.1)
    surface = SurfaceConfig(alpha_voxel_size=0.1)
    opts = method_options(cfg, surface)
    assert opts["voxel_size"] == 0.1
    mesher = Mesher(cfg, surface)
    assert mesher.method == method and mesher.options == opts
    if method == "tsdf":
        points, origins, _ = room_scans
        mesh = mesher(points, origins)
        assert mesh.info["voxel_size_m"] == 0.1 and mesh.info["method"] == "tsdf"
        assert mesh.info["simplify"]["input_triangles"] > mesh.n_triangles  # on by default
        full = Mesher(cfg, SurfaceConfig(alpha_voxel_size=0.1, simplify=False))(points, origins)
        assert "simplify" not in full.info
        assert full.n_triangles == mesh.info["simplify"]["input_triangles"]


def test_grid_normals_face_the_sensor(room_scans):
    points, origins, _ = room_scans
    n = estimate_normals(points, origins, cell=0.25)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.all(np.einsum("ij,ij->i", n, origins - points) >= 0)
    # Away from the room's edges the fit is the wall's own normal.
    gaps = np.abs(np.concatenate([points - LO, HI - points], axis=1))
    inner = np.sort(gaps, axis=1)[:, 1] > 0.3
    agree = np.einsum("ij,ij->i", n[inner], _inward_normal(points[inner]))
    assert np.mean(agree > 0.99) > 0.95


def test_sampled_sphere_poisson_normals_point_to_origin():
    # Points on a sphere seen from its centre: Poisson's normals face inward.
    pts = sample_surface(*_sphere(), 8000, seed=3)
    origins = np.zeros_like(pts)
    mesh = reconstruct(pts, origins, method="poisson", voxel_size=0.08)
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(r - 1.0).max() < 0.03
    centroid = mesh.vertices[mesh.triangles].mean(axis=1)
    assert np.mean(np.einsum("ij,ij->i", mesh.face_normals, -centroid) > 0) > 0.99


def _sphere():
    s = trimesh.creation.icosphere(4)
    return np.asarray(s.vertices), np.asarray(s.faces)


@pytest.mark.parametrize("spread", [50, 10**12])
def test_key_grouping_matches_unique(spread):
    # Dense keys (a voxel-ordered chunk) take the bincount path, sparse ones np.unique:
    # both must give np.unique's groups and bit-identical sums.
    from pcslam.meshing._keys import group, group_sums

    rng = np.random.default_rng(spread % 97)
    keys = rng.integers(0, spread, 20_000) + 7
    w = rng.normal(size=keys.size)
    uniq, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
    g_uniq, g_inv, g_counts = group(keys)
    np.testing.assert_array_equal(g_uniq, uniq)
    np.testing.assert_array_equal(g_inv, inv.ravel())
    np.testing.assert_array_equal(g_counts, counts)
    s_uniq, s_w = group_sums(keys, w)
    np.testing.assert_array_equal(s_uniq, uniq)
    np.testing.assert_array_equal(s_w, np.bincount(inv.ravel(), w))


@pytest.fixture(scope="module")
def closed_room():
    # Beams enough for every wall cube to be seen whole: a closed mesh of six planes.
    parts = [scan_room(o, 20000, seed=10 + i) for i, o in enumerate(ORIGINS)]
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(2))


def test_simplified_mesh_stays_within_the_cloud_scatter_of_the_full_one(closed_room):
    points, origins = closed_room
    full = reconstruct(points, origins, method="tsdf", voxel_size=0.1)
    simple = reconstruct(points, origins, method="tsdf", voxel_size=0.1, simplify=True)
    info = simple.info["simplify"]
    bound = info["scatter_rms_m"]
    assert 0.0 < bound < 0.1 and info["input_triangles"] == full.n_triangles
    assert simple.n_triangles < full.n_triangles / 3  # planes need far fewer triangles
    # Each surface, sampled, against the other (Open3D's distance query): within the bound.
    for a, b in ((simple, full), (full, simple)):
        samples = sample_surface(a.vertices, a.triangles, 20000, seed=1)
        d = point_mesh_distance(samples, b.vertices, b.triangles)
        assert np.sqrt(np.mean(d**2)) <= bound
        assert np.quantile(d, 0.99) <= bound
    assert simple.info["edge_manifold"] and simple.info["oriented"]
    centroid = simple.vertices[simple.triangles].mean(axis=1)
    facing = np.einsum("ij,ij->i", simple.face_normals, _inward_normal(centroid))
    assert np.mean(facing > 0.5) > 0.95


def test_cloud_scatter_keeps_the_points_the_surface_was_fitted_through():
    floor = (
        np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], float),
        [[0, 1, 2], [0, 2, 3]],
    )
    rng = np.random.default_rng(4)
    xy = rng.uniform(-4, 4, (1100, 2))
    z = np.r_[np.tile([0.005, -0.005], 500), np.full(50, 0.03), np.full(50, 1.0)]
    scatter = cloud_scatter(*floor, np.c_[xy, z], reach=0.04)
    # The 1 m points lie beyond the voxel (no surface was made for them); the 3 cm ones
    # beyond three robust sigmas of the 5 mm scatter.
    assert scatter["rms_m"] == pytest.approx(0.005, rel=1e-5)
    assert scatter["near"] == pytest.approx(1050 / 1100)
    assert scatter["clipped"] == pytest.approx(50 / 1050)


def test_first_collapse_counts_both_ends_planes():
    # A grid of quads cut along one diagonal: each inner vertex has six triangles, so an
    # inner edge's first collapse sums twelve planes.
    k = 12
    i, j = np.meshgrid(np.arange(k - 1), np.arange(k - 1), indexing="ij")
    a = (i * k + j).ravel()
    quads = np.c_[a, a + k, a + k + 1, a + 1]
    triangles = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    assert first_collapse_planes(triangles, k * k) == 12
