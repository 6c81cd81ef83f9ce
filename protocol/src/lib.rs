//! Wire types of the ECMSim protocol, shared by the server and its clients.
//!
//! A request is a Zenoh query on `ecmsim/<namespace>/<method>` whose payload is a MessagePack
//! map (named fields, [`encode`]); the reply is one MessagePack map, or an error reply
//! ([`ErrorReply`]). `protocol/PROTOCOL.md` is the full specification.

mod error;
pub mod keys;
mod messages;
mod tensor;

pub use error::{ErrorCode, ErrorReply, ProtocolError};
pub use messages::*;
pub use tensor::{DType, Tensor};

/// Version of the wire protocol; bumped on any incompatible change.
pub const PROTOCOL_VERSION: u32 = 1;

/// Scale of uint16 depth: depth_mm = value × this (1/64 mm: exact in binary, ≤ 1023.98 mm).
pub const DEPTH_U16_SCALE_MM: f64 = 1.0 / 64.0;

/// Deepest nesting of maps and arrays any message may have (a message's own map is level 1).
/// Real messages nest at most 5 deep; the bound keeps every decoder's recursion, and so its
/// stack, small whatever a peer sends (PROTOCOL.md §2).
pub const MAX_NESTING: usize = 64;

/// Encodes a message as a MessagePack map with named fields.
pub fn encode<T: serde::Serialize + ?Sized>(msg: &T) -> Vec<u8> {
    rmp_serde::to_vec_named(msg).expect("protocol messages always serialize")
}

/// Encodes into a writer (e.g. a shared-memory buffer).
pub fn encode_into<T: serde::Serialize + ?Sized, W: std::io::Write>(
    msg: &T,
    out: &mut W,
) -> Result<(), rmp_serde::encode::Error> {
    msg.serialize(&mut rmp_serde::Serializer::new(out).with_struct_map())
}

/// Decodes a message; an empty payload decodes as an empty map (so `info` and `ping` may be
/// sent without one). Borrowed byte fields point into `bytes`. Nesting past [`MAX_NESTING`] is
/// refused before it is recursed into.
pub fn decode<'a, T: serde::Deserialize<'a>>(bytes: &'a [u8]) -> Result<T, ProtocolError> {
    const EMPTY_MAP: &[u8] = &[0x80];
    let bytes = if bytes.is_empty() { EMPTY_MAP } else { bytes };
    let mut de = rmp_serde::Deserializer::from_read_ref(bytes);
    // rmp-serde refuses the level at which its budget reaches 0: a budget of N allows N − 1.
    de.set_max_depth(MAX_NESTING + 1);
    T::deserialize(&mut de).map_err(|e| match e {
        rmp_serde::decode::Error::DepthLimitExceeded => ProtocolError::TooDeep,
        e => ProtocolError::Decode(e),
    })
}
