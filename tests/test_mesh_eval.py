"""Point-to-mesh distances (Open3D's query, against an independent brute force) and the
surface scores (accuracy, completeness, F)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from helpers import box_room_mesh

from pcslam import PcslamError
from pcslam.evaluation.mesh import mesh_score_points, sample_surface, surface_scores, thin_points
from pcslam.scoring import MeshDistance, cloud_metrics, mesh_metrics, point_mesh_distance

TRI = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])


def _segment_distance(p, a, b):
    ab = b - a
    s = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)


def brute_force_distance(points, vertices, faces):
    """Every point against every triangle, float64: the distance to the plane where the
    foot of the perpendicular falls inside (barycentric coordinates by least squares),
    else to the nearest of the three edges."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    a, b, c = (tri[None, :, i] for i in range(3))
    p = np.asarray(points, dtype=float)[:, None]
    e1, e2, w = b - a, c - a, p - a
    d11, d12, d22 = (e1 * e1).sum(-1), (e1 * e2).sum(-1), (e2 * e2).sum(-1)
    r1, r2 = (w * e1).sum(-1), (w * e2).sum(-1)
    det = d11 * d22 - d12**2
    ok = det > 1e-18 * np.maximum(d11 * d22, 1e-300)
    det = np.where(ok, det, 1.0)
    u, v = (d22 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det
    inside = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
    foot = a + u[..., None] * e1 + v[..., None] * e2
    face = np.where(inside, np.linalg.norm(p - foot, axis=-1), np.inf)
    edges = np.minimum.reduce(
        [_segment_distance(p, a, b), _segment_distance(p, b, c), _segment_distance(p, c, a)]
    )
    return np.minimum(face, edges).min(axis=1)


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
def test_distance_hand_cases(query, closest):
    q = np.array([query])
    expected = np.linalg.norm(np.subtract(query, closest))
    assert brute_force_distance(q, TRI, [[0, 1, 2]])[0] == pytest.approx(expected, abs=1e-12)
    assert point_mesh_distance(q, TRI, np.array([[0, 1, 2]]))[0] == pytest.approx(
        expected, abs=1e-6
    )


def _room_and_patch():
    # Two long triangles per wall (30 m strips) next to a small dense patch.
    room = box_room_mesh((30.0, 20.0, 3.0))
    patch = trimesh.creation.icosphere(3, radius=0.5)
    patch.apply_translation((1.0, 0.5, 1.5))
    return trimesh.util.concatenate([room, patch])


@pytest.mark.parametrize("kind", ["sphere", "room", "far", "sliver"])
def test_distance_agrees_with_brute_force(kind):
    rng = np.random.default_rng(5)
    if kind == "sphere":
        mesh = trimesh.creation.icosphere(3)
        mesh.vertices += rng.normal(0.0, 0.02, mesh.vertices.shape)
    elif kind == "room":
        mesh = _room_and_patch()
    elif kind == "far":  # 5 km from the origin: float32 alone would keep 0.5 mm
        mesh = trimesh.creation.icosphere(3, radius=3.0)
        mesh.apply_translation((5000.0, -3000.0, 10.0))
    else:  # half a wall strip 40 m by 20 cm (Open3D alone errs by centimetres on it), and
        # a triangle with no area
        v = np.array([[40, 0, 0], [0, 0, 0], [0, 0, 0.2], [1, 1, 0], [2, 1, 0], [3, 1, 0]])
        mesh = trimesh.Trimesh(v.astype(float), [[0, 1, 2], [3, 4, 5]], process=False)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    lo, hi = v.min(axis=0) - 1.0, v.max(axis=0) + 1.0
    near = sample_surface(v, f, 300, seed=1) + rng.normal(0.0, 0.03, (300, 3))
    q = np.vstack([rng.uniform(lo, hi, (300, 3)), near])
    np.testing.assert_allclose(
        MeshDistance(v, f)(q), brute_force_distance(q, v, f), rtol=0, atol=1e-5
    )


def test_surface_scores_agree_with_brute_force_distances():
    # The scores through Open3D's query and through the brute force, on the same samples.
    rng = np.random.default_rng(8)
    world = _room_and_patch()
    wv, wf = np.asarray(world.vertices), np.asarray(world.faces)
    rec = trimesh.creation.icosphere(2, radius=0.5)
    rec.apply_translation((1.0, 0.5, 1.5))
    rv = np.asarray(rec.vertices) + rng.normal(0.0, 0.03, rec.vertices.shape)
    rf = np.asarray(rec.faces)
    obs = sample_surface(wv, wf, 4000, seed=3)
    opts = {"n_samples": 1500, "observed_voxel": 0.05, "seed": 4}
    taus = (0.02, 0.05, 0.10)
    ours = mesh_metrics(rv, rf, wv, wf, obs, taus=taus, **opts)
    samples, kept = mesh_score_points(rv, rf, obs, **opts)
    acc = brute_force_distance(samples, wv, wf)
    comp = brute_force_distance(kept, rv, rf)
    ref = surface_scores(acc, comp, taus)
    assert ours.keys() == ref.keys()
    assert 0 < ref["precision@2cm"] < 1  # thresholds that cut the distances somewhere
    for key, value in ref.items():
        # A share may differ by a sample lying within float32 rounding of a threshold.
        tol = 1e-5 if key.endswith("_m") else 2.0 / min(len(acc), len(comp))
        assert ours[key] == pytest.approx(value, abs=tol), key


def test_sampling_is_seeded_uniform_and_on_surface():
    mesh = box_room_mesh((4.0, 2.0, 1.0))
    a = sample_surface(mesh.vertices, mesh.faces, 20000, seed=1)
    b = sample_surface(mesh.vertices, mesh.faces, 20000, seed=1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, sample_surface(mesh.vertices, mesh.faces, 20000, seed=2))
    assert point_mesh_distance(a, mesh.vertices, mesh.faces).max() < 1e-6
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
    assert m["accuracy_mean_m"] < 1e-6
    assert m["completeness_mean_m"] < 1e-6
    assert m["chamfer_l1_m"] < 1e-6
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
    assert m["accuracy_mean_m"] == pytest.approx(0.03, abs=1e-6)
    assert m["accuracy_median_m"] == pytest.approx(0.03, abs=1e-6)
    assert m["completeness_mean_m"] == pytest.approx(0.03, abs=1e-6)
    assert m["chamfer_l1_m"] == pytest.approx(0.03, abs=1e-6)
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
    assert m["accuracy_mean_m"] == pytest.approx(0.02, abs=1e-6)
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


def test_evaluation_imports_no_mesh_library():
    # The scores' maths stays numpy/scipy; the distance query is pcslam.scoring's.
    import subprocess
    import sys

    code = (
        "import sys, pcslam.evaluation, pcslam.evaluation.mesh; "
        "print(sorted(m for m in ('open3d', 'trimesh') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
