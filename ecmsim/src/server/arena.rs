//! The observation arena (PROTOCOL.md, "Observation arena"): a shared-memory file a client made
//! on the server's host, mapped at `create`, into which each reset and step reply's frames are
//! written, two slots in turn, so that they cross no socket and no reply. The mapping lives as
//! long as its group: closing it, its lease running out and its owner's liveliness going all
//! unmap it.

use std::fs::OpenOptions;
use std::os::unix::fs::MetadataExt;

use memmap2::MmapMut;
use protocol::{DepthEncoding, ErrorCode, ErrorReply};
use rayon::prelude::*;

use super::group::depth_to_u16;
use crate::render::RgbdBatch;

/// Where arenas live, and how their names begin (then 32 lowercase hex digits).
const DIR: &str = "/dev/shm/";
const PREFIX: &str = "ecmsim-arena-";

/// Bytes copied per rayon task.
const TASK_BYTES: usize = 1 << 16;

/// A client's arena, mapped.
pub struct Arena {
    map: MmapMut,
    slot_bytes: usize,
    /// The slot the next reply's frames go to.
    next: usize,
}

impl std::fmt::Debug for Arena {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Arena({} bytes a slot, next {})", self.slot_bytes, self.next)
    }
}

/// True for `/dev/shm/ecmsim-arena-` and 32 lowercase hex digits: the only files the server
/// will write into, so that a request cannot point it at any other file.
pub fn valid_path(path: &str) -> bool {
    let hex = path.strip_prefix(DIR).and_then(|n| n.strip_prefix(PREFIX));
    hex.is_some_and(|h| {
        h.len() == 32
            && h.bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
    })
}

impl Arena {
    /// Maps the arena at `path`, which must hold two slots of `slot_bytes`. A bad name is
    /// `bad_request`; a file that is missing (another host's, or removed), not a regular file,
    /// swapped while opened, of another size or not fully allocated is `arena_unavailable`.
    pub fn open(path: &str, slot_bytes: u64) -> Result<Arena, ErrorReply> {
        if !valid_path(path) {
            return Err(ErrorReply::new(
                ErrorCode::BadRequest,
                format!("arena = {path:?}: must be {DIR}{PREFIX} followed by 32 lowercase hex digits"),
            ));
        }
        let unavailable =
            |why: String| ErrorReply::new(ErrorCode::ArenaUnavailable, format!("arena {path}: {why}"));
        // lstat first, then the opened file's own identity: a symbolic link put in its place
        // between the two is refused, not followed.
        let seen = std::fs::symlink_metadata(path)
            .map_err(|e| unavailable(format!("{e} (a file on another host, or removed before create)")))?;
        if !seen.file_type().is_file() {
            return Err(unavailable("not a regular file".into()));
        }
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| unavailable(e.to_string()))?;
        let meta = file.metadata().map_err(|e| unavailable(e.to_string()))?;
        if (meta.dev(), meta.ino()) != (seen.dev(), seen.ino()) {
            return Err(unavailable("replaced while it was opened".into()));
        }
        let want = 2 * slot_bytes;
        if meta.len() != want {
            return Err(unavailable(format!(
                "{} bytes, where this group needs {want} (two slots of {slot_bytes})",
                meta.len()
            )));
        }
        // Pages of a sparse file are allocated when first written: on a full /dev/shm (Docker
        // gives 64 MiB) that write is a SIGBUS in the server. Only a fully allocated file is safe.
        if meta.blocks().saturating_mul(512) < want {
            return Err(unavailable(format!(
                "only {} of its {want} bytes are allocated: allocate it (posix_fallocate) before create",
                meta.blocks() * 512
            )));
        }
        if want == 0 {
            return Err(unavailable(
                "a group without frames has nothing to put in it".into(),
            ));
        }
        // SAFETY: the mapping is of a regular file of exactly `want` bytes, checked above. The
        // server only writes to it; the client reads it, and a client that writes to it too can
        // spoil no more than its own frames (the server never reads the arena back).
        #[allow(unsafe_code)]
        let map =
            unsafe { MmapMut::map_mut(&file) }.map_err(|e| unavailable(format!("cannot map it: {e}")))?;
        Ok(Arena {
            map,
            slot_bytes: slot_bytes as usize,
            next: 0,
        })
    }

    /// Writes a rendered batch into the next slot (RGB, then depth in `enc`, little-endian as on
    /// the wire) and returns that slot.
    pub fn write(&mut self, batch: &RgbdBatch, enc: DepthEncoding) -> u32 {
        let slot = self.next;
        self.next ^= 1;
        let n = batch.frames * batch.pixels();
        let bytes = &mut self.map[slot * self.slot_bytes..(slot + 1) * self.slot_bytes];
        let (rgb, depth) = bytes.split_at_mut(n * 3);
        copy(&batch.rgb[..n * 3], rgb);
        match enc {
            DepthEncoding::None => {}
            DepthEncoding::Float32 => copy(bytemuck::cast_slice(&batch.depth[..n]), depth),
            DepthEncoding::Uint16 => depth
                .par_chunks_mut(TASK_BYTES)
                .zip(batch.depth[..n].par_chunks(TASK_BYTES / 2))
                .for_each(|(out, d)| {
                    for (o, &v) in out.chunks_exact_mut(2).zip(d) {
                        o.copy_from_slice(&depth_to_u16(v).to_le_bytes());
                    }
                }),
        }
        slot as u32
    }
}

fn copy(from: &[u8], to: &mut [u8]) {
    to.par_chunks_mut(TASK_BYTES)
        .zip(from.par_chunks(TASK_BYTES))
        .for_each(|(t, f)| t.copy_from_slice(f));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_arena_names_under_dev_shm_are_valid() {
        assert!(valid_path(
            "/dev/shm/ecmsim-arena-0123456789abcdef0123456789abcdef"
        ));
        for bad in [
            "/dev/shm/ecmsim-arena-0123456789ABCDEF0123456789abcdef",
            "/dev/shm/ecmsim-arena-0123",
            "/dev/shm/ecmsim-arena-0123456789abcdef0123456789abcdef0",
            "/dev/shm/../etc/ecmsim-arena-0123456789abcdef0123456789abcdef",
            "/tmp/ecmsim-arena-0123456789abcdef0123456789abcdef",
            "/etc/passwd",
        ] {
            assert!(!valid_path(bad), "{bad}");
        }
    }
}
