"""Depth from rectified stereo laparoscope clips, the first step of ``ecmsim reconstruct --stereo``.

The paper builds each scene from stereo endoscope video: depth by stereo matching, then ICP and
fusion. This package is the matching: a clip in SCARED's layout (``clip``) goes through OpenCV's
semi-global matcher with its left-right check and confidence masks (``matcher``) into an RGB-D clip
in the TUM layout (``cli``, the ``ecmsim-stereo`` command), which ``ecmsim reconstruct`` aligns and
fuses as it does any RGB-D clip. docs/rgbd.md, "Stereo clips", describes the layout and the masks.

A package of its own beside ``ecmsim_agents``: it needs OpenCV and numpy only, not gymnasium,
zenoh or torch, so that preparing scenes from video does not need the learner's stack.
``ecmsim reconstruct --stereo`` starts it once per clip: 0.27 s (median of 5, warm), against
0.29 s when ``ecmsim_agents`` comes along.
"""

from .clip import StereoCalibration, StereoClip, StereoError, StereoPair
from .matcher import MatcherConfig, StereoMatcher

__all__ = ["MatcherConfig", "StereoCalibration", "StereoClip", "StereoError", "StereoMatcher", "StereoPair"]
