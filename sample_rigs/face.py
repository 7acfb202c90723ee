"""A procedural adult face mesh with separate lips and an inner mouth cavity.

The mesh is one structured tube of vertex *rings* around the mouth, so it is
consistently oriented by construction and has a single boundary loop (the
outline of the face mask):

* ring ``contact`` is the lip contact line (stomion line): a closed loop of
  ``M`` vertices running from the subject's left mouth corner over the upper
  lip to the right corner and back under the lower lip;
* the rings outside it sweep the visible skin from the lips out to the face
  outline (forehead, eye sockets, nose, cheeks, chin);
* the rings inside it run back over the lips' inner (mucosal) surfaces and
  close into a mouth cavity, capped by one vertex, so that an open mouth
  shows a recess and the upper and lower lips are separate surfaces that
  meet along the contact line when the mouth closes.

Coordinates: the face frame of :mod:`lipcap.meshseq`, millimetres, x towards
the subject's left, y up, z out of the face towards the cameras. The origin
is the mouth centre: midway between the two mouth corners at rest. The lip
contact line bows forward to z of about +9 mm at the midline, the nose tip is
at about (0, 37, 29), the chin at y of about -48 mm and the top of the
forehead at +142 mm: 190 mm chin to forehead, 140 mm wide.

Every vertex carries its structured coordinates (``column``, ``ring``,
``dist_mm``), which :mod:`sample_rigs.articulation` uses to build smooth
displacement fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sample_rigs.render import vertex_normals

__all__ = ["Face", "build_face", "identity_offsets", "MOUTH_HALF_WIDTH_MM", "REST_GAP_MM", "JAW_HINGE_MM", "UPPER_TEETH_MM"]

#: Half the mouth width (corner to centre) at rest, mm.
MOUTH_HALF_WIDTH_MM = 25.0
#: Inner-lip gap at the midline at rest (lips lightly parted), mm.
REST_GAP_MM = 1.5
#: A point on the jaw's hinge axis (the condyles; the axis is parallel to x), mm.
JAW_HINGE_MM = np.array([0.0, 38.0, -78.0])
#: Mid-point of the upper incisors' cutting edge in the rigid upper-face frame, mm.
UPPER_TEETH_MM = np.array([0.0, -1.0, -3.0])

_OUTLINE_CENTRE_Y = 47.0
_OUTLINE_HALF_WIDTH = 70.0
_OUTLINE_HALF_HEIGHT = 95.0
_LIP_ZONE_MM = 14.0


@dataclass
class Face:
    """A face mesh at rest and its structure.

    Attributes
    ----------
    vertices : ndarray [V, 3] float64
        Rest shape, mm, face frame (origin at the mouth centre, see module notes).
    faces : ndarray [T, 3] int32
        Triangles, counter-clockwise seen from outside (normals point out of
        the skin, and into the open space of the mouth cavity).
    groups : dict of str to int ndarray
        ``lips``, ``inner_lips`` (the contact ring, in column order),
        ``upper_lip``, ``lower_lip``, ``mouth_corners`` (left, right),
        ``upper_face`` (rigid: forehead, nose bridge, upper cheeks),
        ``jaw`` (moves with the mandible), ``skin`` (outer visible surface),
        ``cavity`` (inner lip surfaces and mouth cavity), ``nose``, ``chin``.
    n_columns : int
        Vertices per ring ``M`` (a multiple of 4).
    n_rings : int
        Number of rings; vertex ``r * M + k`` is ring ``r``, column ``k``; the
        last vertex caps the cavity.
    contact_ring : int
        Ring index of the lip contact line.
    column, ring : ndarray [V] int
        Structured coordinates (the cap has column -1).
    dist_mm : ndarray [V] float
        Distance from the contact line along the vertex's column, mm:
        positive on the skin, negative inside the mouth.
    side : ndarray [V] int
        +1 on upper-lip columns, -1 on lower-lip columns, 0 on the corners.
    profile : ndarray [V] float
        The column's closing profile ``p`` in [0, 1]: 1 at the midline, 0 at
        the corners (the rest gap there is ``REST_GAP_MM * p``).
    column_x : ndarray [V] float
        Rest x of the column's contact-line vertex, mm.
    landmarks : dict of str to ndarray [3]
        ``jaw_hinge``, ``upper_teeth``, ``nose_tip``, ``chin``, ``nasion``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    groups: dict
    n_columns: int
    n_rings: int
    contact_ring: int
    column: np.ndarray
    ring: np.ndarray
    dist_mm: np.ndarray
    side: np.ndarray
    profile: np.ndarray
    column_x: np.ndarray
    landmarks: dict = field(default_factory=dict)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    def ring_indices(self, r: int) -> np.ndarray:
        """Vertex indices of ring ``r`` in column order."""
        return r * self.n_columns + np.arange(self.n_columns)

    def contact_pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Facing vertices of the contact line.

        Returns
        -------
        upper, lower : int ndarray [M/2 - 1]
            The upper-lip and lower-lip contact vertices of each column pair
            (same rest x).
        profile : ndarray [M/2 - 1]
            Their closing profile ``p`` (1 at the midline).
        """
        m = self.n_columns
        k = np.arange(1, m // 2)
        base = self.contact_ring * m
        up, lo = base + k, base + (m - k)
        return up, lo, self.profile[up]

    @property
    def midline(self) -> tuple[int, int]:
        """Indices of the upper and lower contact vertices at the midline."""
        m = self.n_columns
        base = self.contact_ring * m
        return base + m // 4, base + 3 * m // 4

    def vermilion_midline(self) -> tuple[int, int]:
        """Indices of the most protruding upper- and lower-lip vertices at the midline."""
        m = self.n_columns
        out = []
        for k in (m // 4, 3 * m // 4):
            idx = np.arange(self.contact_ring, self.n_rings) * m + k
            idx = idx[self.dist_mm[idx] <= 10.0]
            out.append(int(idx[np.argmax(self.vertices[idx, 2])]))
        return out[0], out[1]


def _smoothstep(x, a, b):
    t = np.clip((np.asarray(x, float) - a) / (b - a), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _gauss(x, y, x0, y0, amp, sx, sy):
    return amp * np.exp(-0.5 * (((x - x0) / sx) ** 2 + ((y - y0) / sy) ** 2))


def face_depth(x, y):
    """Depth z (mm) of the skin without the lips, at face-frame (x, y) in mm.

    A smooth sum of an ellipsoidal base and Gaussian features: nose (bridge,
    tip, alae, columella), eye sockets and lids, brow ridge, cheekbones,
    cheeks, the area between nose and mouth, mentolabial sulcus and chin.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    q = 1.0 - (x / 78.0) ** 2 - ((y - 40.0) / 118.0) ** 2
    # soft floor keeps the base smooth and finite beyond the ellipsoid
    q = 0.5 * (q + np.sqrt(q * q + 0.02**2)) + 0.01
    z = -85.0 + 92.0 * np.sqrt(q)
    ax = np.abs(x)
    z += nose_height(x, y)
    z += _gauss(ax, y, 33, 78, -10.0, 13.0, 9.0)      # eye sockets
    z += _gauss(ax, y, 33, 77, 5.5, 8.0, 5.0)         # eyelids over the eyeballs
    z += _gauss(ax, y, 30, 94, 4.0, 17.0, 6.0)        # brow ridge
    z += _gauss(ax, y, 45, 55, 5.0, 11.0, 11.0)       # cheekbones
    z += _gauss(ax, y, 37, 22, 3.0, 13.0, 13.0)       # cheeks
    z += _gauss(x, y, 0, 12, 3.0, 17.0, 7.0)          # upper lip area
    z += _gauss(x, y, 0, -17, -2.5, 14.0, 4.0)        # mentolabial sulcus
    z += _gauss(x, y, 0, -35, 9.0, 16.0, 9.0)         # chin
    return z


def nose_height(x, y):
    """Height (mm) of the nose above the face's base surface: bridge, tip, alae, columella."""
    ax = np.abs(x)
    z = _gauss(x, y, 0, 35, 15.0, 8.5, 7.5)           # nose tip
    z += _gauss(x, y, 0, 51, 11.0, 6.5, 11.0)         # nose bridge
    z += _gauss(x, y, 0, 68, 5.0, 7.0, 9.0)           # upper bridge
    z += _gauss(ax, y, 14, 30, 6.0, 5.5, 5.0)         # alae
    z += _gauss(x, y, 0, 26, 5.0, 4.0, 3.5)           # columella
    return z


def _lip_bulge(d, upper):
    """Forward bulge of the lips (mm) at distance ``d`` (mm) from the contact line."""
    if upper:
        return 6.0 * np.exp(-(((d - 3.0) / 4.5) ** 2))
    b0u = 6.0 * np.exp(-((3.0 / 4.5) ** 2))
    b0l = 6.5 * np.exp(-((4.0 / 5.5) ** 2))
    return 6.5 * np.exp(-(((d - 4.0) / 5.5) ** 2)) + (b0u - b0l) * np.exp(-((d / 2.0) ** 2))


def _grid_size(n_vertices: int) -> tuple[int, int]:
    """Columns M (a multiple of 4) and rings R: the smallest R*M + 1 >= n_vertices of good aspect.

    Ties go to the aspect closest to the reference grid (71 rings x 60
    columns). Idempotent: a face built for the count this returns has the
    same grid, so ``build_face(n_vertices=len(sequence_vertices))`` rebuilds
    the topology of any sequence the generator wrote.
    """
    ratio = 71.0 / 60.0
    best = None
    for m in range(16, 4 * int(np.sqrt(n_vertices)) + 8, 4):
        r = max(14, -(-(n_vertices - 1) // m))
        score = abs(np.log(r / m / ratio))
        if score < 0.35:
            key = (r * m, score)
            if best is None or key < best[0]:
                best = (key, m, r)
    if best is None:  # pragma: no cover - every count >= 600 has a candidate
        raise ValueError(f"no ring grid for {n_vertices} vertices")
    return best[1], best[2]


def build_face(*, n_vertices: int = 4261, subject: int = 0) -> Face:
    """Build the procedural face mesh at rest.

    Parameters
    ----------
    n_vertices : int, keyword-only
        Requested vertex count (the paper's 4,261 by default). The mesh has
        exactly this many vertices when ``n_vertices - 1`` factors into a
        ring grid of good aspect; otherwise the nearest larger count.
    subject : int, keyword-only
        The individual (identity seed): 0 is the base face; any other value
        adds smooth shape offsets of a few millimetres (:func:`identity_offsets`:
        nose, jaw width, lip thickness, cheeks, chin). Triangles, vertex
        groups and structured coordinates are those of the base face for
        every subject, so vertex ``i`` is the same anatomical point on all
        of them.

    Returns
    -------
    Face

    Notes
    -----
    Built by hand because no library builds an articulated face: the skin is
    a smooth analytic height field sampled on a structured ring grid around
    the mouth; the lips' inner surfaces and the cavity are offset rings
    behind the contact line (see the module docstring).
    """
    if n_vertices < 600:
        raise ValueError(f"n_vertices must be at least 600, got {n_vertices}")
    if isinstance(subject, bool) or int(subject) != subject or subject < 0:
        raise ValueError(f"subject must be a non-negative integer, got {subject!r}")
    W = MOUTH_HALF_WIDTH_MM
    fuller = 1.0
    m, n_rings = _grid_size(n_vertices)
    n_in = max(6, int(round(0.155 * n_rings)))
    n_mucosa = max(2, int(round(n_in * 4 / 11)))
    n_cav = n_in - n_mucosa
    n_out = n_rings - n_in
    n_lipz = max(5, int(round(0.23 * n_out)))

    k = np.arange(m)
    half = m // 2
    upper = (k > 0) & (k < half)
    lower = k > half
    side = np.where(upper, 1, np.where(lower, -1, 0))
    # uniform x along the contact line, mirrored for the lower lip
    kk = np.where(k <= half, k, m - k)
    cx = W * (1.0 - 4.0 * kk / m)
    prof = np.sqrt(np.clip(1.0 - (cx / W) ** 2, 0.0, 1.0))
    cy = side * 0.5 * REST_GAP_MM * prof
    taper = prof**0.6
    cz = face_depth(cx, 0.0) + _lip_bulge(0.0, True) * taper * fuller

    # Each column leaves the contact line along a straight line that is normal to the
    # ellipse (A, B) through which it passes; the contact line, that ellipse and the
    # rings between them are nested ellipses in the same parameter, and beyond it the
    # normals of an ellipse never cross, so the skin grid cannot fold.
    tt = np.arctan2(side * prof, cx / W)
    eps = 0.5 * REST_GAP_MM
    B = 10.0
    A = 0.5 * (W + np.sqrt(W * W + 4.0 * B * (B - eps)))
    dx_, dy_ = B * np.cos(tt), A * np.sin(tt)
    nn = np.hypot(dx_, dy_)
    dx_, dy_ = dx_ / nn, dy_ / nn

    def outline_f(x, y):
        yy = (y - _OUTLINE_CENTRE_Y) / _OUTLINE_HALF_HEIGHT
        a_out = _OUTLINE_HALF_WIDTH * np.where(yy < 0, 1.0 - 0.42 * yy * yy, 1.0)
        return (x / a_out) ** 2 + yy * yy - 1.0

    lo_, hi_ = np.zeros(m), np.full(m, 400.0)
    for _ in range(60):
        mid = 0.5 * (lo_ + hi_)
        inside = outline_f(cx + mid * dx_, cy + mid * dy_) < 0
        lo_ = np.where(inside, mid, lo_)
        hi_ = np.where(inside, hi_, mid)
    L = 0.5 * (lo_ + hi_)

    def column_xy(d):
        return cx + d * dx_, cy + d * dy_

    V = np.zeros((n_rings * m + 1, 3))
    dist = np.zeros(n_rings * m + 1)
    # -- skin rings: i = 0 (contact) .. n_out - 1 (outline)
    for i in range(n_out):
        if i < n_lipz:
            d = _LIP_ZONE_MM * (i / n_lipz) ** 1.25 * np.ones(m)
        else:
            d = _LIP_ZONE_MM + (L - _LIP_ZONE_MM) * (i - n_lipz) / (n_out - 1 - n_lipz)
        x, y = column_xy(d)
        if i == 0:
            z = cz
        else:
            bul = np.where(side >= 0, _lip_bulge(d, True), _lip_bulge(d, False)) * taper * fuller
            z = face_depth(x, y) + bul
        r = n_in + i
        V[r * m : (r + 1) * m] = np.stack([x, y, z], 1)
        dist[r * m : (r + 1) * m] = d

    # -- inner rings: mucosa then cavity, j = 1 .. n_in (ring n_in - j)
    mz = np.array([0.0, -1.2, -3.0, -5.5, -8.5])
    my = np.array([0.0, 0.5, 1.8, 3.8, 6.0])
    mxs = np.array([1.0, 0.985, 0.965, 0.94, 0.91])
    cz_mid = cz[half // 2]
    cav_t = np.linspace(0.0, 1.0, 8)
    cav_z = cz_mid - 8.5 - np.array([2.5, 5.0, 9.0, 14.0, 21.0, 28.0, 34.0, 38.0])
    cav_w = np.array([22.5, 23.0, 23.0, 21.5, 18.0, 13.0, 7.0, 2.5])
    cav_h = np.array([8.0, 10.5, 12.5, 14.0, 13.0, 10.0, 6.0, 2.0])
    cav_yc = np.array([0.0, -0.5, -1.0, -1.5, -1.5, -1.5, -1.5, -1.5])
    prev = V[n_in * m : (n_in + 1) * m].copy()
    path = np.zeros(m)
    sp = prof**0.5
    for j in range(1, n_in + 1):
        if j <= n_mucosa:
            t = j / n_mucosa * 4.0
            dz, dy, sx = np.interp(t, np.arange(5), mz), np.interp(t, np.arange(5), my), np.interp(t, np.arange(5), mxs)
            x = cx * sx
            y = cy + side * dy * sp
            z = cz + dz
        else:
            t = (j - n_mucosa - 1) / max(1, n_cav - 1)
            zc, wc, hc, yc = (np.interp(t, cav_t, a) for a in (cav_z, cav_w, cav_h, cav_yc))
            x = wc * cx / W
            y = yc + side * hc * sp
            z = zc + (cz - cz_mid) * (1.0 - t) ** 2
        P = np.stack([x, y, z], 1)
        path += np.linalg.norm(P - prev, axis=1)
        prev = P
        r = n_in - j
        V[r * m : (r + 1) * m] = P
        dist[r * m : (r + 1) * m] = -path
    cap = n_rings * m
    V[cap] = [0.0, -1.5, cav_z[-1] - 1.5]
    dist[cap] = -(path.mean() + np.linalg.norm(V[cap] - prev.mean(0)))

    # the origin: midway between the mouth corners at rest
    V[:, 2] -= 0.5 * (V[n_in * m, 2] + V[n_in * m + half, 2])
    cz_mid = V[n_in * m + half // 2, 2]

    # -- triangles: quad strips between consecutive rings, split on the shorter diagonal
    tris = []
    for r in range(n_rings - 1):
        a = r * m + k
        b = r * m + (k + 1) % m
        c = (r + 1) * m + (k + 1) % m
        d_ = (r + 1) * m + k
        diag_ac = np.linalg.norm(V[a] - V[c], axis=1)
        diag_bd = np.linalg.norm(V[b] - V[d_], axis=1)
        use_ac = diag_ac <= diag_bd
        tris.append(np.where(use_ac[:, None], np.stack([a, b, c], 1), np.stack([a, b, d_], 1)))
        tris.append(np.where(use_ac[:, None], np.stack([a, c, d_], 1), np.stack([b, c, d_], 1)))
    tris.append(np.stack([np.full(m, cap), (k + 1) % m, k], 1))
    F = np.concatenate(tris).astype(np.int32)
    # orient outwards: the forehead's normal must point towards +z
    skin_v = np.arange(n_in * m, cap)
    fh = skin_v[np.argmin(np.hypot(V[skin_v, 0], V[skin_v, 1] - 110.0))]  # mid-forehead
    t_fh = np.nonzero((F == fh).any(1))[0]
    nrm = np.cross(V[F[t_fh, 1]] - V[F[t_fh, 0]], V[F[t_fh, 2]] - V[F[t_fh, 0]]).sum(0)
    if nrm[2] < 0:
        F = F[:, ::-1].copy()

    column = np.concatenate([np.tile(k, n_rings), [-1]])
    ring = np.concatenate([np.repeat(np.arange(n_rings), m), [-1]])
    side_v = np.concatenate([np.tile(side, n_rings), [0]])
    prof_v = np.concatenate([np.tile(prof, n_rings), [0.0]])
    colx_v = np.concatenate([np.tile(cx, n_rings), [0.0]])

    face = Face(
        vertices=V, faces=F, groups={}, n_columns=m, n_rings=n_rings, contact_ring=n_in,
        column=column, ring=ring, dist_mm=dist, side=side_v, profile=prof_v, column_x=colx_v,
    )
    face.groups = _groups(face, W)  # on the base shape: the same groups for every subject
    if subject:
        V += identity_offsets(face, subject)  # the contact line (column_x) does not move
    nose_tip = int(np.argmax(np.where(V[:, 1] > 20, V[:, 2], -np.inf)))
    chin = int(np.argmin(np.where((np.abs(V[:, 0]) < 3) & (ring >= n_in), V[:, 1], np.inf)))
    nasion = int(np.argmin(np.where((ring >= n_in) & (np.abs(V[:, 0]) < 4) & (V[:, 1] > 60) & (V[:, 1] < 90), V[:, 2], np.inf)))
    face.landmarks = {
        "jaw_hinge": JAW_HINGE_MM.copy(),
        "upper_teeth": UPPER_TEETH_MM + [0.0, 0.0, cz_mid],
        "nose_tip": V[nose_tip].copy(),
        "chin": V[chin].copy(),
        "nasion": V[nasion].copy(),
    }
    return face


def identity_offsets(face: Face, subject: int) -> np.ndarray:
    """Smooth shape offsets [V, 3] (mm) that turn the base face into individual ``subject``.

    Each skin vertex moves along the base face's normal by a smooth height
    field, the sum of seeded features (amplitudes standard normal, clipped
    to +-2.5): nose height (about 1.5 mm at the tip per unit), alae, jaw
    width (the sides of the lower face, about 1.5 mm per unit), lip
    thickness (the vermilion bulge, about 0.5 mm per unit, none at the
    contact line), cheek fullness and chin projection (about 1.8 mm per
    unit). Moving along the normal changes the shape without sliding skin
    along the surface, so vertex ``i`` stays the same anatomical point; the
    lip contact line, the inner lips and the cavity do not move.
    """
    rng = np.random.default_rng([int(subject), 0x1D3A7])
    a = np.clip(rng.normal(0.0, 1.0, 6), -2.5, 2.5)
    V = face.vertices
    x, y = V[:, 0], V[:, 1]
    ax = np.abs(x)
    d = face.dist_mm
    h = 0.1 * a[0] * nose_height(x, y)                                  # nose height
    h += _gauss(ax, y, 14, 30, 0.8 * a[1], 6.0, 6.0)                    # alae
    h += 1.5 * a[2] * _smoothstep(ax, 35.0, 60.0) * _smoothstep(-y, 5.0, 35.0)  # jaw width
    lip = np.where(face.side >= 0, _lip_bulge(np.maximum(d, 0.0), True), _lip_bulge(np.maximum(d, 0.0), False))
    h += 0.09 * a[3] * face.profile**0.6 * lip * _smoothstep(d, 0.0, 5.0)  # lip thickness
    h += _gauss(ax, y, 40, 18, 1.8 * a[4], 14.0, 14.0)                  # cheeks
    h += _gauss(x, y, 0, -35, 1.8 * a[5], 16.0, 9.0)                    # chin
    h[face.ring <= face.contact_ring] = 0.0  # the contact line, inner lips and cavity stay
    return h[:, None] * vertex_normals(V, face.faces)


def _groups(face: Face, W: float) -> dict:
    V = face.vertices
    m, c = face.n_columns, face.contact_ring
    skin = np.arange(c * m, face.n_rings * m)
    cavity = np.concatenate([np.arange(0, c * m), [face.n_rings * m]])
    contact = face.ring_indices(c)
    d = face.dist_mm
    x, y = V[:, 0], V[:, 1]
    is_skin = face.ring >= c
    lips = np.nonzero(is_skin & (d <= 10.0) & (np.abs(x) <= W + 2.0))[0]
    mucosa1 = face.ring_indices(c - 1)
    lips = np.union1d(lips, mucosa1)
    upper_lip = lips[face.side[lips] > 0]
    lower_lip = lips[face.side[lips] < 0]
    corners = np.array([c * m, c * m + m // 2])
    upper_face = np.nonzero(is_skin & (y >= 35.0))[0]
    from sample_rigs.articulation import jaw_weights  # local: articulation imports face

    wj = jaw_weights(face)
    jaw = np.nonzero(wj >= 0.5)[0]
    nose = np.nonzero(is_skin & (nose_height(x, y) > 2.5))[0]
    chin = np.nonzero(is_skin & (y < -22) & (np.abs(x) < 25))[0]
    return {
        "lips": lips, "inner_lips": contact, "upper_lip": upper_lip, "lower_lip": lower_lip,
        "mouth_corners": corners, "upper_face": upper_face, "jaw": jaw, "skin": skin,
        "cavity": cavity, "nose": nose, "chin": chin,
    }
