"""Small synthetic talkers written as mesh sequences, with the seeds the tests use.

:func:`make_talker`: a grid face whose lips follow second-order (critically
damped) articulator dynamics driven by per-phone targets, so trajectories
overshoot and curve between the phone mid-points as real ones do.
:func:`ring_talker`: a rigid upper face and an outer and inner lip ring whose
aperture follows sums of sinusoids, with rigid head motion.
"""

import numpy as np
from scipy.spatial import Delaunay
from scipy.spatial.transform import Rotation

from lipcap.meshseq import Sentence, write_mesh_sequence
from lipcap.phones import Phone

# phone -> (jaw opening, rounding, upper-lip raise) articulatory targets
ARTIC = {
    "aa": (1.0, 0.0, 0.3), "ae": (0.8, -0.3, 0.4), "iy": (0.25, -0.8, 0.2), "uw": (0.3, 1.0, 0.0),
    "ow": (0.6, 0.8, 0.1), "eh": (0.6, -0.4, 0.3), "ah": (0.7, 0.0, 0.2), "er": (0.4, 0.6, 0.2),
    "b": (-0.1, 0.0, -0.2), "p": (-0.1, 0.0, -0.2), "m": (-0.05, 0.0, -0.1), "f": (0.1, -0.2, -0.4),
    "v": (0.1, -0.2, -0.4), "w": (0.15, 1.1, 0.0), "s": (0.15, -0.6, 0.3), "t": (0.2, -0.2, 0.2),
    "d": (0.2, -0.2, 0.2), "k": (0.35, 0.0, 0.1), "l": (0.35, -0.1, 0.2), "r": (0.3, 0.7, 0.1),
    "sh": (0.2, 0.9, 0.3), "n": (0.25, -0.2, 0.1), "h#": (0.0, 0.0, 0.0),
}
VOW = ["aa", "ae", "iy", "uw", "ow", "eh", "ah", "er"]
CON = ["b", "p", "m", "f", "v", "w", "s", "t", "d", "k", "l", "r", "sh", "n"]


def _mesh():
    gx, gy = np.meshgrid(np.linspace(-30, 30, 9), np.linspace(-25, 25, 9))
    xy = np.c_[gx.ravel(), gy.ravel()]
    z = 20 * np.exp(-(xy ** 2).sum(1) / 900.0)
    rest = np.c_[xy, z]
    faces = Delaunay(xy).simplices.astype(np.int32)
    r = np.hypot(xy[:, 0] / 1.4, xy[:, 1])
    lips = np.flatnonzero(r < 13)
    groups = {"lips": lips, "inner_lips": lips[np.abs(xy[lips, 1]) < 4], "upper_face": np.flatnonzero(xy[:, 1] > 20)}
    return rest, faces, groups


def _deform(rest, a):
    """Meshes [n, V, 3] from articulator trajectories a [n, 3], with a non-linear term."""
    x, y = rest[:, 0], rest[:, 1]
    near = np.exp(-(x ** 2 + y ** 2) / 400.0)
    lower = (y < 0) * np.exp(-(x ** 2) / 600.0)
    upper = (y > 0) * near
    o, rd, up = a[:, :1], a[:, 1:2], a[:, 2:3]
    out = np.repeat(rest[None], a.shape[0], axis=0).astype(np.float64)
    out[:, :, 1] += -8.0 * o * lower + 3.0 * up * upper
    out[:, :, 0] += -4.0 * rd * near * np.sign(x) * np.minimum(np.abs(x) / 10, 1)
    out[:, :, 2] += 5.0 * rd * near + 2.5 * (o ** 2) * lower
    return out.astype(np.float32)


def _sentence_phones(rng):
    phones, t = [Phone(0.0, 0.12, "h#")], 0.12
    for _ in range(int(rng.integers(6, 11))):
        for lab in (rng.choice(CON), rng.choice(VOW)):
            d = float(rng.uniform(0.05, 0.09) if lab in CON else rng.uniform(0.08, 0.16))
            phones.append(Phone(t, t + d, str(lab)))
            t += d
    phones.append(Phone(t, t + 0.15, "h#"))
    return phones


def _articulate(phones, n, fps=60.0, omega=38.0):
    """Critically damped second-order response to the phones' step targets."""
    tgt = np.zeros((n, 3))
    times = np.arange(n) / fps
    for p in phones:
        tgt[(times >= p.start) & (times < p.end)] = ARTIC[p.label]
    dt = 1.0 / fps / 8
    x, v = tgt[0].copy(), np.zeros(3)
    out = np.zeros((n, 3))
    for i in range(n):
        for _ in range(8):
            acc = omega ** 2 * (tgt[i] - x) - 2 * omega * v
            v += acc * dt
            x += v * dt
        out[i] = x
    return out


def make_talker(path, *, seed, n_sentences):
    rng = np.random.default_rng(seed)
    rest, faces, groups = _mesh()
    verts, sents, pos = [], [], 0
    for i in range(n_sentences):
        ph = _sentence_phones(rng)
        n = int(round(ph[-1].end * 60))
        verts.append(_deform(rest, _articulate(ph, n)))
        sents.append(Sentence(f"s{seed}_{i:03d}", pos, n, text="", phones=ph))
        pos += n
    return write_mesh_sequence(path, np.concatenate(verts), faces, groups, sentences=sents)


def ring_talker(path, *, n_sentences=4, frames=200, seed=0, head=True, noise=0.01, offset=0.0):
    """Face points: a rigid upper face, an outer and an inner lip ring.

    The inner-lip gap (aperture) and a protrusion follow sums of sinusoids;
    the whole head moves rigidly. Returns the path and the head-free frames.
    """
    rng = np.random.default_rng(seed)
    nu, nl, ni = 60, 40, 24
    th, ph = rng.uniform(0, np.pi, nu), rng.uniform(0, 2 * np.pi, nu)
    upper = np.c_[48 * np.cos(ph) * np.sin(th), 30 + 30 * np.cos(th), 20 * np.sin(ph) * np.sin(th)]
    a1, a2 = np.linspace(0, 2 * np.pi, nl, endpoint=False), np.linspace(0, 2 * np.pi, ni, endpoint=False)
    base = np.vstack([upper, np.c_[25 * np.cos(a1), 8 * np.sin(a1), np.full(nl, 5.0)],
                      np.c_[20 * np.cos(a2), 2 * np.sin(a2), np.full(ni, 4.0)]])
    V = base.shape[0]
    faces = np.array([[i, i + 1, i + 2] for i in range(V - 2)], np.int32)
    groups = {"upper_face": np.arange(nu), "lips": np.arange(nu, nu + nl), "inner_lips": np.arange(nu + nl, V)}
    lower = np.zeros(V, bool)
    lower[nu:] = base[nu:, 1] < 0
    upper_lip = np.zeros(V, bool)
    upper_lip[nu:] = base[nu:, 1] >= 0
    clean, moved, sents, aps = [], [], [], []
    for s in range(n_sentences):
        t = np.arange(frames) / 60.0
        f = rng.uniform(2.5, 4.5)
        a = np.maximum(6 + 5 * np.sin(2 * np.pi * f * t + rng.uniform(0, 6)) + np.sin(2 * np.pi * 1.3 * f * t), 0) + offset * s
        p = 2 * np.sin(2 * np.pi * 0.7 * f * t + 1.0)
        X = np.repeat(base[None], frames, 0)
        X[:, lower, 1] -= 0.5 * a[:, None]
        X[:, upper_lip, 1] += 0.2 * a[:, None]
        X[:, nu:, 2] += p[:, None]
        X[:, nu:, 0] *= (1 - 0.02 * p)[:, None]
        clean.append(X.copy())
        if head:
            R = Rotation.from_rotvec(0.05 * np.c_[np.sin(0.5 * t + s), np.sin(0.3 * t + 2 * s), np.sin(0.4 * t)]).as_matrix()
            X = np.einsum("nij,nvj->nvi", R, X) + 3 * np.c_[np.sin(t + s), np.cos(0.7 * t), np.sin(0.2 * t)][:, None]
        moved.append(X + noise * rng.standard_normal(X.shape))
        da = np.diff(a)
        phones = [Phone((i - 1) / 60, (i + 1) / 60, "p" if da[i - 1] < 0 <= da[i] else "aa")
                  for i in range(1, frames - 1) if (da[i - 1] < 0 <= da[i]) or (da[i - 1] > 0 >= da[i])]
        sents.append(Sentence(f"s{s:03d}", s * frames, frames, "", phones))
        aps.append(a)
    write_mesh_sequence(path, np.concatenate(moved), faces, groups, sentences=sents,
                        extras={"aperture_mm": np.concatenate(aps)})
    return path, np.concatenate(clean)
