"""Sensor and lens realism applied to a rendered linear image, each effect switchable.

Order of application (physical): vignetting (optics), defocus blur (optics),
shot noise (Poisson in electrons) and read noise (Gaussian, electrons), a
black-level offset, then quantisation to 8 or 16 bits. What the scene and
skin add before the sensor (motion blur, subsurface scattering, gloss, gain
mismatch, ambient IR) is in :mod:`sample_rigs.realism`.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Sensor"]


@functools.lru_cache(maxsize=8)
def _vignette(w, h, cx, cy, a):
    rc2 = max(cx, w - 1 - cx) ** 2 + max(cy, h - 1 - cy) ** 2
    u = np.arange(w) - cx
    v = np.arange(h) - cy
    g = (1.0 - a * (v[:, None] ** 2 + u[None, :] ** 2) / rc2).astype(np.float32)
    g.setflags(write=False)
    return g


@dataclass(frozen=True)
class Sensor:
    """A camera sensor model.

    Parameters
    ----------
    noise : bool
        Shot noise (Poisson on ``signal * full_well_e`` electrons) and read
        noise (Gaussian, ``read_noise_e`` electrons rms).
    full_well_e, read_noise_e : float
        Electrons at full scale; read noise in electrons.
    blur_sigma_px : float
        Gaussian defocus blur (pixels, standard deviation); 0 turns it off.
    vignetting : float
        Relative fall-off at the image corner, ``1 - vignetting * (r / r_corner)^2``
        around the principal point; 0 turns it off.
    bits : int
        8 or 16 (output dtype uint8 or uint16).
    """

    noise: bool = True
    full_well_e: float = 9000.0
    read_noise_e: float = 5.0
    blur_sigma_px: float = 0.7
    vignetting: float = 0.25
    bits: int = 8

    def __post_init__(self):
        if self.bits not in (8, 16):
            raise ValueError(f"bits must be 8 or 16, not {self.bits}")

    @classmethod
    def ideal(cls, bits: int = 8) -> "Sensor":
        """No noise, blur or vignetting: only quantisation (for geometry tests)."""
        return cls(noise=False, blur_sigma_px=0.0, vignetting=0.0, bits=bits)

    def to_dict(self) -> dict:
        return asdict(self)

    def vignette(self, shape, camera=None) -> np.ndarray:
        """The vignetting gain [H, W] (1 at the principal point)."""
        h, w = shape[:2]
        if camera is not None:
            cx, cy = camera.K[0, 2], camera.K[1, 2]
        else:
            cx, cy = (w - 1) / 2, (h - 1) / 2
        return _vignette(int(w), int(h), float(cx), float(cy), float(self.vignetting))

    def apply(self, signal, *, rng=None, camera=None, black_level: float = 0.0) -> np.ndarray:
        """Turn a linear signal image (0..1, [H, W] or [H, W, C]) into sensor counts.

        Parameters
        ----------
        signal : ndarray
            Linear exposure, 1 = full well.
        rng : numpy.random.Generator, optional
            Noise source (a fresh default one when omitted).
        camera : lipcap.rigfile.Camera, optional
            Centres the vignetting on its principal point.
        black_level : float
            Offset added after the noise, before quantisation (fraction of
            full scale; a camera's black-level clamp, no shot noise of its own).

        Returns
        -------
        ndarray uint8 or uint16, same shape.
        """
        import cv2

        img = np.asarray(signal, np.float32).copy()
        if self.vignetting:
            g = self.vignette(img.shape, camera)
            img *= g if img.ndim == 2 else g[..., None]
        if self.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px, borderType=cv2.BORDER_REFLECT)
        if self.noise:
            rng = np.random.default_rng() if rng is None else rng
            lam = np.clip(img, 0, None) * np.float32(self.full_well_e)
            # shot noise: Poisson where few electrons, its Gaussian limit (var = mean) above
            # 100 e- (indistinguishable after quantisation, 10x faster); plus read noise
            # (a dark pixel, 0 e-, gets read noise only)
            e = lam + np.sqrt(lam + np.float32(self.read_noise_e) ** 2) * rng.standard_normal(img.shape, np.float32)
            low = (lam > 0) & (lam < 100)
            if low.any():
                e[low] = rng.poisson(lam[low]) + rng.normal(0.0, self.read_noise_e, int(low.sum()))
            img = e / np.float32(self.full_well_e)
        if black_level:
            img = img + np.float32(black_level)
        top = 255 if self.bits == 8 else 65535
        out = np.clip(np.rint(img * top), 0, top)
        return out.astype(np.uint8 if self.bits == 8 else np.uint16)
