"""What real skin and real IR cameras add to a clean speckle render, each effect switchable.

:class:`Realism` holds every setting; a take records ``Realism.to_dict()`` in
its ``take.json`` (a changed setting re-renders the take). The effects act on
the IR cameras' linear signal before the sensor model
(:class:`sample_rigs.sensor.Sensor`: vignetting, defocus, shot and read noise,
quantisation), in the order light meets them:

1. motion blur: the mesh moves during the shutter (sub-frame renders averaged);
2. specular highlights on the lips (wet lips reflect the projectors' dots);
3. subsurface scattering: the projected irradiance spreads under the skin;
4. exposure and gain mismatch between cameras, and their black-level offsets;
5. ambient IR: a smooth background on the whole image (its shot noise comes
   from the sensor, which sees it as any other signal).

The colour cameras are not affected (they see painted markers under studio
light; the matcher sees only the IR cameras).

The functions below operate on images and are written by hand where no library
does the job: OpenCV blurs with one sigma per image, not one per pixel and
material, so the per-pixel blur interpolates between a few OpenCV blurs.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, fields

import numpy as np

__all__ = ["Realism", "subsurface_blur", "ambient_field", "camera_gain", "subframe_times", "shutter_vertices"]


@dataclass(frozen=True)
class Realism:
    """The IR render's realism settings; the defaults are those of a real 60 Hz capture.

    Parameters
    ----------
    subsurface : bool
        Subsurface scattering of the projected speckle (see :func:`subsurface_blur`).
    skin_scatter_mm, lips_scatter_mm : float
        Standard deviation (mm, on the surface) of the scattered part of the
        skin's and the lips' reflectance profile. Defaults 0.8 and 1.2 mm:
        skin's diffuse reflectance profile in the red/near-IR spreads over
        0.4-1.4 mm (the middle lobes of d'Eon and Luebke's sum-of-Gaussians
        fit to a three-layer skin model, GPU Gems 3, ch. 14, 2007, red
        channel; Jensen et al., SIGGRAPH 2001, measured skin's reduced
        scattering length ~1.1-1.4 mm in the red), of which the part that
        still blurs the speckle is nearer 0.5-1 mm; the lips scatter further (thin stratum corneum over
        a vascular, weakly absorbing dermis at 850 nm).
    skin_scatter_fraction, lips_scatter_fraction : float
        Fraction of the reflected light in that scattered part; the rest
        leaves from within a pixel's footprint (surface and epidermal
        reflection). Defaults 0.45 and 0.6: d'Eon and Luebke's red profile
        puts about a third of the weight in lobes narrower than 0.25 mm
        (below the 0.26 mm pixel footprint of the 1280 px rig at 0.5 m)
        and a sixth in a broad 2.7 mm lobe that adds only a smooth offset;
        of the middle lobes, the part narrower than the speckle spacing
        still keeps dots, hence a little under a half on skin.
    motion_blur : bool
        Average sub-frame renders over the shutter (see :func:`subframe_times`).
    shutter_ms : float
        Exposure time, centred on the frame's instant. Default 4 ms: the
        exposure of a global-shutter NIR machine-vision camera at 60 Hz
        with a continuous speckle projector (a quarter of the 16.7 ms frame;
        e.g. Basler ace acA1300-60gmNIR and Intel RealSense D4xx run
        ~1-8 ms indoors).
    subframe_px : float
        Largest image motion between sub-frames (px); the count is odd
        (the middle one is the frame's instant, where the depth truth is).
    max_subframes : int
        At most this many sub-frames per frame.
    specular : bool
        Blinn-Phong highlights of the projectors on the lips' group.
    specular_strength, specular_exponent : float
        Lobe weight relative to the diffuse albedo, and its exponent.
        Defaults 0.25 and 40: wet lips' specular reflectance under a
        point-like source, a narrow lobe (skin's measured Torrance-Sparrow
        roughness 0.3-0.45, Weyrich et al., SIGGRAPH 2006, is a Blinn
        exponent of ~10-20; wet lips are smoother).
    gain_mismatch : bool
        Each IR camera's exposure*gain and black level differ a little (seeded).
    gain_spread : float
        Relative gain drawn uniformly in ``1 +/- gain_spread``. Default 0.07:
        two cameras of a pair set to the same exposure differ by 5-10 %
        (sensor sensitivity tolerance, lens transmission and aperture setting).
    offset_spread : float
        Black level drawn uniformly in ``+/- offset_spread`` of full scale
        (default 0.01, i.e. +/- 2.5 counts at 8 bits, a typical black-level clamp).
    ambient : bool
        A smooth ambient IR background over the whole image.
    ambient_level : float
        Its mean, fraction of full scale. Default 0.04, about a fifth of the
        face's mean speckle signal (0.18 on the sample rig): indoor daylight
        at 850 nm (AM1.5 sun ~0.95 W/m^2/nm, ASTM G173, times a room's
        daylight factor of a few per cent) through a ~50 nm band-pass is
        0.5-2 W/m^2, against the ~5 W/m^2 of a sub-watt speckle projector
        spread over the 0.1 m^2 field at 0.5 m.
    ambient_variation : float
        Relative amplitude of its smooth spatial variation (default 0.3).
    """

    subsurface: bool = True
    skin_scatter_mm: float = 0.8
    lips_scatter_mm: float = 1.2
    skin_scatter_fraction: float = 0.45
    lips_scatter_fraction: float = 0.6
    motion_blur: bool = True
    shutter_ms: float = 4.0
    subframe_px: float = 1.0
    max_subframes: int = 9
    specular: bool = True
    specular_strength: float = 0.25
    specular_exponent: float = 40.0
    gain_mismatch: bool = True
    gain_spread: float = 0.07
    offset_spread: float = 0.01
    ambient: bool = True
    ambient_level: float = 0.04
    ambient_variation: float = 0.3

    #: the switches, in the order of the module notes
    EFFECTS = ("motion_blur", "specular", "subsurface", "gain_mismatch", "ambient")

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(v, (bool, np.bool_)):
                    raise TypeError(f"{f.name} must be a bool, not {v!r}")
            elif isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise TypeError(f"{f.name} must be a finite number, not {v!r}")
        for name in ("skin_scatter_mm", "lips_scatter_mm", "shutter_ms", "specular_strength", "gain_spread",
                     "offset_spread", "ambient_level", "ambient_variation"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, not {getattr(self, name)}")
        for name in ("skin_scatter_fraction", "lips_scatter_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], not {getattr(self, name)}")
        if self.subframe_px <= 0:
            raise ValueError(f"subframe_px must be > 0, not {self.subframe_px}")
        if int(self.max_subframes) != self.max_subframes or self.max_subframes < 1:
            raise ValueError(f"max_subframes must be a whole number >= 1, not {self.max_subframes}")
        if self.specular_exponent < 1:
            raise ValueError(f"specular_exponent must be >= 1, not {self.specular_exponent}")
        if self.gain_spread >= 1 or self.ambient_variation >= 1:
            raise ValueError("gain_spread and ambient_variation must be < 1")

    @classmethod
    def off(cls) -> "Realism":
        """Every effect off: today's clean renders, bit for bit."""
        return cls(**{e: False for e in cls.EFFECTS})

    @classmethod
    def only(cls, effect: str) -> "Realism":
        """One effect on at its default, the others off."""
        if effect not in cls.EFFECTS:
            raise ValueError(f"effect must be one of {', '.join(cls.EFFECTS)}, not {effect!r}")
        return dataclasses.replace(cls.off(), **{effect: True})

    @property
    def any(self) -> bool:
        """Whether any effect is on."""
        return any(getattr(self, e) for e in self.EFFECTS)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Realism":
        """The settings a take recorded (unknown keys are an error: a newer lipcap wrote them)."""
        names = {f.name for f in fields(cls)}
        extra = sorted(set(d) - names)
        if extra:
            raise ValueError(f"unknown realism settings: {', '.join(extra)}")
        return cls(**d)

    def with_overrides(self, pairs) -> "Realism":
        """A copy with ``KEY=VALUE`` strings applied (booleans: on/off, true/false, 1/0).

        Raises ``ValueError`` naming the key for an unknown key or a bad value.
        """
        types = {f.name: f.type for f in fields(self)}
        out = {}
        for item in pairs:
            key, sep, value = str(item).partition("=")
            key = key.strip().replace("-", "_")
            if not sep or key not in types:
                raise ValueError(f"{item!r}: expected KEY=VALUE with KEY one of {', '.join(types)}")
            value = value.strip()
            if types[key] in ("bool", bool):
                low = value.lower()
                if low not in ("1", "0", "on", "off", "true", "false", "yes", "no"):
                    raise ValueError(f"{key}={value}: expected on or off")
                out[key] = low in ("1", "on", "true", "yes")
            else:
                try:
                    out[key] = int(value) if types[key] in ("int", int) else float(value)
                except ValueError:
                    raise ValueError(f"{key}={value}: expected a number") from None
        return dataclasses.replace(self, **out)


def subframe_times(motion_px: float, realism: Realism, fps: float = 60.0) -> np.ndarray:
    """Sub-frame instants (frames, relative to the frame's instant) covering the shutter.

    ``motion_px`` is the largest image motion of the mesh over the shutter.
    The count is the smallest odd number keeping sub-frames at most
    ``realism.subframe_px`` apart (capped at ``max_subframes``); instants are
    the centres of equal parts of the shutter, so the middle one is 0.
    """
    span = realism.shutter_ms * 1e-3 * fps  # shutter in frames
    n = int(np.ceil(max(0.0, float(motion_px)) / realism.subframe_px)) + 1
    n = min(n + (n % 2 == 0), int(realism.max_subframes))
    n -= n % 2 == 0
    return ((np.arange(n) + 0.5) / n - 0.5) * span


def subsurface_blur(signal, depth, lips, camera, realism: Realism, *, foreshortening=None, levels: int = 6) -> np.ndarray:
    """Spread the reflected speckle over the surface as subsurface scattering does.

    Parameters
    ----------
    signal : ndarray [H, W] float32
        Linear radiance image of the surface (background outside ``depth``).
    depth : ndarray [H, W]
        Camera z (mm), NaN where no surface.
    lips : ndarray [H, W]
        Fraction of each pixel on the lips' group (0..1).
    camera : lipcap.rigfile.Camera
    realism : Realism
    foreshortening : ndarray [H, W], optional
        ``|n . (c - p)| / z`` at each pixel (surface normal ``n``, camera
        centre ``c``, point ``p``): 1 on a plane facing the camera, towards 0
        at grazing view; default 1 everywhere.
    levels : int
        OpenCV blurs the per-pixel sigmas are interpolated between.

    Returns
    -------
    ndarray [H, W] float32

    Notes
    -----
    The reflectance profile is a delta (light leaving within the pixel
    footprint) plus a Gaussian of ``scatter_mm`` holding ``scatter_fraction``
    of the light. It is applied in the image, with a per-pixel sigma of
    ``scatter_mm * f / z * sqrt(foreshortening)`` pixels: a surface patch of
    area ``A`` covers ``A (f / z)^2 cos(theta) / cos(alpha)`` square pixels
    (``theta`` between normal and view ray, ``alpha`` between ray and optical
    axis; their ratio is ``foreshortening``), and the isotropic Gaussian of
    the same area as the foreshortened one stands for it (a slanted
    surface's blur is narrower across the slant, so the rim is blurred
    less than a fronto-parallel patch). The IR albedo is uniform, so blurring the
    radiance is blurring the projected irradiance before shading, and the
    image blur is exact on a fronto-parallel surface and far cheaper than a
    blur over the mesh. The blur is a normalised convolution over the
    surface's pixels only (light does not scatter off the silhouette onto
    the background). Per-pixel sigmas are interpolated linearly between
    ``levels`` OpenCV blurs spaced geometrically over the image's range;
    skin and lips are blended by the lips fraction.
    """
    import cv2  # lazy, as everywhere in sample_rigs: a fast ``lipcap --help``

    img = np.asarray(signal, np.float32)
    surf = np.isfinite(depth)
    if not surf.any():
        return img.copy()
    mask = surf.astype(np.float32)
    fpx = float(camera.K[0, 0])
    z = np.where(surf, depth, np.nanmedian(depth[surf]))
    lips = np.clip(np.asarray(lips, np.float32), 0, 1)
    q = 1.0 if foreshortening is None else np.sqrt(np.clip(np.asarray(foreshortening, np.float64), 0.02, 2.0))
    out = img.copy()
    masked = img * mask
    for scatter, frac, weight in ((realism.skin_scatter_mm, realism.skin_scatter_fraction, 1 - lips),
                                  (realism.lips_scatter_mm, realism.lips_scatter_fraction, lips)):
        if frac == 0 or scatter == 0 or not (weight[surf] > 0).any():
            continue
        sig = scatter * fpx / z * q  # px at each pixel
        lo, hi = float(sig[surf].min()), float(sig[surf].max())
        ss = np.geomspace(lo, hi, levels) if hi > lo * 1.001 else np.array([lo])
        blurred = []
        for s in ss:
            num = cv2.GaussianBlur(masked, (0, 0), s, borderType=cv2.BORDER_CONSTANT)
            den = cv2.GaussianBlur(mask, (0, 0), s, borderType=cv2.BORDER_CONSTANT)
            blurred.append(num / np.maximum(den, 1e-6))
        if len(ss) == 1:
            b = blurred[0]
        else:
            pos = np.interp(sig, ss, np.arange(len(ss)))
            k = np.clip(np.floor(pos).astype(int), 0, len(ss) - 2)
            t = (pos - k).astype(np.float32)
            stack = np.stack(blurred)
            rows, cols = np.indices(sig.shape)
            b = stack[k, rows, cols] * (1 - t) + stack[k + 1, rows, cols] * t
        mix = (1 - frac) * img + frac * b
        out = np.where(surf, out + weight * (mix - img), out)
    return out.astype(np.float32)


def ambient_field(shape, realism: Realism, seed) -> np.ndarray:
    """Ambient IR signal [H, W] float32: ``ambient_level * (1 + ambient_variation * s)``.

    ``s`` is a smooth seeded field (a few plane waves of about one image
    size) with zero mean over the image and unit maximum magnitude, so the
    image's mean ambient is exactly ``ambient_level``.
    """
    h, w = int(shape[0]), int(shape[1])
    rng = np.random.default_rng([*np.atleast_1d(seed).astype(np.int64).tolist(), 0xA3B1])
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    s = np.zeros((h, w))
    for _ in range(3):
        ang = rng.uniform(0, 2 * np.pi)
        period = rng.uniform(0.8, 2.0) * max(w, h)
        s += np.cos(2 * np.pi * (u * np.cos(ang) + v * np.sin(ang)) / period + rng.uniform(0, 2 * np.pi))
    s -= s.mean()
    s /= max(np.abs(s).max(), 1e-12)
    return (realism.ambient_level * (1 + realism.ambient_variation * s)).astype(np.float32)


def camera_gain(realism: Realism, seed, camera_index: int) -> tuple[float, float]:
    """One camera's (gain, black level), fixed for the take: seeded by take seed and camera."""
    rng = np.random.default_rng([int(np.atleast_1d(seed)[0]), 0x6A17, int(camera_index)])
    g = 1.0 + rng.uniform(-realism.gain_spread, realism.gain_spread)
    o = rng.uniform(-realism.offset_spread, realism.offset_spread)
    return float(g), float(o)


def shutter_vertices(vertices, previous, following, cameras, realism: Realism, fps: float = 60.0) -> list:
    """The mesh at each sub-frame instant of the shutter (odd count; the middle one is ``vertices``).

    Parameters
    ----------
    vertices : ndarray [V, 3]
        This frame's mesh (rig mm).
    previous, following : ndarray [V, 3] or None
        The neighbouring frames' meshes (either may be missing at a take's ends).
    cameras : iterable of lipcap.rigfile.Camera
        The cameras whose image motion sets the sub-frame count (the largest).
    realism : Realism
    fps : float

    Returns
    -------
    list of ndarray [V, 3]
        Vertices moving linearly towards the previous frame before the
        instant and towards the next one after it (one side extrapolated
        where the other is missing); just ``[vertices]`` when the motion blur
        is off, no neighbour is known or nothing moves by ``subframe_px``.
    """
    V = np.asarray(vertices, np.float64)
    if not realism.motion_blur or (previous is None and following is None) or realism.shutter_ms == 0:
        return [vertices]
    back = V - np.asarray(previous, np.float64) if previous is not None else None
    ahead = np.asarray(following, np.float64) - V if following is not None else None
    back = ahead if back is None else back
    ahead = back if ahead is None else ahead

    def at(tau):
        return V + tau * (ahead if tau > 0 else back)

    half = realism.shutter_ms * 1e-3 * fps / 2
    motion = 0.0
    for cam in cameras:
        p0 = cam.project(V)
        motion = max(motion, float(np.linalg.norm(cam.project(at(half)) - p0, axis=1).max()
                                   + np.linalg.norm(cam.project(at(-half)) - p0, axis=1).max()))
    times = subframe_times(motion, realism, fps)
    return [vertices if t == 0 else at(float(t)) for t in times]
