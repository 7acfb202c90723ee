"""The procedural face: size, mesh quality (checked with Open3D), groups, rigid upper face, mouth recess."""

import numpy as np
import open3d as o3d
import pytest

from sample_rigs.articulation import LipModel, displacement_fields
from sample_rigs.face import build_face


@pytest.fixture(scope="module")
def face():
    return build_face()


def _o3d(V, F):
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(V, float)), o3d.utility.Vector3iVector(F))


def test_default_face_has_the_papers_vertex_count(face):
    assert face.vertices.shape == (4261, 3)
    assert face.faces.dtype == np.int32 and face.faces.shape[1] == 3
    assert face.vertices.dtype == np.float64


def test_other_densities_meet_the_requested_count_and_rebuild_the_same_topology():
    for n in (1000, 1200, 2500, 9000):
        f = build_face(n_vertices=n)
        assert n <= f.n_vertices <= n * 1.05
        again = build_face(n_vertices=f.n_vertices)
        assert np.array_equal(again.faces, f.faces)


def test_face_has_adult_proportions(face):
    skin = face.vertices[face.groups["skin"]]
    width = skin[:, 0].max() - skin[:, 0].min()
    height = skin[:, 1].max() - skin[:, 1].min()
    assert 130 <= width <= 150, width
    assert 180 <= height <= 200, height
    lm = face.landmarks
    # the nose tip is the most forward point, some 20-30 mm ahead of the lips
    contact_z = face.vertices[face.groups["inner_lips"], 2].max()
    assert 15 <= lm["nose_tip"][2] - contact_z <= 30
    assert lm["chin"][1] < -40 and lm["nasion"][1] > 75


def test_mesh_is_manifold_oriented_and_free_of_self_intersections(face):
    m = _o3d(face.vertices, face.faces)
    assert m.is_edge_manifold(allow_boundary_edges=True)
    assert m.is_vertex_manifold()
    assert m.is_orientable()
    assert not m.is_self_intersecting()
    assert len(np.asarray(m.get_non_manifold_edges(allow_boundary_edges=False))) == face.n_columns  # only the outline
    # no degenerate triangles
    V, F = face.vertices, face.faces
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    assert area.min() > 1e-3


def test_skin_normals_point_out_of_the_head(face):
    m = _o3d(face.vertices, face.faces)
    m.compute_triangle_normals()
    n = np.asarray(m.triangle_normals)
    F = face.faces
    skin_tri = (face.ring[F] >= face.contact_ring).all(1)
    centre = np.array([0.0, 40.0, -90.0])
    out = face.vertices[F].mean(1) - centre
    dots = np.einsum("ij,ij->i", n[skin_tri], out[skin_tri])
    assert (dots > 0).mean() > 0.99
    # the front of the face faces the cameras (+z)
    front = skin_tri & (np.abs(face.vertices[F].mean(1)[:, 0]) < 30)
    assert (n[front, 2] > 0).mean() > 0.97


def test_upper_face_is_exactly_rigid(face):
    F = displacement_fields(face)
    assert np.abs(F[:, face.groups["upper_face"]]).max() == 0.0
    assert face.vertices[face.groups["upper_face"], 1].min() >= 35.0


def test_groups_are_consistent(face):
    g = face.groups
    for name in ("lips", "inner_lips", "upper_lip", "lower_lip", "mouth_corners", "upper_face", "jaw", "skin"):
        assert len(g[name]) > 0, name
    assert not set(g["upper_lip"]) & set(g["lower_lip"])
    assert set(g["inner_lips"]) <= set(g["lips"])
    assert set(g["lips"]).isdisjoint(g["upper_face"])
    assert set(g["upper_lip"]) <= set(g["lips"]) and set(g["lower_lip"]) <= set(g["lips"])
    V = face.vertices
    assert V[g["upper_lip"], 1].mean() > 0 > V[g["lower_lip"], 1].mean()
    left, right = g["mouth_corners"]
    assert V[left, 0] > 20 and V[right, 0] < -20


def _hit_z(face, V, xy):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_o3d(V, face.faces)))
    rays = np.array([[x, y, 500.0, 0.0, 0.0, -1.0] for x, y in xy], np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return 500.0 - t


def test_open_mouth_shows_a_recess_and_closed_lips_do_not(face):
    model = LipModel(face)
    contact_z = face.vertices[face.midline[0], 2]
    shut = model.deform(np.array([[0.5, 5.0, 0, 0, 0, 0]]), dtype=np.float64)[0]
    wide = model.deform(np.array([[11.0, 0.0, 0, 0, 0, 0]]), dtype=np.float64)[0]
    up, lo = face.midline
    assert wide[up, 1] - wide[lo, 1] > 12
    y_mid = 0.5 * (wide[up, 1] + wide[lo, 1])
    z_open = _hit_z(face, wide, [(0.0, y_mid), (5.0, y_mid)])
    z_shut = _hit_z(face, shut, [(0.0, 0.5 * (shut[up, 1] + shut[lo, 1]))])
    # through the open mouth a ray travels deep into the cavity; through shut lips it stops at the lips
    assert np.all(z_open < contact_z - 20)
    assert abs(z_shut[0] - contact_z) < 3


def test_blended_fields_equal_the_jaw_rotated_per_vertex_and_the_head_posed_by_scipy(face):
    """The precomputed-field blend (Rodrigues) and the compiled pose loop against a direct evaluation."""
    from scipy.spatial.transform import Rotation

    from sample_rigs.articulation import jaw_weights

    model = LipModel(face)
    rng = np.random.default_rng(1)
    params = np.column_stack([rng.uniform(0, 14, 5), rng.uniform(-1, 6, 5), rng.uniform(-1, 6, 5),
                              rng.uniform(-2, 3, 5), rng.uniform(0, 2, 5), rng.uniform(0, 6, 5)])
    pose = np.column_stack([rng.normal(0, 0.03, (5, 3)), rng.normal(0, 3, (5, 3))])
    got = model.posed(params, pose)
    w = jaw_weights(face)
    h = face.landmarks["jaw_hinge"]
    F = model.fields_
    for i in range(5):
        Rj = Rotation.from_rotvec([np.deg2rad(params[i, 0]), 0, 0]).as_matrix()
        X = face.vertices + w[:, None] * ((face.vertices - h) @ Rj.T + h - face.vertices)
        X = X + params[i, 0] * F[7] + sum(params[i, j] * F[j + 1] for j in range(1, 6))
        want = Rotation.from_rotvec(pose[i, :3]).apply(X) + pose[i, 3:]
        assert np.abs(got[i] - want).max() < 1e-4
    assert np.abs(model.posed_numpy(params, pose) - got).max() < 1e-3
