//! PNG output for people: RGB frames, colour-mapped depth, and contact sheets.

use std::path::Path;

use crate::render::RgbdBatch;

/// Writes an 8-bit RGB PNG.
pub fn write_rgb_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> std::io::Result<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(std::io::Error::other)?;
    w.write_image_data(rgb).map_err(std::io::Error::other)?;
    w.finish().map_err(std::io::Error::other)
}

/// Maps depth (mm) to colour with the turbo map between the frame's near and far valid depths;
/// empty pixels are black.
pub fn colorize_depth(depth: &[f32]) -> Vec<u8> {
    let valid = depth.iter().copied().filter(|&d| d > 0.0);
    let (lo, hi) = valid.fold((f32::INFINITY, 0.0f32), |(lo, hi), d| (lo.min(d), hi.max(d)));
    let span = (hi - lo).max(1e-3);
    depth
        .iter()
        .flat_map(|&d| {
            if d > 0.0 {
                turbo(1.0 - (d - lo) / span)
            } else {
                [0, 0, 0]
            }
        })
        .collect()
}

/// Google's Turbo colour map (polynomial approximation), t in [0, 1].
fn turbo(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) as f64;
    let r = 0.13572138
        + t * (4.61539260 + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261
        + t * (2.19418839 + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.10667330
        + t * (12.64194608 + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    [r, g, b].map(|v| (v.clamp(0.0, 1.0) * 255.0) as u8)
}

/// Tiles frames (RGB above colour-mapped depth) into one image, `columns` frames per row.
pub fn contact_sheet(batch: &RgbdBatch, columns: usize) -> (u32, u32, Vec<u8>) {
    let (w, h) = (batch.width as usize, batch.height as usize);
    let columns = columns.clamp(1, batch.frames.max(1));
    let rows = batch.frames.div_ceil(columns);
    let gap = 2;
    let (sw, sh) = (columns * (w + gap) + gap, rows * (2 * h + 3 * gap) + gap);
    let mut sheet = vec![255u8; sw * sh * 3];
    for f in 0..batch.frames {
        let (cx, cy) = (
            gap + (f % columns) * (w + gap),
            gap + (f / columns) * (2 * h + 3 * gap),
        );
        let depth = colorize_depth(batch.depth_frame(f));
        for (img, dy) in [(batch.rgb_frame(f), 0), (&depth[..], h + gap)] {
            for y in 0..h {
                let dst = ((cy + dy + y) * sw + cx) * 3;
                sheet[dst..dst + w * 3].copy_from_slice(&img[y * w * 3..(y + 1) * w * 3]);
            }
        }
    }
    (sw as u32, sh as u32, sheet)
}

/// Draws a polyline of pixel positions into an RGB image (thick Bresenham lines, clipped), with
/// a dot at every vertex.
pub fn draw_polyline(rgb: &mut [u8], width: u32, height: u32, points: &[(f64, f64)], color: [u8; 3]) {
    let (w, h) = (width as i64, height as i64);
    let mut put = |x: i64, y: i64, r: i64| {
        for dy in -r..=r {
            for dx in -r..=r {
                let (px, py) = (x + dx, y + dy);
                if px >= 0 && py >= 0 && px < w && py < h {
                    let o = ((py * w + px) * 3) as usize;
                    rgb[o..o + 3].copy_from_slice(&color);
                }
            }
        }
    };
    for pair in points.windows(2) {
        let (x0, y0) = (pair[0].0.round() as i64, pair[0].1.round() as i64);
        let (x1, y1) = (pair[1].0.round() as i64, pair[1].1.round() as i64);
        let steps = (x1 - x0).abs().max((y1 - y0).abs()).clamp(1, 4 * (w + h));
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            put(
                (x0 as f64 + t * (x1 - x0) as f64).round() as i64,
                (y0 as f64 + t * (y1 - y0) as f64).round() as i64,
                0,
            );
        }
    }
    for p in points {
        put(p.0.round() as i64, p.1.round() as i64, 1);
    }
}
