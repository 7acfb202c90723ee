"""Articulator trajectories: dominance blending, second-order dynamics, hard constraints.

A sentence's timed phones become parameter trajectories in three steps:

1. **Coarticulation** (:func:`blend_targets`): every phone instance has a
   target and a dominance for each parameter; the dominance is flat over the
   core of the phone and falls off exponentially before (anticipation) and
   after (carry-over) it; the planned trajectory is the dominance-weighted
   mean of the targets (Cohen and Massaro 1993).
2. **Inertia** (:func:`critically_damped`): each parameter follows its plan
   through a causal critically damped second-order system (a double pole
   at ``exp(-omega / fps)``), the plan being issued ``2 / omega`` ahead to
   make up for the system's lag, as a motor plan anticipates.
3. **Constraints** (:func:`enforce_constraints`): where speech has hard
   targets (lips meet for /p b m/, lips open wide for open vowels, the lower
   lip reaches the upper incisors for /f v/) a smooth Gaussian correction is
   added to the responsible parameter until the target holds at the phone's
   mid-point; finally the lip closure is clamped at contact, so lips that
   aim past each other (as real lips do for bilabials) stop when they touch
   and never interpenetrate.

References
----------
Cohen, M. M., & Massaro, D. W. (1993). Modeling coarticulation in synthetic
visual speech. In *Models and Techniques in Computer Animation*, 139-156.
Saltzman, E. L., & Munhall, K. G. (1989). A dynamical approach to gestural
patterning in speech production. Ecological Psychology 1(4), 333-382.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter, lfilter_zi

from sample_rigs.articulation import CLOSE, DIPHTHONGS, JAW, OPEN_VOWELS, TARGET_SD, TUCK, LipModel, phone_targets

__all__ = [
    "OMEGA", "ANTICIPATION_S", "CARRYOVER_S", "BILABIAL_LABELS", "LABIODENTAL_LABELS",
    "OPEN_VOWEL_MIN_MM", "phone_instances", "blend_targets", "critically_damped", "enforce_constraints",
    "trajectories",
]

#: Natural frequency (rad/s) of each parameter's critically damped response.
OMEGA = np.array([2 * np.pi * 4.0, 2 * np.pi * 7.5, 2 * np.pi * 3.5, 2 * np.pi * 4.0, 2 * np.pi * 5.0, 2 * np.pi * 6.0])
#: Decay time (s) of each parameter's dominance before a phone (anticipatory coarticulation).
ANTICIPATION_S = np.array([0.07, 0.03, 0.12, 0.08, 0.05, 0.04])
#: Decay time (s) of each parameter's dominance after a phone (carry-over coarticulation).
CARRYOVER_S = np.array([0.06, 0.02, 0.08, 0.06, 0.04, 0.03])

BILABIAL_LABELS = ("p", "b", "m", "em", "pcl", "bcl")
LABIODENTAL_LABELS = ("f", "v")
#: The aperture (mm) the constraint step guarantees at open-vowel mid-points.
OPEN_VOWEL_MIN_MM = 8.5
_LABIODENTAL_TOL_MM = 0.3


def phone_instances(phones, rng=None):
    """Targets and dominances of each phone instance, with per-instance variation.

    Parameters
    ----------
    phones : list of Phone
    rng : numpy.random.Generator, optional
        Varies each instance's targets (normal, :data:`TARGET_SD`) and
        dominances (log-normal, 15 %); ``None`` gives the mean targets.

    Returns
    -------
    centres, halfwidths : ndarray [K]
        Each target's centre and core half-width, s (diphthongs give two).
    targets, dominance : ndarray [K, 6]
    """
    cen, hw, tg, dm = [], [], [], []
    for ph in phones:
        t, d = phone_targets(ph.label)
        dur = ph.end - ph.start
        if ph.label in DIPHTHONGS:
            parts = [(ph.start + 0.25 * dur, np.array(DIPHTHONGS[ph.label][0])),
                     (ph.start + 0.8 * dur, np.array(DIPHTHONGS[ph.label][1]))]
            widths = [0.15 * dur, 0.1 * dur]
        else:
            parts = [(ph.start + 0.5 * dur, t)]
            widths = [0.3 * dur]
        for (c, tgt), w in zip(parts, widths):
            tgt = np.array(tgt, float)
            dd = np.array(d, float)
            if rng is not None:
                tgt = tgt + rng.normal(0.0, 1.0, 6) * TARGET_SD
                dd = dd * np.exp(rng.normal(0.0, 0.15, 6))
            cen.append(c)
            hw.append(w)
            tg.append(tgt)
            dm.append(dd)
    return np.array(cen), np.array(hw), np.array(tg), np.array(dm)


def blend_targets(times, centres, halfwidths, targets, dominance, *, anticipation=ANTICIPATION_S,
                  carryover=CARRYOVER_S):
    """Dominance-weighted blend of phone targets (Cohen and Massaro 1993).

    Parameters
    ----------
    times : ndarray [n]
        Seconds; may differ per parameter when given as [n, 6].
    centres, halfwidths : ndarray [K]
    targets, dominance : ndarray [K, 6]
    anticipation, carryover : ndarray [6], keyword-only
        Exponential decay times before and after each phone's core, s.

    Returns
    -------
    ndarray [n, 6]
        The planned parameter trajectories.

    Notes
    -----
    ``D_k(t) = alpha_k exp(-max(0, |t - c_k| - h_k) / tau)``, ``tau`` the
    anticipation time before the core and the carry-over time after it; the
    plan is ``sum_k D_k T_k / sum_k D_k``.
    """
    t = np.asarray(times, float)
    if t.ndim == 1:
        t = np.repeat(t[:, None], 6, axis=1)
    off = t[:, None, :] - centres[None, :, None]                    # [n, K, 6]
    outside = np.maximum(np.abs(off) - halfwidths[None, :, None], 0.0)
    tau = np.where(off < 0, anticipation[None, None, :], carryover[None, None, :])
    D = dominance[None] * np.exp(-outside / tau) + 1e-12
    return (D * targets[None]).sum(1) / D.sum(1)


def critically_damped(u, omega, fps, *, x0=None):
    """Causal critically damped second-order response to the input ``u``.

    Parameters
    ----------
    u : ndarray [n, P]
    omega : ndarray [P]
        Natural frequencies, rad/s.
    fps : float
    x0 : ndarray [P], optional
        Rest state (position, zero velocity); ``u[0]`` by default.

    Returns
    -------
    ndarray [n, P]

    Notes
    -----
    Two cascaded first-order sections with the same pole ``a = exp(-omega / fps)``,
    ``H(z) = (1 - a)^2 / (1 - a z^-1)^2``, the impulse-invariant form of
    ``x'' + 2 omega x' + omega^2 x = omega^2 u``; unit gain at rest.
    """
    u = np.asarray(u, float)
    out = np.empty_like(u)
    for j in range(u.shape[1]):
        a = float(np.exp(-omega[j] / fps))
        b, den = [(1.0 - a) ** 2], [1.0, -2.0 * a, a * a]
        start = u[0, j] if x0 is None else x0[j]
        out[:, j], _ = lfilter(b, den, u[:, j], zi=lfilter_zi(b, den) * start)
    return out


def _mid_frames(ph, fps, n):
    m = 0.5 * (ph.start + ph.end) * fps
    return sorted({min(max(int(np.floor(m)), 0), n - 1), min(max(int(np.ceil(m)), 0), n - 1)})


def enforce_constraints(params, phones, model: LipModel, fps, *, iterations=20):
    """Add smooth corrections until the hard articulatory targets hold, then clamp at contact.

    Parameters
    ----------
    params : ndarray [n, 6]
        Trajectories after the dynamics (modified copy returned).
    phones : list of Phone
        Times in seconds from the first frame (frame ``i`` is at ``i / fps``).
    model : LipModel
    fps : float

    Returns
    -------
    ndarray [n, 6]

    Notes
    -----
    * /p b m/ (and closures ``pcl bcl``, syllabic ``em``): the closure must
      exceed the contact limit by 0.3 mm at the mid-point frames, so after the
      clamp the lips touch (gap :data:`~sample_rigs.articulation.CONTACT_GAP_MM`
      where they meet first);
    * open vowels /aa ae ao/: the midline aperture after the clamp is at
      least :data:`OPEN_VOWEL_MIN_MM` (the jaw opens further);
    * /f v/: the lower lip's contact point at the midline is within
      0.3 mm of the upper incisal edge's height at the mid-point time
      (the lower lip tucks), or
      above it when a neighbouring bilabial already holds the lips together.

    Corrections are Gaussians in time centred on the phone mid-point with
    a width of 40 % of the phone (20 to 60 ms), so velocities stay bounded.
    """
    q = np.array(params, float, copy=True)
    n = q.shape[0]
    t = np.arange(n) / fps
    cons = []
    for ph in phones:
        kind = ("bilabial" if ph.label in BILABIAL_LABELS else "open" if ph.label in OPEN_VOWELS
                else "labiodental" if ph.label in LABIODENTAL_LABELS else None)
        if kind:
            sigma = float(np.clip(0.3 * (ph.end - ph.start), 0.015, 0.04))
            cons.append((kind, 0.5 * (ph.start + ph.end), sigma, _mid_frames(ph, fps, n)))
    if not cons:
        return _clamp(q, model)
    probe = np.zeros((2, 6))
    probe[1, JAW] = 1.0
    jaw_gain = float(np.diff(model.aperture(probe))[0])  # mm of aperture per degree near rest
    for _ in range(iterations):
        lim = model.closure_limit(q)
        qc = _clamp(q, model, limit=lim)
        ap = model.aperture(qc)
        lh = model.lower_lip_height(qc)
        bump = np.zeros_like(q)
        done = True
        for kind, c, sigma, frames in cons:
            f = np.array(frames)
            g = np.exp(-0.5 * ((t - c) / sigma) ** 2)
            if kind == "bilabial":
                deficit = np.max(lim[f] + 0.3 - q[f, CLOSE])
                if deficit > 1e-6:
                    bump[:, CLOSE] += 1.1 * deficit * g
                    done = False
            elif kind == "open":
                deficit = OPEN_VOWEL_MIN_MM - np.min(ap[f])
                if deficit > 1e-6:
                    bump[:, JAW] += 1.1 * deficit / jaw_gain * g
                    done = False
            else:
                # a two-sided target on a moving lip: held at the exact mid-point time
                # (interpolated between the two frames around it)
                fm = c * fps
                wgt = np.clip(1.0 - np.abs(f - fm), 0.0, 1.0) if len(f) > 1 else np.ones(1)
                wgt = wgt / wgt.sum()
                worst = float((lh[f] * wgt).sum())
                # where the lips are already in contact (a neighbouring /p b m/), the lower lip
                # is pressed to the upper one, above the incisal edge: it has reached it
                if worst > 0 and np.any(q[f, CLOSE] >= lim[f] - 1e-6):
                    worst = 0.0
                if abs(worst) > _LABIODENTAL_TOL_MM:
                    bump[:, TUCK] -= worst * g
                    done = False
        if done:
            break
        q += bump
    return _clamp(q, model)


def _clamp(q, model: LipModel, *, limit=None):
    lim = model.closure_limit(q) if limit is None else limit
    out = q.copy()
    out[:, CLOSE] = np.minimum(q[:, CLOSE], lim)
    return out


def trajectories(phones, model: LipModel, fps, *, rng=None, n_frames=None):
    """Articulatory parameter trajectories [n, 6] of one timed phone sequence.

    Parameters
    ----------
    phones : list of Phone
        Contiguous, seconds from 0.
    model : LipModel
    fps : float
    rng : numpy.random.Generator, optional
        Per-instance variation of targets and dominances.
    n_frames : int, optional
        Frames to produce (default: up to the last phone's end).

    Returns
    -------
    ndarray [n, 6]
    """
    n = int(np.ceil(phones[-1].end * fps)) if n_frames is None else int(n_frames)
    cen, hw, tg, dm = phone_instances(phones, rng)
    t = np.arange(n) / fps
    lead = 2.0 / OMEGA
    plan = blend_targets(t[:, None] + lead[None, :], cen, hw, tg, dm)
    rest = blend_targets(np.array([phones[0].start]), cen, hw, tg, dm)[0]
    q = critically_damped(plan, OMEGA, fps, x0=rest)
    return enforce_constraints(q, phones, model, fps)

