"""The synthetic talker's motion, measured on the written mesh sequence against its own geometry.

Figures are recomputed from the stored vertices (after undoing the head
motion by an independent rigid alignment of the upper face, Kabsch via
SciPy), not read back from the generator's ground-truth extras.
"""

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from lipcap.meshseq import MeshSequence
from lipcap.phones import BILABIALS, LABIODENTALS
from sample_rigs.articulation import OPEN_VOWELS, ROUNDED_VOWELS, SPREAD_VOWELS
from sample_rigs.face import build_face
from sample_rigs.speech import LIP_SPEED_BOUND_MM_S, PHASE_SPEED_MIN_MM_S, generate

SECONDS = 40


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    out = tmp_path_factory.mktemp("speech") / "seq"
    generate(out, seconds=SECONDS, seed=11, progress=False)
    seq = MeshSequence(out)
    face = build_face()
    V = np.asarray(seq.vertices, dtype=np.float64)
    # undo the head motion: align the rigid upper face of every frame to the rest shape
    uf = face.groups["upper_face"]
    rest = face.vertices[uf]
    mu_r = rest.mean(0)
    aligned = np.empty_like(V)
    rots = []
    for i in range(V.shape[0]):
        P = V[i, uf]
        mu = P.mean(0)
        r, _ = Rotation.align_vectors(rest - mu_r, P - mu)
        aligned[i] = r.apply(V[i] - mu) + mu_r
        rots.append(r.inv().as_rotvec())
    mids = {}
    for s in seq.sentences:
        for p in seq.phones(s.id):
            f = s.start + int(round(p.mid * seq.fps))
            mids.setdefault(p.label, []).append(min(f, s.stop - 1))
    return {"seq": seq, "face": face, "V": V, "X": aligned, "rot": np.array(rots), "mids": mids}


def _midline_gap(rec, frames):
    up, lo = rec["face"].midline
    X = rec["X"][frames]
    return X[:, up, 1] - X[:, lo, 1]


def _frames(rec, labels):
    return np.array(sorted(f for lab in labels for f in rec["mids"].get(lab, [])))


def test_recording_length_labels_and_extras(rec):
    seq = rec["seq"]
    assert SECONDS * seq.fps <= seq.n_frames <= (SECONDS + 8) * seq.fps
    for s in seq.sentences:
        ph = seq.phones(s.id)
        assert ph[0].label == "h#" and ph[-1].label == "h#"
        assert abs(ph[-1].end * seq.fps - s.frames) < 1.0
        assert s.text
    n = seq.n_frames
    P = seq.extra("params")
    assert P.shape == (n, len(seq.meta["param_names"])) and P.dtype == np.float32
    assert seq.extra("aperture_mm").shape == (n,) and seq.extra("phase").dtype == np.int8
    assert seq.extra("head_pose").shape == (n, 6)
    assert np.isfinite(rec["V"]).all() and np.isfinite(P).all()


def test_bilabial_closure_reaches_contact(rec):
    f = _frames(rec, BILABIALS)
    assert len(f) >= 20
    gap = _midline_gap(rec, f)
    assert gap.max() <= 0.5, gap.max()  # measured 0.26 mm (contact gap 0.1 mm where the lips meet first)
    # the stored ground truth agrees with the geometry
    assert np.abs(rec["seq"].extra("aperture_mm")[f] - gap).max() < 0.01


def test_open_vowels_open_at_least_8_mm(rec):
    f = _frames(rec, OPEN_VOWELS)
    assert len(f) >= 8
    assert _midline_gap(rec, f).min() >= 8.0  # measured 8.51 mm (the constraint guarantees 8.5)


def test_rounded_vowels_protrude_more_than_spread_vowels(rec):
    face = rec["face"]
    k = face.n_columns // 4
    col = np.arange(face.contact_ring, face.n_rings) * face.n_columns + k
    col = col[face.dist_mm[col] <= 10]
    z = rec["X"][:, col, 2] - face.vertices[col, 2]
    prot = z.max(1)  # the upper lip's most forward midline point
    r = prot[_frames(rec, ROUNDED_VOWELS)]
    s = prot[_frames(rec, SPREAD_VOWELS)]
    assert len(r) >= 8 and len(s) >= 8
    assert r.mean() - s.mean() >= 2.0, (r.mean(), s.mean())  # measured 2.7 mm
    # and the difference is not an accident of a few instances (Welch t > 4)
    t = (r.mean() - s.mean()) / np.sqrt(r.var(ddof=1) / len(r) + s.var(ddof=1) / len(s))
    assert t > 4  # measured 10.3


def test_labiodentals_bring_the_lower_lip_to_the_upper_teeth(rec):
    face = rec["face"]
    f = _frames(rec, LABIODENTALS)
    assert len(f) >= 5
    lo = face.midline[1]
    y = rec["X"][f, lo, 1]
    teeth_y = face.landmarks["upper_teeth"][1]
    gap = _midline_gap(rec, f)
    # the lower lip's edge is at the incisal edge's height, or above it only where it is
    # pressed against the upper lip by a neighbouring bilabial
    assert (y - teeth_y).min() >= -1.0
    free = gap > 0.5
    assert free.mean() > 0.7
    assert np.abs(y[free] - teeth_y).max() <= 1.0
    # tucked: behind where the lower lip rests
    assert (rec["X"][f, lo, 2] < face.vertices[lo, 2] - 0.5).all()


def test_no_lip_interpenetration_anywhere_along_the_mouth(rec):
    up, lo, _ = rec["face"].contact_pairs()
    X = rec["X"]
    gaps = X[:, up, 1] - X[:, lo, 1]
    assert gaps.min() >= -1e-3
    # and Open3D finds no intersecting triangles on the most closed, most tucked and most open frames
    ap = _midline_gap(rec, np.arange(X.shape[0]))
    P = rec["seq"].extra("params")
    frames = {int(np.argmin(ap)), int(np.argmax(ap)), *(int(i) for i in np.argmax(P, axis=0)),
              *(int(i) for i in np.argmin(P, axis=0)), int(_frames(rec, LABIODENTALS)[0]), int(_frames(rec, ("m",))[0])}
    face = rec["face"]
    near = face.dist_mm < 25.0  # the lips, the mouth's inside and the skin around them
    F = face.faces[near[face.faces].all(1)]
    for i in frames:
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(X[i]), o3d.utility.Vector3iVector(F))
        assert not m.is_self_intersecting(), i


def test_vertex_speed_stays_below_the_physical_bound(rec):
    V = rec["V"]
    fps = rec["seq"].fps
    seq = rec["seq"]
    speeds = []
    for s in seq.sentences:
        speeds.append(np.linalg.norm(np.diff(V[s.slice], axis=0), axis=2).max() * fps)
    assert max(speeds) <= LIP_SPEED_BOUND_MM_S  # measured 234 mm/s (333 mm/s over 8 minutes)
    # the lips do move fast at times: the bound is not met by standing still
    assert max(speeds) > 80


def test_head_motion_is_small_rigid_and_matches_the_stored_pose(rec):
    pose = rec["seq"].extra("head_pose").astype(float)
    rot = rec["rot"]
    assert np.abs(np.rad2deg(np.linalg.norm(pose[:, :3], axis=1))).max() <= 4.0
    assert np.abs(rot - pose[:, :3]).max() < 2e-4
    # the upper face is exactly rigid: after alignment it sits on the rest shape
    uf = rec["face"].groups["upper_face"]
    assert np.abs(rec["X"][:, uf] - rec["face"].vertices[uf]).max() < 0.01
    # motion of a few mm and degrees, not none
    centre = rec["V"][:, uf].mean(1)
    assert 0.5 < np.ptp(centre, axis=0).max() < 15


def test_phase_labels_follow_the_aperture(rec):
    seq = rec["seq"]
    phase = seq.extra("phase")
    for s in seq.sentences[:4]:
        gap = _midline_gap(rec, np.arange(s.start, s.stop))
        v = np.zeros_like(gap)
        v[1:-1] = (gap[2:] - gap[:-2]) * seq.fps / 2
        ph = phase[s.slice]
        moving = np.abs(v) > PHASE_SPEED_MIN_MM_S * 1.1
        inner = np.zeros_like(moving)
        inner[1:-1] = True
        sel = moving & inner
        assert sel.sum() > 10
        assert ((ph[sel] <= 1) == (v[sel] > 0)).mean() > 0.97
        assert (ph[np.abs(v) < PHASE_SPEED_MIN_MM_S * 0.9] == -1).mean() > 0.97


def test_phases_cycle_opening_then_closing(rec):
    """Opening-accelerating -> opening-decelerating -> closing-accelerating -> closing-decelerating."""
    ph = rec["seq"].extra("phase")
    ph = ph[ph >= 0]
    changes = ph[1:] != ph[:-1]
    a, b = ph[:-1][changes], ph[1:][changes]
    in_order = (b == (a + 1) % 4)
    assert in_order.mean() > 0.75  # measured 0.85: the rest are gestures that reverse before decelerating
