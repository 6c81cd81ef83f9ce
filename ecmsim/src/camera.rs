//! Pinhole intrinsics and their scaling to the render size.

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels (OpenCV convention: pixel centres at integer coordinates).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
}

/// Why a set of intrinsics cannot describe a camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IntrinsicsError {
    /// Width or height is zero.
    #[error("image size {width}x{height} must be positive")]
    EmptyImage {
        /// Width (px).
        width: u32,
        /// Height (px).
        height: u32,
    },
    /// A focal length is not a positive finite number.
    #[error("focal length {field} = {value} must be positive and finite")]
    BadFocal {
        /// `fx` or `fy`.
        field: &'static str,
        /// The value found.
        value: f64,
    },
    /// The principal point lies outside the image.
    #[error("principal point {field} = {value} lies outside the image (0..{limit})")]
    BadPrincipalPoint {
        /// `cx` or `cy`.
        field: &'static str,
        /// The value found.
        value: f64,
        /// The image extent along that axis.
        limit: u32,
    },
}

impl Intrinsics {
    /// Checks that the intrinsics describe a real camera.
    pub fn validate(&self) -> Result<(), IntrinsicsError> {
        if self.width == 0 || self.height == 0 {
            return Err(IntrinsicsError::EmptyImage {
                width: self.width,
                height: self.height,
            });
        }
        for (field, value) in [("fx", self.fx), ("fy", self.fy)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(IntrinsicsError::BadFocal { field, value });
            }
        }
        for (field, value, limit) in [("cx", self.cx, self.width), ("cy", self.cy, self.height)] {
            if !(value.is_finite() && value >= -0.5 && value <= limit as f64 - 0.5) {
                return Err(IntrinsicsError::BadPrincipalPoint { field, value, limit });
            }
        }
        Ok(())
    }

    /// The same camera resampled to `width`×`height` pixels (pixel-centre aware, so that the
    /// field of view and the optical axis are preserved).
    pub fn scaled_to(&self, width: u32, height: u32) -> Intrinsics {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        }
    }

    /// Projects a point in camera coordinates (mm) to continuous pixel coordinates.
    pub fn project(&self, p: &nalgebra::Vector3<f64>) -> (f64, f64) {
        (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }

    /// Horizontal field of view (radians).
    pub fn hfov(&self) -> f64 {
        2.0 * (self.width as f64 / (2.0 * self.fx)).atan()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Intrinsics {
        Intrinsics {
            fx: 1000.0,
            fy: 1000.0,
            cx: 639.5,
            cy: 511.5,
            width: 1280,
            height: 1024,
        }
    }

    #[test]
    fn scaling_keeps_centre_and_fov() {
        let s = cam().scaled_to(160, 128);
        assert_eq!((s.cx, s.cy), (79.5, 63.5));
        assert_eq!(s.fx, 125.0);
        assert!((s.hfov() - cam().hfov()).abs() < 1e-12);
    }

    #[test]
    fn validation_names_the_field() {
        let mut c = cam();
        c.fy = -1.0;
        assert!(matches!(
            c.validate(),
            Err(IntrinsicsError::BadFocal { field: "fy", .. })
        ));
        let mut c = cam();
        c.cx = 5000.0;
        assert!(matches!(
            c.validate(),
            Err(IntrinsicsError::BadPrincipalPoint { field: "cx", .. })
        ));
        let mut c = cam();
        c.width = 0;
        assert!(c.validate().is_err());
        assert!(cam().validate().is_ok());
    }
}
