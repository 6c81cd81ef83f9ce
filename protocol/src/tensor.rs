//! Typed arrays on the wire: `{dtype, shape, data}` with little-endian, C-order bytes.

use std::borrow::Cow;
use std::fmt;
use std::marker::PhantomData;

use serde::de::{MapAccess, Visitor, value::MapAccessDeserializer};
use serde::{Deserialize, Deserializer, Serialize};

use crate::ProtocolError;

/// Element type of a [`Tensor`]; spelled as numpy spells it, so `numpy.dtype(name)` works.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    /// 1 byte, 0 or 1.
    Bool,
    /// Unsigned byte.
    Uint8,
    /// Little-endian u16.
    Uint16,
    /// Little-endian u32.
    Uint32,
    /// Little-endian i32.
    Int32,
    /// Little-endian IEEE-754 single.
    Float32,
    /// Little-endian IEEE-754 double.
    Float64,
}

impl DType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::Bool | DType::Uint8 => 1,
            DType::Uint16 => 2,
            DType::Uint32 | DType::Int32 | DType::Float32 => 4,
            DType::Float64 => 8,
        }
    }

    /// The numpy name (`float32`, ...).
    pub fn name(self) -> &'static str {
        match self {
            DType::Bool => "bool",
            DType::Uint8 => "uint8",
            DType::Uint16 => "uint16",
            DType::Uint32 => "uint32",
            DType::Int32 => "int32",
            DType::Float32 => "float32",
            DType::Float64 => "float64",
        }
    }
}

/// An n-dimensional array. `data` holds `shape.product() * dtype.size()` bytes, little-endian,
/// C order (last index fastest). Borrows when it can: the server encodes straight from its
/// buffers and a client can decode without copying the payload. Decodes from a map only: serde's
/// derive would also take `[dtype, shape, data]` by position, which PROTOCOL.md §4 refuses.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Tensor<'a> {
    /// Element type.
    pub dtype: DType,
    /// Dimensions, outermost first.
    pub shape: Vec<u64>,
    /// The elements' bytes.
    #[serde(with = "serde_bytes", borrow)]
    pub data: Cow<'a, [u8]>,
}

impl<'de: 'a, 'a> Deserialize<'de> for Tensor<'a> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        /// The map's fields, as serde's derive reads them (unknown fields ignored).
        #[derive(Deserialize)]
        struct Fields<'a> {
            dtype: DType,
            shape: Vec<u64>,
            #[serde(with = "serde_bytes", borrow)]
            data: Cow<'a, [u8]>,
        }

        struct MapOnly<'a>(PhantomData<&'a ()>);

        impl<'de: 'a, 'a> Visitor<'de> for MapOnly<'a> {
            type Value = Tensor<'a>;

            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a tensor as a map {dtype, shape, data}")
            }

            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Tensor<'a>, A::Error> {
                let Fields { dtype, shape, data } = Fields::deserialize(MapAccessDeserializer::new(map))?;
                Ok(Tensor { dtype, shape, data })
            }
        }

        d.deserialize_map(MapOnly(PhantomData))
    }
}

macro_rules! typed {
    ($from:ident, $to:ident, $t:ty, $dtype:expr) => {
        /// A tensor of these values (copied into little-endian bytes).
        pub fn $from(shape: &[usize], values: &[$t]) -> Tensor<'static> {
            assert_eq!(
                shape.iter().product::<usize>(),
                values.len(),
                "shape does not fit the values"
            );
            Tensor {
                dtype: $dtype,
                shape: shape.iter().map(|&d| d as u64).collect(),
                data: Cow::Owned(values.iter().flat_map(|v| v.to_le_bytes()).collect()),
            }
        }

        /// The values, checked against dtype and shape.
        pub fn $to(&self) -> Result<Vec<$t>, ProtocolError> {
            self.check_dtype($dtype)?;
            const N: usize = std::mem::size_of::<$t>();
            Ok(self
                .data
                .chunks_exact(N)
                .map(|c| <$t>::from_le_bytes(c.try_into().expect("chunk of N bytes")))
                .collect())
        }
    };
}

impl<'a> Tensor<'a> {
    /// A tensor over bytes that are already in the wire layout.
    pub fn from_bytes(dtype: DType, shape: &[usize], data: impl Into<Cow<'a, [u8]>>) -> Tensor<'a> {
        Tensor {
            dtype,
            shape: shape.iter().map(|&d| d as u64).collect(),
            data: data.into(),
        }
    }

    /// Number of elements the shape implies (None on overflow).
    pub fn elements(&self) -> Option<usize> {
        self.shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(usize::try_from(d).ok()?))
    }

    /// Checks that `data` holds exactly the bytes the shape and dtype imply.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        let expected = self.elements().and_then(|n| n.checked_mul(self.dtype.size()));
        if expected != Some(self.data.len()) {
            return Err(ProtocolError::BadTensor(format!(
                "shape {:?} of {} needs {} bytes, data has {}",
                self.shape,
                self.dtype.name(),
                expected.map_or("too many".to_string(), |n| n.to_string()),
                self.data.len()
            )));
        }
        Ok(())
    }

    /// Checks dtype and size.
    pub fn check_dtype(&self, dtype: DType) -> Result<(), ProtocolError> {
        if self.dtype != dtype {
            return Err(ProtocolError::BadTensor(format!(
                "dtype is {}, expected {}",
                self.dtype.name(),
                dtype.name()
            )));
        }
        self.validate()
    }

    /// Checks the shape (and size).
    pub fn check_shape(&self, shape: &[usize]) -> Result<(), ProtocolError> {
        if self.shape.len() != shape.len() || self.shape.iter().zip(shape).any(|(&a, &b)| a != b as u64) {
            return Err(ProtocolError::BadTensor(format!(
                "shape is {:?}, expected {:?}",
                self.shape, shape
            )));
        }
        self.validate()
    }

    /// Values of a float32 or float64 tensor as f64 (actions may come in either).
    pub fn to_f64_lossless(&self) -> Result<Vec<f64>, ProtocolError> {
        match self.dtype {
            DType::Float32 => Ok(self.to_f32()?.into_iter().map(f64::from).collect()),
            DType::Float64 => self.to_f64(),
            other => Err(ProtocolError::BadTensor(format!(
                "dtype is {}, expected float32 or float64",
                other.name()
            ))),
        }
    }

    /// Values of a bool tensor (any non-zero byte is true).
    pub fn to_bool(&self) -> Result<Vec<bool>, ProtocolError> {
        self.check_dtype(DType::Bool)?;
        Ok(self.data.iter().map(|&b| b != 0).collect())
    }

    /// A bool tensor.
    pub fn from_bool(values: &[bool]) -> Tensor<'static> {
        Tensor {
            dtype: DType::Bool,
            shape: vec![values.len() as u64],
            data: Cow::Owned(values.iter().map(|&b| u8::from(b)).collect()),
        }
    }

    /// An owned copy (detached from the payload it was decoded from).
    pub fn into_owned(self) -> Tensor<'static> {
        Tensor {
            dtype: self.dtype,
            shape: self.shape,
            data: Cow::Owned(self.data.into_owned()),
        }
    }

    typed!(from_u16, to_u16, u16, DType::Uint16);
    typed!(from_u32, to_u32, u32, DType::Uint32);
    typed!(from_i32, to_i32, i32, DType::Int32);
    typed!(from_f32, to_f32, f32, DType::Float32);
    typed!(from_f64, to_f64, f64, DType::Float64);
}
