"""Articulatory parameters, phone targets and the parameter-to-mesh map.

Six articulatory parameters drive the face (names and units in
:data:`PARAM_NAMES`):

``jaw_open_deg``
    rotation of the mandible about the hinge axis through the condyles
    (parallel to x through :data:`~sample_rigs.face.JAW_HINGE_MM`);
``lip_closure_mm``
    lip closing / compression: upper and lower lip move towards each other,
    gap at the midline shrinks by this much (clamped at contact);
``lip_protrusion_mm``
    rounding: the lips move forward (midline) and the corners inward;
``lip_spread_mm``
    the corners move outward (and slightly back);
``upper_lip_raise_mm``
    the upper lip rises (gap grows by this much at the midline);
``lower_lip_tuck_mm``
    the lower lip rises and retracts under the upper incisors (/f v/).

The mesh is a linear blend of precomputed displacement fields
(:class:`LipModel`); the jaw's rotation is exact through Rodrigues' formula
``R - I = sin(a) K + (1 - cos(a)) K^2``, so it too is two fields with the
per-frame coefficients ``sin a`` and ``1 - cos a``, plus the condyles' forward
slide, linear in the angle. Every field's vertical
component on the contact line follows the same closing profile ``p``
(1 at the midline, 0 at the corners), so the inner-lip gap of every column
pair is ``p`` times the midline gap up to the jaw's small second-order term:
a closure clamped at the midline cannot interpenetrate anywhere else.

Phone targets (:func:`phone_targets`) and dominances follow the
coarticulation model of Cohen and Massaro (1993).

References
----------
Cohen, M. M., & Massaro, D. W. (1993). Modeling coarticulation in synthetic
visual speech. In *Models and Techniques in Computer Animation*, 139-156.
Löfqvist, A., & Gracco, V. L. (1997). Lip and jaw kinematics in bilabial
stop consonant production. JSLHR 40, 877-893 (lips aim past contact).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from lipcap.phones import PHONES
from sample_rigs.face import JAW_HINGE_MM, MOUTH_HALF_WIDTH_MM, Face

__all__ = [
    "PARAM_NAMES", "FIELD_NAMES", "CONTACT_GAP_MM", "jaw_weights", "displacement_fields", "field_coefficients",
    "LipModel", "phone_targets", "DIPHTHONGS", "OPEN_VOWELS", "SPREAD_VOWELS", "ROUNDED_VOWELS",
]

PARAM_NAMES = (
    "jaw_open_deg", "lip_closure_mm", "lip_protrusion_mm", "lip_spread_mm", "upper_lip_raise_mm", "lower_lip_tuck_mm",
)
JAW, CLOSE, PROTRUDE, SPREAD, RAISE, TUCK = range(6)
FIELD_NAMES = ("jaw_sin", "jaw_versin", "closure", "protrusion", "spread", "raise", "tuck", "jaw_slide")

#: Forward (and slight downward) slide of the mandible per degree of opening, mm: the
#: condyles translate forwards as the jaw rotates, so the chin drops more than it retracts.
JAW_SLIDE_MM_PER_DEG = np.array([0.0, -0.05, 0.5])

#: The gap left between the lips when they touch (mm at the midline).
CONTACT_GAP_MM = 0.1

OPEN_VOWELS = ("aa", "ae", "ao")
SPREAD_VOWELS = ("iy", "ih", "ey", "eh", "ae")
ROUNDED_VOWELS = ("uw", "ux", "uh", "ow", "oy", "ao")


def _sigmoid(t):
    return 0.5 * (1.0 + np.tanh(0.5 * t))


def _smoothstep(x, a, b):
    t = np.clip((np.asarray(x, float) - a) / (b - a), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _contact_signed_profile(face: Face) -> np.ndarray:
    """Per-vertex ``side * p * r``: the jaw weight's split on the contact line.

    ``r`` compensates the lever arm of each column about the hinge so that the
    jaw's gap profile is exactly ``p`` to first order.
    """
    m, c = face.n_columns, face.contact_ring
    cz = face.vertices[face.ring_indices(c), 2]
    hz = JAW_HINGE_MM[2]
    r = (cz[m // 4] - hz) / (cz - hz)
    col = np.where(face.column >= 0, face.column, 0)
    v = face.side * face.profile * r[col]
    v[face.column < 0] = 0.0
    return v


def jaw_weights(face: Face) -> np.ndarray:
    """How much each vertex follows the mandible's rotation, in [0, 1].

    On the contact line the weight is ``0.5 - 0.5 p r`` (upper) and
    ``0.5 + 0.5 p r`` (lower), 0.5 at the corners; on the skin it blends into
    a spatial weight that is 1 over the chin and lower lip, 0 above the
    mouth and zero exactly on the rigid upper face (y >= 30 mm); inside the
    mouth the split sharpens with depth into the cavity.
    """
    V = face.vertices
    x, y = V[:, 0], V[:, 1]
    v = _contact_signed_profile(face)
    wc = 0.5 - 0.5 * v
    d = face.dist_mm
    skin = face.ring >= face.contact_ring
    width = 2.0 + 0.9 * np.maximum(0.0, np.abs(x) - 18.0)
    wsp = _sigmoid(-y / width * 2.0) * (1.0 - _smoothstep(y, 0.0, 30.0))
    beta = np.exp(-((d / 4.0) ** 2))
    w = np.where(skin, beta * wc + (1.0 - beta) * wsp, 0.0)
    inner = ~skin
    dmax = max(1e-9, float(-d.min()))
    a = np.clip(-d / dmax, 0.0, 1.0)
    w_in = 0.5 - 0.5 * ((1.0 - a) * v + a * np.tanh(3.0 * v) / np.tanh(3.0))
    w = np.where(inner, w_in, w)
    w[face.column < 0] = 0.5
    w[skin & (y >= 30.0)] = 0.0
    return w


def displacement_fields(face: Face) -> np.ndarray:
    """The eight displacement fields of :data:`FIELD_NAMES`, [8, V, 3] float64 (mm per unit).

    Notes
    -----
    Fields are smooth functions of the face's structured coordinates
    (distance from the contact line, closing profile, column x). All vanish
    exactly on the rigid upper face (rest y >= 30 mm).
    """
    V = face.vertices
    h = JAW_HINGE_MM
    W = MOUTH_HALF_WIDTH_MM
    nv = V.shape[0]
    F = np.zeros((8, nv, 3))
    # jaw: R(a) - I = sin(a) K + (1 - cos(a)) K^2 about +x through the hinge
    K = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    w = jaw_weights(face)
    rel = V - h
    F[0] = w[:, None] * (rel @ K.T)
    F[1] = w[:, None] * (rel @ (K @ K).T)
    d = face.dist_mm
    skin = face.ring >= face.contact_ring
    L = np.where(skin, np.exp(-((d / 10.0) ** 2)), np.exp(-((d / 9.0) ** 2)))
    # inside the mouth the lateral and forward motions of rounding and spreading carry
    # the cavity along (the cheeks' inner walls): a slower fall-off keeps the rings apart
    Lx = np.where(skin, L, np.exp(-((d / 25.0) ** 2)))
    Lz = np.where(skin, L, np.exp(-((d / 15.0) ** 2)))
    p = face.profile
    s = face.side.astype(float)
    xs = np.clip(face.column_x / W, -1.0, 1.0)
    # closure: upper lip down, lower lip up, gap shrinks by p per unit; slight roll-in
    F[2, :, 1] = -0.5 * s * p * L
    F[2, :, 2] = -0.08 * p * L
    # protrusion: forward (less at the corners), corners inward
    F[3, :, 2] = (0.35 + 0.65 * p) * Lz
    F[3, :, 0] = -0.9 * xs * Lx
    # spread: corners outward and slightly back
    F[4, :, 0] = xs * Lx
    F[4, :, 2] = -0.3 * (0.5 + 0.5 * p) * Lz
    # upper-lip raise
    F[5, :, 1] = np.where(s > 0, p * L, 0.0)
    # lower-lip tuck: up and back under the upper incisors
    # (p^2: the middle of the lower lip tucks, the corners hardly move; at the contact line
    # p^2 <= p, so the gap elsewhere never closes faster than at the midline)
    F[6, :, 1] = np.where(s < 0, p * p * L, 0.0)
    F[6, :, 2] = np.where(s < 0, -0.8 * p * p * L, 0.0)
    F[7] = w[:, None] * JAW_SLIDE_MM_PER_DEG[None, :]
    rigid = 1.0 - _smoothstep(V[:, 1], 15.0, 30.0)
    mask = np.where(skin, rigid, 1.0)
    F[2:7] *= mask[None, :, None]
    F[:, skin & (V[:, 1] >= 30.0)] = 0.0
    return F


def field_coefficients(params: np.ndarray) -> np.ndarray:
    """Per-frame coefficients [n, 8] of the displacement fields from parameters [n, 6]."""
    params = np.asarray(params, float)
    a = np.deg2rad(params[:, JAW])
    return np.column_stack([np.sin(a), 1.0 - np.cos(a), params[:, CLOSE], params[:, PROTRUDE], params[:, SPREAD],
                            params[:, RAISE], params[:, TUCK], params[:, JAW]])


class LipModel:
    """Parameters to mesh: ``X = X0 + sum_i c_i(params) F_i``.

    Parameters
    ----------
    face : Face

    Attributes
    ----------
    rest_ : ndarray [V, 3]
    fields_ : ndarray [8, V, 3]
    """

    def __init__(self, face: Face):
        self.face = face
        self.rest_ = face.vertices.astype(np.float64)
        self.fields_ = displacement_fields(face)
        self._flat = self.fields_.reshape(len(FIELD_NAMES), -1)
        up, lo, prof = face.contact_pairs()
        self.pair_upper_, self.pair_lower_, self.pair_profile_ = up, lo, prof
        self.mid_upper_, self.mid_lower_ = face.midline
        self.vermilion_ = face.vermilion_midline()
        self.upper_teeth_ = face.landmarks["upper_teeth"]

    def deform(self, params, *, dtype=np.float32, precision=np.float64) -> np.ndarray:
        """Vertices [n, V, 3] in the face frame for parameters [n, 6].

        ``precision`` is the arithmetic of the blend (float32 is twice as
        fast and exact to a few 1e-6 mm).
        """
        c = field_coefficients(np.atleast_2d(params))
        if precision == np.float32:
            if not hasattr(self, "_flat32"):
                self._flat32 = self._flat.astype(np.float32)
                self._rest32 = self.rest_.astype(np.float32)
            out = (c.astype(np.float32) @ self._flat32).reshape(c.shape[0], -1, 3)
            out += self._rest32
        else:
            out = (c @ self._flat).reshape(c.shape[0], -1, 3)
            out += self.rest_
        return out.astype(dtype, copy=False)

    def posed(self, params, pose) -> np.ndarray:
        """Vertices [n, V, 3] float32 under rigid head poses [n, 6] (rotation vector, translation).

        ``R @ deform(params) + t`` in one pass per vertex (a compiled loop,
        accumulating in float64); :meth:`posed_numpy` is the same with NumPy.
        """
        from sample_rigs._kernels import blend_and_pose  # lazy: numba loads in ~0.5 s and compiles the kernel

        c = field_coefficients(np.atleast_2d(params))
        pose = np.atleast_2d(np.asarray(pose, float))
        R = Rotation.from_rotvec(pose[:, :3]).as_matrix()
        out = np.empty((c.shape[0], self.rest_.shape[0], 3), np.float32)
        blend_and_pose(np.ascontiguousarray(c), self.fields_, self.rest_, np.ascontiguousarray(R),
                       np.ascontiguousarray(pose[:, 3:]), out)
        return out

    def posed_numpy(self, params, pose) -> np.ndarray:
        """:meth:`posed` with NumPy: a float32 matrix blend, then the rotation as three broadcast multiply-adds."""
        X = self.deform(params, dtype=np.float32, precision=np.float32)
        R = Rotation.from_rotvec(np.asarray(pose)[:, :3]).as_matrix().astype(np.float32)
        out = X[:, :, 0:1] * R[:, None, :, 0]
        out += X[:, :, 1:2] * R[:, None, :, 1]
        out += X[:, :, 2:3] * R[:, None, :, 2]
        out += np.asarray(pose)[:, None, 3:].astype(np.float32)
        return out

    def points(self, params, idx) -> np.ndarray:
        """Positions [n, len(idx), 3] of a few vertices (cheap)."""
        c = field_coefficients(np.atleast_2d(params))
        idx = np.asarray(idx)
        return self.rest_[idx] + np.einsum("nf,fvk->nvk", c, self.fields_[:, idx])

    def pair_gaps(self, params) -> np.ndarray:
        """Vertical inner-lip gap of every contact column pair [n, M/2 - 1], mm."""
        P = self.points(params, np.concatenate([self.pair_upper_, self.pair_lower_]))
        n = len(self.pair_upper_)
        return P[:, :n, 1] - P[:, n:, 1]

    def aperture(self, params) -> np.ndarray:
        """Inner-lip gap at the midline [n], mm."""
        P = self.points(params, [self.mid_upper_, self.mid_lower_])
        return P[:, 0, 1] - P[:, 1, 1]

    def protrusion(self, params) -> np.ndarray:
        """Upper-lip protrusion [n], mm: forward displacement from rest of its most protruding midline point.

        Measured in the face frame, i.e. relative to the rigid upper face, as
        lip protrusion is measured in articulography; the upper lip does not
        ride on the jaw, so this is rounding, not jaw retraction.
        """
        idx = [self.vermilion_[0]]
        P = self.points(params, idx)
        return P[:, 0, 2] - self.rest_[idx[0], 2]

    def lower_lip_height(self, params) -> np.ndarray:
        """Height of the lower lip's contact point at the midline above the upper incisal edge [n], mm."""
        P = self.points(params, [self.mid_lower_])
        return P[:, 0, 1] - self.upper_teeth_[1]

    def closure_limit(self, params) -> np.ndarray:
        """Largest ``lip_closure_mm`` per frame that keeps every column pair apart by the contact gap [n]."""
        q = np.array(params, float, copy=True)
        q[:, CLOSE] = 0.0
        g0 = self.pair_gaps(q)
        return np.min(g0 / self.pair_profile_[None, :] - CONTACT_GAP_MM, axis=1)


# --------------------------------------------------------------------------------------------
# phone targets
# --------------------------------------------------------------------------------------------
# target (jaw deg, closure mm, protrusion mm, spread mm, raise mm, tuck mm) and dominance of
# each parameter. Dominance: how strongly the phone holds the parameter against its neighbours
# (Cohen & Massaro 1993); low for parameters the phone does not care about.

_N = (2.5, 0.0, 0.0, 0.0, 0.0, 0.0)          # neutral consonant posture
_LOW = (0.35, 0.15, 0.1, 0.1, 0.1, 0.1)       # dominance of a phone that leaves the lips free

_TARGETS: dict[str, tuple[tuple, tuple]] = {}


def _set(labels, target, dominance):
    for lab in labels:
        _TARGETS[lab] = (tuple(float(v) for v in target), tuple(float(v) for v in dominance))


# vowels: jaw strongly dominant; rounding and spreading where the vowel has them
_set(["iy"], (2.5, 0.0, -0.8, 3.0, 0.4, 0.0), (1.0, 1.0, 0.7, 0.9, 0.3, 0.3))
_set(["ih"], (3.5, 0.0, -0.5, 2.0, 0.3, 0.0), (1.0, 1.0, 0.5, 0.7, 0.3, 0.3))
_set(["ix"], (3.0, 0.0, -0.3, 1.2, 0.2, 0.0), (0.5, 0.6, 0.2, 0.3, 0.2, 0.2))
_set(["eh"], (6.0, 0.0, -0.3, 1.8, 0.4, 0.0), (1.0, 1.0, 0.5, 0.7, 0.3, 0.3))
_set(["ae"], (9.5, -0.5, -0.3, 2.2, 0.8, 0.0), (1.0, 1.0, 0.5, 0.7, 0.4, 0.3))
_set(["aa"], (10.5, -0.5, 0.5, 0.3, 0.6, 0.0), (1.0, 1.0, 0.4, 0.4, 0.4, 0.3))
_set(["ao"], (9.0, -0.3, 3.5, -1.0, 0.5, 0.0), (1.0, 1.0, 0.8, 0.6, 0.4, 0.3))
_set(["ah"], (7.0, 0.0, 0.0, 0.6, 0.4, 0.0), (0.9, 1.0, 0.3, 0.3, 0.3, 0.3))
_set(["ax"], (4.0, 0.0, 0.0, 0.0, 0.0, 0.0), (0.4, 0.6, 0.15, 0.15, 0.15, 0.15))
_set(["ax-h"], (3.0, 0.0, 0.0, 0.0, 0.0, 0.0), (0.2, 0.4, 0.1, 0.1, 0.1, 0.1))
_set(["uw"], (3.0, 0.6, 6.5, -2.0, 0.0, 0.0), (0.9, 1.0, 1.2, 1.0, 0.3, 0.3))
_set(["ux"], (3.0, 0.5, 5.0, -1.2, 0.0, 0.0), (0.9, 1.0, 1.0, 0.8, 0.3, 0.3))
_set(["uh"], (4.5, 0.3, 4.5, -1.0, 0.0, 0.0), (0.9, 1.0, 0.9, 0.7, 0.3, 0.3))
_set(["er"], (4.0, 0.0, 3.5, -0.5, 0.5, 0.0), (0.9, 1.0, 0.8, 0.5, 0.3, 0.3))
_set(["axr"], (3.5, 0.0, 2.5, -0.3, 0.3, 0.0), (0.6, 0.6, 0.5, 0.3, 0.2, 0.2))
# diphthongs: (onset target, offset target); the same dominances for both parts
DIPHTHONGS = {
    "ey": ((6.0, 0.0, -0.3, 1.8, 0.4, 0.0), (3.0, 0.0, -0.6, 2.6, 0.4, 0.0)),
    "ay": ((10.0, -0.5, 0.3, 0.5, 0.6, 0.0), (3.0, 0.0, -0.6, 2.5, 0.4, 0.0)),
    "aw": ((10.0, -0.5, 0.3, 0.5, 0.6, 0.0), (3.5, 0.6, 5.5, -1.5, 0.0, 0.0)),
    "oy": ((7.5, -0.3, 4.5, -1.2, 0.4, 0.0), (3.0, 0.0, -0.4, 2.2, 0.4, 0.0)),
    "ow": ((7.0, 0.0, 3.5, -0.8, 0.3, 0.0), (4.0, 0.3, 6.0, -1.8, 0.0, 0.0)),
}
for _p, (_a, _b) in DIPHTHONGS.items():
    _set([_p], tuple(0.5 * (np.array(_a) + np.array(_b))), (1.0, 1.0, 1.0, 0.8, 0.3, 0.3))

# bilabials: the lips aim past contact (virtual target); the contact clamp stops them
_set(["p", "b", "m", "em", "pcl", "bcl"], (1.5, 6.0, 0.3, 0.0, 0.0, 0.0), (0.8, 5.0, 0.15, 0.15, 0.5, 0.5))
# labiodentals: lower lip to the upper incisors, upper lip a little raised
_set(["f", "v"], (1.0, 0.0, 0.0, 0.0, 1.6, 3.0), (1.5, 3.0, 0.2, 0.2, 3.0, 6.0))
# dentals, alveolars, sibilants: jaw high (close teeth for sibilants)
_set(["th", "dh"], (3.0, 0.0, 0.0, 0.3, 0.3, 0.0), (0.5, 0.2, 0.1, 0.15, 0.2, 0.2))
_set(["s", "z"], (1.5, 0.0, -0.2, 1.2, 0.3, 0.0), (0.9, 0.3, 0.2, 0.3, 0.2, 0.2))
_set(["sh", "zh", "ch", "jh"], (2.0, 0.0, 4.0, -1.0, 0.5, 0.0), (0.8, 0.3, 0.8, 0.5, 0.3, 0.2))
_set(["t", "d", "tcl", "dcl", "n", "nx", "dx", "en", "l", "el"], _N, _LOW)
_set(["k", "g", "kcl", "gcl", "ng", "eng"], (3.0, 0.0, 0.0, 0.0, 0.0, 0.0), _LOW)
_set(["r"], (3.0, 0.3, 3.0, -0.5, 0.2, 0.0), (0.4, 0.3, 0.6, 0.3, 0.2, 0.2))
_set(["w"], (2.5, 2.0, 6.5, -2.0, 0.0, 0.0), (0.5, 1.0, 1.5, 1.0, 0.3, 0.3))
_set(["y"], (2.5, 0.0, -0.5, 2.0, 0.3, 0.0), (0.5, 0.2, 0.4, 0.5, 0.2, 0.2))
_set(["hh", "hv", "q"], (3.0, 0.0, 0.0, 0.0, 0.0, 0.0), (0.05, 0.05, 0.05, 0.05, 0.05, 0.05))
# silences: jaw nearly closed, lips lightly apart, relaxed
_set(["h#", "pau"], (0.8, 1.0, 0.0, 0.0, 0.0, 0.0), (0.6, 0.6, 0.4, 0.4, 0.4, 0.4))
_set(["epi"], (1.5, 0.0, 0.0, 0.0, 0.0, 0.0), (0.05, 0.05, 0.05, 0.05, 0.05, 0.05))

assert set(_TARGETS) == set(PHONES), set(PHONES) ^ set(_TARGETS)

#: Per-instance standard deviation of each parameter's target.
TARGET_SD = np.array([0.6, 0.3, 0.5, 0.4, 0.2, 0.2])


def phone_targets(label: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean articulatory target [6] and dominance [6] of a TIMIT phone.

    Diphthongs return the mean of their onset and offset targets; see
    :data:`DIPHTHONGS` for the two parts.
    """
    t, d = _TARGETS[label]
    return np.array(t), np.array(d)
