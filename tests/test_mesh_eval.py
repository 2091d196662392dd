"""Exact point-to-mesh distances and the surface scores (accuracy, completeness, F)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pcslam import PcslamError
from pcslam.evaluation.mesh import (
    TriangleIndex,
    closest_point_on_triangles,
    cloud_metrics,
    mesh_metrics,
    point_mesh_distance,
    sample_surface,
    thin_points,
)
from tests.conftest import box_room_mesh

TRI = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])


@pytest.mark.parametrize(
    ("query", "closest"),
    [
        ((0.5, 0.5, 1.0), (0.5, 0.5, 0.0)),  # face
        ((0.5, 0.5, -3.0), (0.5, 0.5, 0.0)),  # face, from below
        ((-1.0, -1.0, 0.5), (0.0, 0.0, 0.0)),  # vertex a
        ((3.0, -1.0, 0.0), (2.0, 0.0, 0.0)),  # vertex b
        ((-0.5, 3.0, 2.0), (0.0, 2.0, 0.0)),  # vertex c
        ((1.0, -2.0, 0.0), (1.0, 0.0, 0.0)),  # edge ab
        ((-2.0, 1.0, 1.0), (0.0, 1.0, 0.0)),  # edge ac
        ((2.0, 2.0, 0.0), (1.0, 1.0, 0.0)),  # edge bc
        ((1.0, 1.0, 0.0), (1.0, 1.0, 0.0)),  # on edge bc
    ],
)
def test_closest_point_hand_cases(query, closest):
    q = np.array([query])
    a, b, c = (np.repeat(TRI[i][None], 1, axis=0) for i in range(3))
    np.testing.assert_allclose(closest_point_on_triangles(q, a, b, c)[0], closest, atol=1e-12)
    d = point_mesh_distance(q, TRI, np.array([[0, 1, 2]]))
    assert d[0] == pytest.approx(np.linalg.norm(np.subtract(query, closest)), abs=1e-12)


def test_closest_point_matches_trimesh_on_random_triangles():
    rng = np.random.default_rng(3)
    tris = rng.normal(size=(5000, 3, 3))
    q = 2.0 * rng.normal(size=(5000, 3))
    ours = closest_point_on_triangles(q, tris[:, 0], tris[:, 1], tris[:, 2])
    ref = trimesh.triangles.closest_point(tris, q)
    np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_degenerate_triangle_is_its_edges():
    a = np.array([[0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0]])
    c = np.array([[2.0, 0.0, 0.0]])  # collinear: no area
    cp = closest_point_on_triangles(np.array([[1.5, 1.0, 0.0]]), a, b, c)
    np.testing.assert_allclose(cp, [[1.5, 0.0, 0.0]], atol=1e-12)


def _brute_force(vertices, faces, q):
    tris = vertices[faces]
    out = np.empty(len(q))
    for i, p in enumerate(q):
        cp = trimesh.triangles.closest_point(tris, np.repeat(p[None], len(tris), axis=0))
        out[i] = np.linalg.norm(cp - p, axis=1).min()
    return out


@pytest.mark.parametrize("search", ["cells", "groups", "fallback"])
@pytest.mark.parametrize("kind", ["sphere", "room"])
def test_index_is_exact_against_brute_force(kind, search, monkeypatch):
    # Small meshes are searched by cells of the query points, big ones (or a chunk whose
    # cells would hold too many candidates) by radius groups of centroid trees: every
    # path on the same meshes.
    import pcslam.evaluation.mesh as evaluation_mesh

    if search == "groups":
        monkeypatch.setattr(evaluation_mesh, "_CELL_SEARCH_TRIANGLES", 0)
    else:
        monkeypatch.setattr(evaluation_mesh, "_CELL_SEARCH_TRIANGLES", 10**6)
    if search == "fallback":
        monkeypatch.setattr(evaluation_mesh, "_CELL_MAX_PAIRS", 100)
    rng = np.random.default_rng(5)
    if kind == "sphere":
        mesh = trimesh.creation.icosphere(3)
        mesh.vertices += rng.normal(0.0, 0.02, mesh.vertices.shape)
        q = rng.normal(0.0, 1.2, (150, 3))
    else:
        # Two huge triangles per wall next to a small dense patch: mixed radius groups.
        room = box_room_mesh((10.0, 6.0, 3.0))
        patch = trimesh.creation.icosphere(3, radius=0.5)
        patch.apply_translation((1.0, 0.5, 1.5))
        mesh = trimesh.util.concatenate([room, patch])
        q = rng.uniform((-6, -4, -1), (6, 4, 4), (150, 3))
    d, cp, tri = TriangleIndex(mesh.vertices, mesh.faces).query(q)
    np.testing.assert_allclose(d, _brute_force(mesh.vertices, mesh.faces, q), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(cp - q, axis=1), d, atol=1e-12)
    # The closest point lies on the triangle reported.
    v = mesh.vertices[mesh.faces[tri]]
    back = closest_point_on_triangles(cp, v[:, 0], v[:, 1], v[:, 2])
    np.testing.assert_allclose(back, cp, atol=1e-9)


def test_sampling_is_seeded_uniform_and_on_surface():
    mesh = box_room_mesh((4.0, 2.0, 1.0))
    a = sample_surface(mesh.vertices, mesh.faces, 20000, seed=1)
    b = sample_surface(mesh.vertices, mesh.faces, 20000, seed=1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, sample_surface(mesh.vertices, mesh.faces, 20000, seed=2))
    assert point_mesh_distance(a, mesh.vertices, mesh.faces).max() < 1e-9
    # Floor share = its area over the total: 8 / (2*8 + 2*4 + 2*2) = 8 / 28.
    floor = np.abs(a[:, 2]) < 1e-9
    assert floor.mean() == pytest.approx(8.0 / 28.0, abs=0.01)


def test_thin_points_keeps_one_per_voxel():
    p = np.array([[0.01, 0.0, 0.0], [0.02, 0.0, 0.0], [0.5, 0.0, 0.0], [0.03, 0.01, 0.0]])
    np.testing.assert_array_equal(thin_points(p, 0.1), p[[0, 2]])


def test_metrics_of_a_mesh_against_itself_are_perfect():
    mesh = trimesh.creation.box((4.0, 4.0, 1.0)).subdivide().subdivide()
    obs = sample_surface(mesh.vertices, mesh.faces, 10000, seed=9)
    m = mesh_metrics(mesh.vertices, mesh.faces, mesh.vertices, mesh.faces, obs, n_samples=10000)
    assert m["accuracy_mean_m"] < 1e-9
    assert m["completeness_mean_m"] < 1e-9
    assert m["chamfer_l1_m"] < 1e-9
    for key in ("fscore@5cm", "fscore@10cm", "precision@5cm", "recall@5cm"):
        assert m[key] == 1.0


def _square(z=0.0, half=2.0):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    mesh = trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False).subdivide().subdivide()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_metrics_of_a_shifted_mesh():
    wv, wf = _square()
    rv, rf = _square(z=0.03)
    obs = sample_surface(wv, wf, 10000, seed=4)
    m = mesh_metrics(rv, rf, wv, wf, obs, taus=(0.02, 0.05, 0.10), n_samples=10000)
    assert m["accuracy_mean_m"] == pytest.approx(0.03, abs=1e-9)
    assert m["accuracy_median_m"] == pytest.approx(0.03, abs=1e-9)
    assert m["completeness_mean_m"] == pytest.approx(0.03, abs=1e-9)
    assert m["chamfer_l1_m"] == pytest.approx(0.03, abs=1e-9)
    assert m["fscore@5cm"] == 1.0 and m["fscore@10cm"] == 1.0
    assert m["fscore@2cm"] == 0.0 and m["precision@2cm"] == 0.0


def test_metrics_of_a_half_reconstruction():
    # Only the x < 0 half rebuilt: precision stays 1, recall halves, F = 2/3.
    wv, wf = _square()
    keep = wv[wf].mean(axis=1)[:, 0] < 0
    obs = sample_surface(wv, wf, 20000, seed=4)
    m = mesh_metrics(wv, wf[keep], wv, wf, obs, n_samples=20000, observed_voxel=None)
    assert m["precision@5cm"] == 1.0
    assert m["recall@5cm"] == pytest.approx(0.5 + 0.05 / 4.0, abs=0.01)
    assert m["fscore@5cm"] == pytest.approx(2 * m["recall@5cm"] / (1 + m["recall@5cm"]))


def test_cloud_metrics():
    wv, wf = _square()
    cloud = sample_surface(wv, wf, 40000, seed=1) + [0.0, 0.0, 0.02]
    obs = sample_surface(wv, wf, 10000, seed=2)
    m = cloud_metrics(cloud, wv, wf, obs, voxel=None, n_samples=40000)
    assert m["accuracy_mean_m"] == pytest.approx(0.02, abs=1e-9)
    assert m["fscore@5cm"] == 1.0
    far = cloud + [0.0, 0.0, 0.2]
    assert cloud_metrics(far, wv, wf, obs, voxel=None)["fscore@10cm"] == 0.0


def test_bad_inputs_raise_pcslam_errors():
    wv, wf = _square()
    with pytest.raises(PcslamError, match="no triangles"):
        mesh_metrics(wv, np.zeros((0, 3), dtype=int), wv, wf, wv)
    with pytest.raises(PcslamError, match="indices"):
        point_mesh_distance(wv, wv, wf + 1000)
    with pytest.raises(PcslamError, match="empty"):
        cloud_metrics(wv, wv, wf, np.zeros((0, 3)))


@pytest.mark.parametrize("kind", ["sphere", "room", "office"])
def test_open3d_distance_agrees_with_the_exact_index(kind):
    # Open3D's float32 query, long triangles split first, against the exact float64
    # index on random points, far and near the surface.
    from pcslam.scoring import point_mesh_distance as open3d_distance

    rng = np.random.default_rng(11)
    if kind == "sphere":
        mesh = trimesh.creation.icosphere(4, radius=2.0)
        mesh.apply_translation((30.0, 40.0, 2.0))  # off the origin: float32 has less room
    elif kind == "room":
        mesh = trimesh.util.concatenate(
            [box_room_mesh((30.0, 20.0, 3.0)), trimesh.creation.icosphere(3, radius=0.5)]
        )
    else:
        from pcslam.config import PcslamConfig
        from pcslam.worlds import get_world

        mesh = get_world(PcslamConfig().world, 0).mesh
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    lo, hi = v.min(axis=0) - 1.0, v.max(axis=0) + 1.0
    near = mesh.sample(3000, seed=2) + rng.normal(0.0, 0.05, (3000, 3))
    q = np.vstack([rng.uniform(lo, hi, (3000, 3)), near])
    exact = TriangleIndex(v, f).query(q)[0]
    np.testing.assert_allclose(open3d_distance(q, v, f), exact, rtol=0, atol=1e-5)
