//! RGB-D clips in the TUM RGB-D layout: what depth-estimation and SLAM tools read and write, and
//! what `ecmsim render --format tum-rgbd` writes and `ecmsim reconstruct` reads.
//!
//! ```text
//! DIR/rgb/<t>.png        8-bit RGB (RGBA and grey are read too)
//! DIR/depth/<t>.png      16-bit grey: depth_mm = value / depth_units_per_mm, 0 = no measurement
//! DIR/rgb.txt            "timestamp rgb/<t>.png" per line, `#` comments (TUM's header)
//! DIR/depth.txt          "timestamp depth/<t>.png"
//! DIR/associations.txt   optional: "t_rgb rgb/… t_depth depth/…" (TUM's associate.py output)
//! DIR/groundtruth.txt    optional: the camera path, TUM trajectory (world_from_camera, metres)
//! DIR/intrinsics.toml    the `[intrinsics]` table of scene.toml and `depth_units_per_mm`
//! DIR/mask/<t>.png       optional, per RGB frame (same file name): non-zero = ignore the pixel
//! ```
//!
//! Without an associations file, each depth frame is paired with the RGB frame nearest in time,
//! within 20 ms (associate.py's default), each RGB frame used once. Ground-truth poses are paired
//! with frames the same way (`associate`), by time, not by index. `groundtruth.txt` is in metres,
//! as TUM defines it; the clip holds it in mm, the project's unit.
//!
//! `stereo`: rectified stereo clips in SCARED's layout, what `ecmsim render --format stereo`
//! writes and `ecmsim reconstruct --stereo` reads (through the `ecmsim-stereo` matcher).

pub mod layout;
pub mod noise;
mod png16;
pub mod render;
pub mod stereo;

pub use layout::{
    ClipFrame, FrameImages, MAX_ASSOCIATION_GAP_S, MAX_GROUNDTRUTH_EXTENT_M, MM_PER_M, RgbdClip, RgbdError,
    RgbdIntrinsics, TUM_DEPTH_UNITS_PER_MM, associate, read_groundtruth, write_clip, write_groundtruth,
};
pub use noise::DepthNoise;
pub use render::{scene_views, write_scene_clip};
pub use stereo::{ImageNoise, write_stereo_clip};

/// A square-pixel camera of 100 px focal length centred on a `w`×`h` image (unit tests).
#[cfg(test)]
pub(crate) fn test_camera(w: u32, h: u32) -> crate::camera::Intrinsics {
    crate::camera::Intrinsics {
        fx: 100.0,
        fy: 100.0,
        cx: (w as f64 - 1.0) / 2.0,
        cy: (h as f64 - 1.0) / 2.0,
        width: w,
        height: h,
    }
}
