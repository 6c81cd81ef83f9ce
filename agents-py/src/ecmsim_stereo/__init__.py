"""Depth from rectified stereo laparoscope clips, the first step of ``ecmsim reconstruct --stereo``.

The paper builds each scene from stereo endoscope video: depth by stereo matching, then ICP and
fusion. This package is the matching: a clip in SCARED's layout (``clip``) goes through OpenCV's
semi-global matcher with its left-right check and confidence masks (``matcher``) into an RGB-D clip
in the TUM layout (``cli``, the ``ecmsim-stereo`` command), which ``ecmsim reconstruct`` aligns and
fuses as it does any RGB-D clip. docs/rgbd.md, "Stereo clips", describes the layout and the masks.

A package of its own beside ``ecmsim_agents``: ``ecmsim reconstruct --stereo`` starts it once per
clip, and importing ``ecmsim_agents`` (gymnasium, zenoh) would add a quarter of a second to each.
It needs OpenCV and numpy only.
"""

from .clip import StereoCalibration, StereoClip, StereoError, StereoPair
from .matcher import MatcherConfig, StereoMatcher

__all__ = ["MatcherConfig", "StereoCalibration", "StereoClip", "StereoError", "StereoMatcher", "StereoPair"]
