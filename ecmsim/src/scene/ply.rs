//! Reading and writing `points.ply` (x, y, z as float/double mm; red, green, blue as uchar).
//!
//! Reading goes through the maintained `ply-rs-bw` parser (ASCII and binary, either endianness);
//! other properties (normals, alpha, ...) and other elements (faces) are ignored. Colours named
//! `diffuse_red`, `diffuse_green`, `diffuse_blue` (older MeshLab, several scanners) are read as
//! `red`, `green`, `blue` where those are absent. Writing is the
//! one fixed layout we produce (binary little-endian float xyz + uchar rgb), done directly.

use std::io::{BufReader, BufWriter, Write};
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{ElementDef, KeyMap, Property, PropertyAccess, PropertyType, ScalarType};

use super::error::SceneError;

/// Points read from a PLY file, in file order.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct PlyPoints {
    /// Positions (mm).
    pub positions: Vec<[f32; 3]>,
    /// Colours.
    pub colors: Vec<[u8; 3]>,
}

#[derive(Default)]
struct Vertex {
    p: [f64; 3],
    c: [u8; 3],
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex::default()
    }
    fn set_float(&mut self, name: &str, v: f32) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_double(name, v as f64)
    }
    fn set_double(&mut self, name: &str, v: f64) -> ply_rs_bw::ply::PropertyAccessResult {
        match name {
            "x" => self.p[0] = v,
            "y" => self.p[1] = v,
            "z" => self.p[2] = v,
            _ => return ply_rs_bw::ply::PropertyAccessResult::Ignored,
        }
        ply_rs_bw::ply::PropertyAccessResult::Set
    }
    fn set_uchar(&mut self, name: &str, v: u8) -> ply_rs_bw::ply::PropertyAccessResult {
        match name {
            "red" => self.c[0] = v,
            "green" => self.c[1] = v,
            "blue" => self.c[2] = v,
            _ => return ply_rs_bw::ply::PropertyAccessResult::Ignored,
        }
        ply_rs_bw::ply::PropertyAccessResult::Set
    }
    fn set_property(&mut self, _: &str, _: Property) -> ply_rs_bw::ply::PropertyAccessResult {
        ply_rs_bw::ply::PropertyAccessResult::Ignored
    }
}

/// Any element we do not use (faces, edges, ...), parsed only to skip it.
struct Ignored;

impl PropertyAccess for Ignored {
    fn new() -> Self {
        Ignored
    }
}

fn ply_error(path: &Path, e: ply_rs_bw::parser::ParseError) -> SceneError {
    SceneError::Ply {
        path: path.to_owned(),
        line: e.line(),
        message: e.to_string(),
    }
}

/// Reads the vertices of a PLY file and checks them (colour present, coordinates finite).
pub fn read_ply(path: &Path) -> Result<PlyPoints, SceneError> {
    let file = std::fs::File::open(path).map_err(|e| SceneError::io(path, e))?;
    let mut reader = Reader::new(BufReader::with_capacity(1 << 20, file));
    let vertex_parser = Parser::<Vertex>::new();
    let mut header = vertex_parser
        .read_header(&mut reader)
        .map_err(|e| ply_error(path, e))?;
    let Some(vertex_def) = header.elements.get_mut("vertex") else {
        return Err(SceneError::MissingProperty {
            path: path.to_owned(),
            property: "vertex",
        });
    };
    read_colour_aliases(vertex_def);
    check_types(path, vertex_def)?;

    let mut vertices = Vec::new();
    for (name, element) in &header.elements {
        if name == "vertex" {
            vertices = vertex_parser
                .read_payload_for_element(&mut reader, element, &header)
                .map_err(|e| ply_error(path, e))?;
            break;
        }
        Parser::<Ignored>::new()
            .read_payload_for_element(&mut reader, element, &header)
            .map_err(|e| ply_error(path, e))?;
    }
    if vertices.is_empty() {
        return Err(SceneError::NoPoints {
            path: path.to_owned(),
        });
    }
    let mut out = PlyPoints {
        positions: Vec::with_capacity(vertices.len()),
        colors: Vec::with_capacity(vertices.len()),
    };
    for (index, v) in vertices.iter().enumerate() {
        for (k, property) in ["x", "y", "z"].into_iter().enumerate() {
            let value = v.p[k];
            if !value.is_finite() || !(value as f32).is_finite() {
                return Err(SceneError::NonFinite {
                    path: path.to_owned(),
                    index,
                    property,
                    value,
                });
            }
        }
        out.positions.push(v.p.map(|c| c as f32));
        out.colors.push(v.c);
    }
    Ok(out)
}

/// Renames `diffuse_red` (and green, blue) to `red` where `red` is absent, in place: the payload
/// is read in the header's property order, which must not change.
fn read_colour_aliases(def: &mut ElementDef) {
    let renames: Vec<(String, &str)> = ["red", "green", "blue"]
        .into_iter()
        .filter(|c| !def.properties.contains_key(*c))
        .map(|c| (format!("diffuse_{c}"), c))
        .filter(|(alias, _)| def.properties.contains_key(alias))
        .collect();
    if renames.is_empty() {
        return;
    }
    let properties = std::mem::take(&mut def.properties);
    def.properties = properties
        .into_iter()
        .map(|(name, mut p)| {
            if let Some((_, c)) = renames.iter().find(|(alias, _)| *alias == name) {
                p.name = (*c).to_owned();
                ((*c).to_owned(), p)
            } else {
                (name, p)
            }
        })
        .collect::<KeyMap<_>>();
}

fn check_types(path: &Path, def: &ply_rs_bw::ply::ElementDef) -> Result<(), SceneError> {
    let required: [(&'static str, &'static str); 6] = [
        ("x", "float or double"),
        ("y", "float or double"),
        ("z", "float or double"),
        ("red", "uchar"),
        ("green", "uchar"),
        ("blue", "uchar"),
    ];
    for (property, expected) in required {
        let Some(p) = def.properties.get(property) else {
            return Err(SceneError::MissingProperty {
                path: path.to_owned(),
                property,
            });
        };
        let ok = matches!(
            (&p.data_type, expected),
            (
                PropertyType::Scalar(ScalarType::Float | ScalarType::Double),
                "float or double"
            ) | (PropertyType::Scalar(ScalarType::UChar), "uchar")
        );
        if !ok {
            return Err(SceneError::PropertyType {
                path: path.to_owned(),
                property: property.to_owned(),
                found: format!("{:?}", p.data_type),
                expected,
            });
        }
    }
    Ok(())
}

/// Writes points as binary little-endian PLY (float x, y, z; uchar red, green, blue).
pub fn write_ply(path: &Path, positions: &[[f32; 3]], colors: &[[u8; 3]]) -> std::io::Result<()> {
    assert_eq!(positions.len(), colors.len());
    let mut w = BufWriter::with_capacity(1 << 20, std::fs::File::create(path)?);
    write!(
        w,
        "ply\nformat binary_little_endian 1.0\ncomment ecmsim scene, units mm\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        positions.len()
    )?;
    let mut record = [0u8; 15];
    for (p, c) in positions.iter().zip(colors) {
        for k in 0..3 {
            record[4 * k..4 * k + 4].copy_from_slice(&p[k].to_le_bytes());
        }
        record[12..15].copy_from_slice(c);
        w.write_all(&record)?;
    }
    w.flush()
}
