//! The PNG reads and writes of the layout: 8-bit colour, 16-bit depth, 8-bit masks.

use std::path::Path;

use super::RgbdError;

fn bad(path: &Path, message: impl Into<String>) -> RgbdError {
    RgbdError::Image {
        path: path.to_owned(),
        message: message.into(),
    }
}

/// A decoded PNG: size, channels, bit depth and its samples (16-bit ones big-endian, as stored).
struct Decoded {
    width: u32,
    height: u32,
    channels: usize,
    sixteen: bool,
    data: Vec<u8>,
}

fn decode(path: &Path) -> Result<Decoded, RgbdError> {
    let file = std::fs::File::open(path).map_err(|e| RgbdError::io(path, e))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    // Palettes expand to RGB; 16-bit samples stay 16-bit (no STRIP_16).
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(|e| bad(path, e.to_string()))?;
    let mut data = vec![
        0;
        reader
            .output_buffer_size()
            .ok_or_else(|| bad(path, "image too large"))?
    ];
    let info = reader
        .next_frame(&mut data)
        .map_err(|e| bad(path, e.to_string()))?;
    data.truncate(info.buffer_size());
    Ok(Decoded {
        width: info.width,
        height: info.height,
        channels: info.color_type.samples(),
        sixteen: info.bit_depth == png::BitDepth::Sixteen,
        data,
    })
}

/// An 8-bit RGB image (RGB, RGBA or grey PNG; 16-bit colour is cut to its high bytes).
pub fn read_rgb(path: &Path) -> Result<(u32, u32, Vec<u8>), RgbdError> {
    let d = decode(path)?;
    let step = if d.sixteen { 2 } else { 1 };
    let px = d.width as usize * d.height as usize;
    let sample = |i: usize| d.data[i * step];
    let mut rgb = Vec::with_capacity(px * 3);
    for p in 0..px {
        let base = p * d.channels;
        match d.channels {
            1 | 2 => rgb.extend_from_slice(&[sample(base); 3]),
            3 | 4 => rgb.extend_from_slice(&[sample(base), sample(base + 1), sample(base + 2)]),
            n => return Err(bad(path, format!("{n} channels"))),
        }
    }
    Ok((d.width, d.height, rgb))
}

/// A 16-bit grey depth image as its raw values.
pub fn read_depth(path: &Path) -> Result<(u32, u32, Vec<u16>), RgbdError> {
    let d = decode(path)?;
    if !d.sixteen || d.channels != 1 {
        return Err(bad(
            path,
            format!(
                "depth must be a 16-bit grey PNG, this is {}-bit with {} channel(s)",
                if d.sixteen { 16 } else { 8 },
                d.channels
            ),
        ));
    }
    let values = d
        .data
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    Ok((d.width, d.height, values))
}

/// A mask: `true` where any channel is non-zero.
pub fn read_mask(path: &Path) -> Result<(u32, u32, Vec<bool>), RgbdError> {
    let d = decode(path)?;
    let per_px = d.channels * if d.sixteen { 2 } else { 1 };
    Ok((
        d.width,
        d.height,
        d.data
            .chunks_exact(per_px)
            .map(|p| p.iter().any(|&v| v != 0))
            .collect(),
    ))
}

/// Writes a 16-bit grey PNG.
pub fn write_depth(path: &Path, width: u32, height: u32, values: &[u16]) -> std::io::Result<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    let mut w = enc.write_header().map_err(std::io::Error::other)?;
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_be_bytes()).collect();
    w.write_image_data(&bytes).map_err(std::io::Error::other)?;
    w.finish().map_err(std::io::Error::other)
}
