//! Wire types shared by the ECMSim server and its clients (filled by the server issue).

/// Version of the wire protocol; bumped on any incompatible change.
pub const PROTOCOL_VERSION: u32 = 1;
