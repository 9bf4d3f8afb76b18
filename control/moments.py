"""Image-moment visual features of a region (a part or car mask) and their interaction matrices.

Features live in normalised image coordinates (``x = (u - cx) / fx``, ``y = (v - cy) / fy``):
the area is ``a = m00 / (fx fy)`` and the centroid ``(x_g, y_g) = (m10, m01) / m00`` (paper,
sec. 7.2, eq. 13: ``s = [x_g, y_g, A]``, ``s* = [0, 0, A*]``).

Interaction matrices map the camera twist ``(v, w)`` in the optical frame (scene static) to
the feature rates, ``s_dot = L @ [v; w]``:

- ``"classical"`` (default): Chaumette 2004, "Image moments: a general and useful set of
  features for visual servoing" (IEEE T-RO 2004), the area and centre-of-gravity
  matrices for a planar region ``1/Z = A x + B y + C``
  (``plane = (A, B, C)``; a plane parallel to the image at depth Z is ``(0, 0, 1/Z)``)::

      L_a  = [-a A, -a B, a (3/Z_g - C), 3 a y_g, -3 a x_g, 0]
      L_xg = [-1/Z_g, 0, x_g/Z_g + 4 (A n20 + B n11), x_g y_g + 4 n11, -(1 + x_g^2 + 4 n20), y_g]
      L_yg = [0, -1/Z_g, y_g/Z_g + 4 (A n11 + B n02), 1 + y_g^2 + 4 n02, -(x_g y_g + 4 n11), -x_g]

  with ``1/Z_g = A x_g + B y_g + C`` and ``n_ij = mu_ij / a`` the normalised centred moments.
- ``"simplified"``: the paper's eq. 13 as printed for the centroid (the rows of a point at
  ``(x_g, y_g)``, eq. 12) with the translational area row ``[0, 0, 2a/Z, 0, 0, 0]``.
- ``"paper_literal"``: eq. 13 exactly as printed, area row ``[0, 0, -1/Z, 0, 0, 0]``. Its
  sign is wrong (the area grows when the camera moves forward, ``v_z > 0``); it is kept only
  so the finite-difference test can show it; servoing with it drives the area away.

``NormalisedMomentFeatures`` are Tahri & Chaumette 2005 ("Point-based and region-based image
moments for visual servoing of planar objects", IEEE T-RO 2005): ``a_n = Z* sqrt(a*/a)``,
``x_n = a_n x_g``, ``y_n = a_n y_g``; their interaction follows from the chain rule through
the classical matrix, which for a parallel plane (``a_n = Z``) is the published form
``L_xn = [-1, 0, 0, a_n e11, -a_n (1 + e12), y_n]`` etc.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import PinholeCamera

VARIANTS = ("classical", "simplified", "paper_literal")


def _grid(mask: np.ndarray, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"moments: mask must be 2-D (H, W), got shape {m.shape}")
    if m.shape != (camera.height_px, camera.width_px):
        raise ValueError(f"moments: mask shape {m.shape} differs from the camera's "
                         f"({camera.height_px}, {camera.width_px})")
    v, u = np.nonzero(m)
    return (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy


def area_pct(mask: np.ndarray) -> float:
    """Share of the image the mask covers, in percent (the paper's ``A``)."""
    m = np.asarray(mask, dtype=bool)
    return 100.0 * float(m.sum()) / m.size


def area_to_pct(area: float, camera: PinholeCamera) -> float:
    """Normalised area ``a = m00 / (fx fy)`` as percent of the image."""
    return 100.0 * area * camera.fx * camera.fy / (camera.width_px * camera.height_px)


def pct_to_area(area_pct_value: float, camera: PinholeCamera) -> float:
    """Inverse of :func:`area_to_pct`."""
    return area_pct_value / 100.0 * camera.width_px * camera.height_px / (camera.fx * camera.fy)


def depth_from_area(area: float, part_area_m2: float) -> float:
    """Depth of a fronto-parallel region of known size: ``a = S / Z^2`` so ``Z = sqrt(S / a)``.

    One of the two depth sources for the interaction matrix (the other is the
    reconstruction: the distance to the part's triangulated keypoint). With the
    desired area ``a*`` and the part's size it gives the desired depth ``Z*``.
    """
    if area <= 0 or part_area_m2 <= 0:
        raise ValueError(f"depth_from_area: area ({area}) and part_area_m2 ({part_area_m2}) must be > 0")
    return float(np.sqrt(part_area_m2 / area))


def plane_from_depth(mask: np.ndarray, depth_m: np.ndarray, camera: PinholeCamera) -> tuple[float, float, float]:
    """Least-squares plane ``1/Z = A x + B y + C`` through the mask's pixels of a depth map."""
    x, y = _grid(mask, camera)
    z = np.asarray(depth_m, dtype=float)[np.asarray(mask, dtype=bool)]
    ok = np.isfinite(z) & (z > 0)
    if ok.sum() < 3:
        raise ValueError("plane_from_depth: fewer than 3 mask pixels with a finite depth")
    M = np.stack([x[ok], y[ok], np.ones(ok.sum())], 1)
    coef, *_ = np.linalg.lstsq(M, 1.0 / z[ok], rcond=None)
    return float(coef[0]), float(coef[1]), float(coef[2])


@dataclass(frozen=True)
class MomentFeatures:
    """Centroid and area of a region in normalised image coordinates, plus its centred moments."""

    x_g: float
    y_g: float
    area: float
    n20: float = 0.0  # mu20 / a, normalised centred second-order moments
    n11: float = 0.0
    n02: float = 0.0

    @staticmethod
    def from_mask(mask: np.ndarray, camera: PinholeCamera) -> "MomentFeatures":
        """Moments of a binary mask (pixel centres at integer coordinates, eq. 13's features)."""
        x, y = _grid(mask, camera)
        if x.size == 0:
            raise ValueError("MomentFeatures.from_mask: empty mask")
        pix = 1.0 / (camera.fx * camera.fy)  # a pixel's normalised area
        xg, yg = float(x.mean()), float(y.mean())
        dx, dy = x - xg, y - yg
        # centred moments of the pixel squares (each pixel adds its own 1/12 of spread)
        n20 = float(np.mean(dx * dx)) + 1.0 / (12 * camera.fx ** 2)
        n02 = float(np.mean(dy * dy)) + 1.0 / (12 * camera.fy ** 2)
        return MomentFeatures(xg, yg, x.size * pix, n20, float(np.mean(dx * dy)), n02)

    def as_array(self) -> np.ndarray:
        return np.array([self.x_g, self.y_g, self.area])

    def interaction(self, depth_m: float | None = None, plane=None, variant: str = "classical") -> np.ndarray:
        """The (3, 6) interaction matrix of ``[x_g, y_g, a]`` (see the module docstring).

        Give either ``depth_m`` (a plane parallel to the image) or ``plane = (A, B, C)``.
        """
        A, B, C = _plane(depth_m, plane)
        xg, yg, a = self.x_g, self.y_g, self.area
        inv_zg = A * xg + B * yg + C
        if variant == "classical":
            n20, n11, n02 = self.n20, self.n11, self.n02
            return np.array([
                [-inv_zg, 0.0, xg * inv_zg + 4 * (A * n20 + B * n11), xg * yg + 4 * n11,
                 -(1 + xg * xg + 4 * n20), yg],
                [0.0, -inv_zg, yg * inv_zg + 4 * (A * n11 + B * n02), 1 + yg * yg + 4 * n02,
                 -(xg * yg + 4 * n11), -xg],
                [-a * A, -a * B, a * (3 * inv_zg - C), 3 * a * yg, -3 * a * xg, 0.0],
            ])
        if variant in ("simplified", "paper_literal"):
            area_row = [0, 0, 2 * a * inv_zg, 0, 0, 0] if variant == "simplified" else [0, 0, -inv_zg, 0, 0, 0]
            return np.array([
                [-inv_zg, 0.0, xg * inv_zg, xg * yg, -(1 + xg * xg), yg],  # eq. 12, a point at the centroid
                [0.0, -inv_zg, yg * inv_zg, 1 + yg * yg, -xg * yg, -xg],
                area_row,
            ], dtype=float)
        raise ValueError(f"MomentFeatures.interaction: unknown variant {variant!r} (known: {', '.join(VARIANTS)})")


def _plane(depth_m, plane) -> tuple[float, float, float]:
    if plane is not None:
        A, B, C = (float(v) for v in plane)
        return A, B, C
    if depth_m is None or not np.isfinite(depth_m) or depth_m <= 0:
        raise ValueError(f"interaction: need depth_m > 0 or a plane (A, B, C), got depth_m={depth_m}")
    return 0.0, 0.0, 1.0 / float(depth_m)


@dataclass(frozen=True)
class NormalisedMomentFeatures:
    """Decoupled features ``[x_n, y_n, a_n]`` (Tahri & Chaumette 2005).

    ``a_n = Z* sqrt(a* / a)`` is the depth the region would have if it were a
    fronto-parallel plane that measures ``a*`` at depth ``Z*``; at the goal
    ``s* = [0, 0, Z*]``. Translations then act (nearly) linearly: ``L[:, :3] ~ -I``.
    """

    x_n: float
    y_n: float
    a_n: float
    base: MomentFeatures
    desired_depth_m: float
    desired_area: float

    @staticmethod
    def from_moments(m: MomentFeatures, desired_area: float, desired_depth_m: float) -> "NormalisedMomentFeatures":
        if desired_area <= 0 or desired_depth_m <= 0:
            raise ValueError(f"NormalisedMomentFeatures: desired_area ({desired_area}) and desired_depth_m "
                             f"({desired_depth_m}) must be > 0")
        a_n = desired_depth_m * np.sqrt(desired_area / m.area)
        return NormalisedMomentFeatures(a_n * m.x_g, a_n * m.y_g, float(a_n), m, desired_depth_m, desired_area)

    @staticmethod
    def from_mask(mask, camera: PinholeCamera, desired_area: float, desired_depth_m: float):
        return NormalisedMomentFeatures.from_moments(MomentFeatures.from_mask(mask, camera),
                                                     desired_area, desired_depth_m)

    def as_array(self) -> np.ndarray:
        return np.array([self.x_n, self.y_n, self.a_n])

    def desired(self) -> np.ndarray:
        """The goal ``[0, 0, Z*]`` (centred, area ``a*``)."""
        return np.array([0.0, 0.0, self.desired_depth_m])

    def interaction(self, depth_m: float | None = None, plane=None, variant: str = "classical") -> np.ndarray:
        """(3, 6) matrix by the chain rule ``d s_n / d s @ L_s``; depth defaults to ``a_n``
        (exact for a parallel plane when ``Z*`` is right, as Tahri & Chaumette use it)."""
        if depth_m is None and plane is None:
            depth_m = self.a_n
        L = self.base.interaction(depth_m, plane, variant)
        xg, yg, a, an = self.base.x_g, self.base.y_g, self.base.area, self.a_n
        dan_da = -an / (2 * a)
        D = np.array([[an, 0.0, xg * dan_da], [0.0, an, yg * dan_da], [0.0, 0.0, dan_da]])
        return D @ L
