"""A rectified stereo clip in the layout of the SCARED dataset, read and checked before any matching.

::

    CLIP/endoscope_calibration.yaml    OpenCV FileStorage: M1 D1 M2 D2 R T (T in mm), image_width/height
    CLIP/data/left_finalpass/<k>.png   rectified left images
    CLIP/data/right_finalpass/<k>.png  rectified right images, same file names
    CLIP/stereo.txt                    optional: "timestamp left right" per line (paths relative to CLIP)
    CLIP/groundtruth.txt               optional: the left camera's path, TUM (world_from_camera, metres)

Without ``stereo.txt`` the pairs are the file names the two folders share, in sorted order, frame
``k`` at ``k / 30`` s. Everything that would make the whole clip unusable is an error here, before
anything is matched or written: no calibration, one that is not a rectified pair's, left and right
images of different sizes, and pairs with vertical disparity (not rectified). A single unreadable
image is not: the matcher skips its pair.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

CALIBRATION_FILE = "endoscope_calibration.yaml"
LEFT_DIR = "data/left_finalpass"
RIGHT_DIR = "data/right_finalpass"
PAIRS_FILE = "stereo.txt"
#: Frame rate assumed for a clip without ``stereo.txt``.
DEFAULT_FPS = 30.0
#: Median vertical disparity (px) above which a clip is refused as not rectified.
MAX_VERTICAL_DISPARITY_PX = 1.0
#: Lowe's ratio: a match counts only when its descriptor is this much closer than the next best.
MATCH_RATIO = 0.75


class StereoError(ValueError):
    """A stereo clip that cannot be matched; the message names the file and what to do."""


@dataclass(frozen=True)
class StereoCalibration:
    """A rectified pair's calibration: the left camera's pinhole intrinsics and the baseline.

    ``cx_offset`` is the right camera's principal point minus the left one's, along x (0 when
    rectified with ``CALIB_ZERO_DISPARITY``): a disparity ``d`` is a depth ``fx·B / (d + cx_offset)``.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    baseline_mm: float
    cx_offset: float = 0.0

    @staticmethod
    def read(path: Path) -> StereoCalibration:
        """Reads ``endoscope_calibration.yaml`` and checks that it describes a rectified pair."""
        if not path.is_file():
            raise StereoError(
                f"{path}: no stereo calibration; a clip needs {CALIBRATION_FILE} (OpenCV FileStorage with "
                "M1 D1 M2 D2 R T, docs/rgbd.md), or give one with --calibration FILE"
            )
        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
            ok = fs.isOpened()
        except cv2.error as e:
            raise StereoError(f"{path}: not an OpenCV FileStorage file: {e.msg.strip()}") from None
        if not ok:
            raise StereoError(f"{path}: not an OpenCV FileStorage file")

        def matrix(key: str, shape: tuple[int, ...]) -> np.ndarray:
            m = fs.getNode(key).mat()
            if m is None or m.size != math.prod(shape) or not np.all(np.isfinite(m)):
                raise StereoError(f"{path}: {key} must be a finite {'×'.join(map(str, shape))} matrix")
            return m.reshape(shape).astype(np.float64)

        m1, m2 = matrix("M1", (3, 3)), matrix("M2", (3, 3))
        d1, d2 = (fs.getNode(k).mat() for k in ("D1", "D2"))
        r, t = matrix("R", (3, 3)), matrix("T", (3,))
        size = [fs.getNode(k).real() for k in ("image_width", "image_height")]
        fs.release()
        not_rectified = (
            f"{path}: not a rectified pair's calibration ({{}}); rectify the frames first (cv2.stereoRectify "
            "and cv2.remap) and give the rectified cameras: M1 = M2 up to cx, no distortion, R = I, T = (-B, 0, 0)"
        )
        if not np.allclose(r, np.eye(3), atol=1e-6):
            raise StereoError(not_rectified.format("R is not the identity"))
        for name, d in (("D1", d1), ("D2", d2)):
            if d is not None and np.any(np.abs(d) > 1e-9):
                raise StereoError(not_rectified.format(f"{name} has distortion"))
        if not (np.allclose(m1[[0, 1, 1], [0, 1, 2]], m2[[0, 1, 1], [0, 1, 2]], rtol=1e-6) and m1[0, 1] == m2[0, 1]):
            raise StereoError(not_rectified.format("M1 and M2 differ in fx, fy or cy"))
        if abs(t[1]) > 1e-6 * abs(t[0]) + 1e-9 or abs(t[2]) > 1e-6 * abs(t[0]) + 1e-9 or t[0] >= 0:
            raise StereoError(not_rectified.format(f"T = {t.tolist()} is not (-B, 0, 0) with B > 0 (mm)"))
        width, height = (int(v) for v in size)
        if width <= 0 or height <= 0:
            raise StereoError(f"{path}: image_width and image_height must be positive")
        fx, fy = m1[0, 0], m1[1, 1]
        if fx <= 0 or fy <= 0:
            raise StereoError(f"{path}: M1's focal lengths must be positive")
        return StereoCalibration(
            fx=float(fx),
            fy=float(fy),
            cx=float(m1[0, 2]),
            cy=float(m1[1, 2]),
            width=width,
            height=height,
            baseline_mm=-float(t[0]),
            cx_offset=float(m2[0, 2] - m1[0, 2]),
        )


@dataclass(frozen=True)
class StereoPair:
    """One frame: its time and its two images."""

    timestamp: float
    left: Path
    right: Path


def image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG's header without decoding it; None for anything else."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", head[16:24])


@dataclass
class StereoClip:
    """An opened clip: its calibration, pairs in time order and ground truth, if any."""

    dir: Path
    calibration: StereoCalibration
    pairs: list[StereoPair]
    groundtruth: Path | None

    @staticmethod
    def open(clip: Path, calibration: Path | None = None) -> StereoClip:
        """Opens ``clip``, with ``calibration`` instead of its own if given; checks sizes."""
        clip = Path(clip)
        if not clip.is_dir():
            raise StereoError(f"{clip}: no such stereo clip folder")
        calib = StereoCalibration.read(calibration or clip / CALIBRATION_FILE)
        pairs = _read_pairs(clip)
        if not pairs:
            raise StereoError(f"{clip}: no stereo pairs ({LEFT_DIR}/ and {RIGHT_DIR}/ share no file name)")
        for p in pairs:
            sizes = image_size(p.left), image_size(p.right)
            if sizes[0] and sizes[1] and sizes[0] != sizes[1]:
                raise StereoError(
                    f"{p.left} is {sizes[0][0]}×{sizes[0][1]} but {p.right} is {sizes[1][0]}×{sizes[1][1]}: "
                    "the two images of a pair must be of one size"
                )
            if sizes[0] and sizes[0] != (calib.width, calib.height):
                raise StereoError(
                    f"{p.left} is {sizes[0][0]}×{sizes[0][1]} but the calibration is for {calib.width}×{calib.height}"
                )
        gt = clip / "groundtruth.txt"
        return StereoClip(clip, calib, pairs, gt if gt.is_file() else None)

    def check_rectified(self, frames: int = 3) -> tuple[float, int]:
        """Median vertical disparity (px) of ORB matches on up to ``frames`` pairs, and their count.

        Raises ``StereoError`` when it exceeds ``MAX_VERTICAL_DISPARITY_PX``: in a rectified pair a
        point lies on the same row in both images. A clip with too few matches to tell passes.
        """
        orb = cv2.ORB_create(nfeatures=1000)
        bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        picks = sorted({round(i * (len(self.pairs) - 1) / max(frames - 1, 1)) for i in range(frames)})
        dy: list[float] = []
        for i in picks:
            p = self.pairs[i]
            left, right = (cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in (p.left, p.right))
            if left is None or right is None:
                continue
            kl, dl = orb.detectAndCompute(left, None)
            kr, dr = orb.detectAndCompute(right, None)
            if dl is None or dr is None:
                continue
            for pair in bf.knnMatch(dl, dr, k=2):
                # Lowe's ratio test: on smooth tissue most descriptors have several near twins,
                # and their matches, tens of pixels off in any direction, would outvote the rest.
                if len(pair) < 2 or pair[0].distance >= MATCH_RATIO * pair[1].distance:
                    continue
                m = pair[0]
                # Full-resolution keypoints only: those of coarser levels are placed to a pixel
                # of their level, which blurs the vertical offset being measured.
                if kl[m.queryIdx].octave != 0 or kr[m.trainIdx].octave != 0:
                    continue
                (xl, yl), (xr, yr) = kl[m.queryIdx].pt, kr[m.trainIdx].pt
                # Matches a rectified pair could have: the right point left of the left one.
                if -2.0 <= xl - xr + self.calibration.cx_offset <= self.calibration.width / 2:
                    dy.append(abs(yl - yr))
        if len(dy) < 20:
            return float("nan"), len(dy)
        median = float(np.median(dy))
        if median > MAX_VERTICAL_DISPARITY_PX:
            raise StereoError(
                f"{self.dir}: the pairs are not rectified: a point is {median:.1f} px apart vertically between "
                f"left and right (median of {len(dy)} ORB matches; at most {MAX_VERTICAL_DISPARITY_PX} px). "
                "Rectify the frames with the calibration (cv2.stereoRectify, cv2.remap) first"
            )
        return median, len(dy)


def _read_pairs(clip: Path) -> list[StereoPair]:
    listing = clip / PAIRS_FILE
    if listing.is_file():
        pairs = []
        for n, line in enumerate(listing.read_text().splitlines(), 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            fields = line.split()
            try:
                t = float(fields[0])
            except ValueError:
                t = float("nan")
            if len(fields) != 3 or not math.isfinite(t):
                raise StereoError(f'{listing}:{n}: expected "timestamp left right", got {line!r}')
            pairs.append(StereoPair(t, clip / fields[1], clip / fields[2]))
        return sorted(pairs, key=lambda p: p.timestamp)
    left, right = clip / LEFT_DIR, clip / RIGHT_DIR
    if not left.is_dir() or not right.is_dir():
        raise StereoError(f"{clip}: no {PAIRS_FILE}, and no {LEFT_DIR}/ and {RIGHT_DIR}/ folders")
    names = sorted({p.name for p in left.iterdir()} & {p.name for p in right.iterdir()})
    return [StereoPair(k / DEFAULT_FPS, left / n, right / n) for k, n in enumerate(names)]
