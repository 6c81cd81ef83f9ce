"""Disparity and depth of a rectified pair by OpenCV's semi-global matcher, masked by confidence.

StereoSGBM (Hirschmüller's SGM, five paths in its ``3WAY`` mode) is the well-kept matcher of the
field's classic pipelines; the paper's HSM network needs a GPU and weights we cannot ship. A
disparity is kept only where it can be trusted, so that reconstruction skips, rather than fuses,
what a matcher gets wrong:

- **left-right check** (``disp12MaxDiff``): the right image's own disparity must agree within
  ``lr_max_diff`` px, which removes occluded pixels and most mismatches;
- **uniqueness**: the best match must beat the second best by ``uniqueness_ratio`` %;
- **speckles**: connected blobs of fewer than ``speckle_window`` px that differ from their
  surroundings are dropped;
- **low texture**: where the grey level's standard deviation over the block is below
  ``min_texture`` levels, matching has nothing to go on;
- **saturation**: pixels white in every channel (specular highlights, which lie on a different
  surface point in each view) and those next to them.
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
    min_texture: float = 2.0
    saturation: int = 250

    def as_dict(self) -> dict:
        """The fields, for stereo.json."""
        return asdict(self)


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
        raw = self._sgbm.compute(left, right)
        d = raw.astype(np.float32) / 16.0
        bad = raw < self.min_disparity * 16
        cfg = self.config
        grey = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY).astype(np.float32) if left.ndim == 3 else left.astype(np.float32)
        box = (cfg.block_size, cfg.block_size)
        mean = cv2.blur(grey, box)
        var = cv2.blur(grey * grey, box) - mean * mean
        bad |= var < cfg.min_texture**2
        white = (left.min(axis=2) if left.ndim == 3 else left) >= cfg.saturation
        bad |= cv2.dilate(white.astype(np.uint8), self._dilate) > 0
        d[bad] = np.nan
        return d

    def depth_mm(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Depth (mm, float32) of each left pixel within the matching range; 0 = no measurement."""
        d = self.disparity(left, right) + self.calibration.cx_offset
        with np.errstate(divide="ignore", invalid="ignore"):
            z = self.focal_baseline / d
        ok = np.isfinite(z) & (z >= self.config.near_mm) & (z <= self.config.far_mm)
        return np.where(ok, z, 0.0).astype(np.float32)
