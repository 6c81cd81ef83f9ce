"""Disparity and depth of a rectified pair by OpenCV's semi-global matcher, masked by confidence.

StereoSGBM (Hirschmüller's SGM, five paths in its ``3WAY`` mode) is the well-kept matcher of the
field's classic pipelines; the paper's HSM network needs a GPU and weights we cannot ship. A
disparity is kept only where it can be trusted, so that reconstruction skips, rather than fuses,
what a matcher gets wrong:

- **left-right check**: the right image's own disparity, matched on the mirrored pair, must point
  back within ``lr_max_diff`` px, which removes occluded pixels and most mismatches (OpenCV's
  built-in ``disp12MaxDiff`` check as well);
- **uniqueness**: the best match must beat the second best by ``uniqueness_ratio`` %;
- **speckles**: connected blobs of fewer than ``speckle_window`` px that differ from their
  surroundings are dropped;
- **saturation**: pixels white in every channel (specular highlights, which lie on a different
  surface point in each view) and those next to them;
- **occlusion edges**: a matcher's window straddling an instrument's edge gives the tissue beside
  it the instrument's disparity ("foreground fattening"). A pixel more than ``edge_jump_px`` above
  the smallest disparity within ``edge_px`` of it is on the near side of a depth edge, and dropped.

Uniform regions (an instrument's black shaft) are kept: SGM's smoothness term carries the
disparity of their borders into them, and the reconstruction's multi-view check
(``--view-agreement``), not a texture threshold, judges what that gives. A texture mask emptied
the shafts, and with them the view rule's instruments (docs/experiments/2026-12-24-stereo-view-check.md).

Both images are padded on the left by the disparity range before matching: OpenCV leaves a band
that wide unmatched at the left border (21 % of a 320-px image), where every point the right
camera also sees can be matched. The left-right check rejects the rest of the band.

SGBM's sub-pixel disparity (a parabola through three costs) is biased towards whole pixels, and
the bias is the same over a patch: depth errors that ICP cannot average away. One Gauss-Newton
step of brightness constancy over a ``refine_window`` window, the right image warped by the
current disparity, moves each disparity to where the two windows agree (``refine_iterations``;
more steps oscillate on rendered pairs).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from .clip import StereoCalibration


@dataclass(frozen=True)
class MatcherConfig:
    """Matching range and the confidence thresholds (module docstring)."""

    near_mm: float = 20.0
    far_mm: float = 250.0
    block_size: int = 5
    uniqueness_ratio: int = 10
    lr_max_diff: int = 1
    speckle_window: int = 100
    speckle_range: int = 2
    saturation: int = 250
    edge_px: int = 2
    edge_jump_px: float = 1.0
    refine_iterations: int = 1
    refine_window: int = 7

    def as_dict(self) -> dict:
        """The fields, for stereo.json."""
        return asdict(self)


def _grey(image: np.ndarray) -> np.ndarray:
    return (cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image).astype(np.float32)


class StereoMatcher:
    """Depth (mm) of the left image of a rectified pair; one per thread (OpenCV's matcher keeps
    buffers between calls)."""

    def __init__(self, calibration: StereoCalibration, config: MatcherConfig | None = None):
        cfg = config or MatcherConfig()
        if not (0 < cfg.near_mm < cfg.far_mm):
            raise ValueError(f"the matching range must satisfy 0 < near {cfg.near_mm} < far {cfg.far_mm} (mm)")
        self.calibration, self.config = calibration, cfg
        self.focal_baseline = calibration.fx * calibration.baseline_mm
        # Disparities of the range: d = f·B / z − cx_offset.
        lo = math.floor(self.focal_baseline / cfg.far_mm - calibration.cx_offset)
        hi = math.ceil(self.focal_baseline / cfg.near_mm - calibration.cx_offset)
        self.min_disparity = lo
        self.num_disparities = max(16, 16 * math.ceil((hi - lo + 1) / 16))
        b = cfg.block_size
        self._sgbm = cv2.StereoSGBM_create(
            minDisparity=self.min_disparity,
            numDisparities=self.num_disparities,
            blockSize=b,
            P1=8 * 3 * b * b,
            P2=32 * 3 * b * b,
            disp12MaxDiff=cfg.lr_max_diff,
            uniquenessRatio=cfg.uniqueness_ratio,
            speckleWindowSize=cfg.speckle_window,
            speckleRange=cfg.speckle_range,
            mode=cv2.StereoSGBM_MODE_SGBM_3WAY,
        )
        self._dilate = np.ones((2 * (b // 2) + 1,) * 2, np.uint8)

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Disparity (px, float32) of each left pixel; NaN where it is not trusted."""
        cfg = self.config
        raw = self._padded_match(left, right)
        d = raw.astype(np.float32) / 16.0
        bad = raw < self.min_disparity * 16
        grey = _grey(left)
        white = (left.min(axis=2) if left.ndim == 3 else left) >= cfg.saturation
        bad |= cv2.dilate(white.astype(np.uint8), self._dilate) > 0
        d[bad] = np.nan
        if cfg.refine_iterations > 0:
            d = self._refine(grey, right, d)
        # The left-right check, in full: the right image's own disparity at the matched pixel
        # must point back. It is what rejects the padded band's pixels whose point the right
        # camera does not see, and whose best match is therefore wrong.
        rd = self._right_disparity(left, right)
        h, w = d.shape
        xs, ys = np.meshgrid(np.arange(w), np.arange(h))
        xr = np.rint(xs - np.nan_to_num(d, nan=1e6)).astype(np.int64)
        inside = (xr >= 0) & (xr < w)
        back = np.full(d.shape, np.nan, np.float32)
        back[inside] = rd[ys[inside], xr[inside]]
        d[~(np.abs(back - d) <= cfg.lr_max_diff)] = np.nan
        d[xs - d < cfg.block_size] = np.nan  # matched into the padding
        if cfg.edge_px > 0:
            far = np.where(np.isfinite(d), d, np.float32(np.inf))
            nearest_far = cv2.erode(far, np.ones((2 * cfg.edge_px + 1,) * 2, np.uint8))
            d[d - nearest_far > cfg.edge_jump_px] = np.nan
        return d

    def _refine(self, grey_left: np.ndarray, right: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Sub-pixel refinement: Gauss-Newton steps of the window's brightness constancy along x."""
        cfg = self.config
        grey_right = _grey(right)
        h, w = d.shape
        xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        gx_right = cv2.Sobel(grey_right, cv2.CV_32F, 1, 0, ksize=3) / 8.0
        ok = np.isfinite(d)
        cur = np.where(ok, d, 0).astype(np.float32)
        box = (cfg.refine_window, cfg.refine_window)
        l_mean = cv2.blur(grey_left, box)
        for _ in range(cfg.refine_iterations):
            mx = xs - cur
            warped = cv2.remap(grey_right, mx, ys, cv2.INTER_LINEAR)
            gx = cv2.remap(gx_right, mx, ys, cv2.INTER_LINEAR)
            e = (grey_left - l_mean) - (warped - cv2.blur(warped, box))
            num = cv2.blur(np.where(ok, gx * e, 0).astype(np.float32), box)
            den = cv2.blur(np.where(ok, gx * gx, 0).astype(np.float32), box)
            step = np.where(den > 1e-3, -num / np.maximum(den, 1e-3), 0)
            cur = cur + np.clip(step, -0.5, 0.5).astype(np.float32)
        return np.where(ok & (np.abs(cur - np.nan_to_num(d)) <= 1.0), cur, np.nan).astype(np.float32)

    def _padded_match(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """SGBM's fixed-point disparity of ``left`` against ``right``, both padded on the left by
        the disparity range (OpenCV leaves that band unmatched otherwise), then cropped."""
        p = self.min_disparity + self.num_disparities
        wide = [cv2.copyMakeBorder(im, 0, 0, p, 0, cv2.BORDER_CONSTANT, value=0) for im in (left, right)]
        return np.ascontiguousarray(self._sgbm.compute(wide[0], wide[1])[:, p:])

    def _right_disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """The right image's disparity (px; NaN where none), matched on the mirrored pair."""
        raw = cv2.flip(self._padded_match(cv2.flip(right, 1), cv2.flip(left, 1)), 1)
        d = raw.astype(np.float32) / 16.0
        d[raw < self.min_disparity * 16] = np.nan
        return d

    def depth_mm(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Depth (mm, float32) of each left pixel within the matching range; 0 = no measurement."""
        d = self.disparity(left, right) + self.calibration.cx_offset
        with np.errstate(divide="ignore", invalid="ignore"):
            z = self.focal_baseline / d
        ok = np.isfinite(z) & (z >= self.config.near_mm) & (z <= self.config.far_mm)
        return np.where(ok, z, 0.0).astype(np.float32)
