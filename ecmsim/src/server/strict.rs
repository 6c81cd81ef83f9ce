//! The one encoding requests may use (PROTOCOL.md §2), checked before decoding: rmp-serde alone
//! would also read a struct from an array by position, integer keys, tensor data as a list or a
//! string, and ignore trailing bytes; every client is held to maps keyed by UTF-8 names instead.

/// Why a payload is not in the protocol's encoding.
pub type StrictError = String;

/// Checks that `payload` is exactly one MessagePack map whose keys (at every depth) are UTF-8
/// strings, and in which every tensor (a map with `dtype`, `shape` and `data`) has `data` as bin.
pub fn check(payload: &[u8]) -> Result<(), StrictError> {
    let mut r = Reader { buf: payload, at: 0 };
    match r.peek()? {
        0x80..=0x8f | 0xde | 0xdf => {}
        m => return Err(format!("a request is a map keyed by field name, not {}", kind(m))),
    }
    r.value()?;
    if r.at != payload.len() {
        return Err(format!("{} bytes after the request's map", payload.len() - r.at));
    }
    Ok(())
}

/// What a marker starts, for messages.
fn kind(m: u8) -> &'static str {
    match m {
        0x90..=0x9f | 0xdc | 0xdd => "an array",
        0xa0..=0xbf | 0xd9..=0xdb => "a string",
        0xc4..=0xc6 => "bin",
        0xc0 => "nil",
        _ => "a number or other scalar",
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn peek(&self) -> Result<u8, StrictError> {
        self.buf
            .get(self.at)
            .copied()
            .ok_or_else(|| "truncated message".to_owned())
    }

    fn take(&mut self, n: usize) -> Result<&[u8], StrictError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or("truncated message")?;
        let s = &self.buf[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn uint(&mut self, bytes: usize) -> Result<usize, StrictError> {
        Ok(self
            .take(bytes)?
            .iter()
            .fold(0usize, |v, &b| (v << 8) | b as usize))
    }

    /// Skips one value, checking maps (and the tensors in them) on the way.
    fn value(&mut self) -> Result<(), StrictError> {
        let m = self.peek()?;
        self.at += 1;
        match m {
            0x00..=0x7f | 0xe0..=0xff | 0xc0 | 0xc2 | 0xc3 => Ok(()),
            0x80..=0x8f => self.map(usize::from(m & 0x0f)),
            0xde | 0xdf => {
                let n = self.uint(if m == 0xde { 2 } else { 4 })?;
                self.map(n)
            }
            0x90..=0x9f => self.array(usize::from(m & 0x0f)),
            0xdc | 0xdd => {
                let n = self.uint(if m == 0xdc { 2 } else { 4 })?;
                self.array(n)
            }
            0xa0..=0xbf => self.take(usize::from(m & 0x1f)).map(drop),
            0xd9..=0xdb | 0xc4..=0xc6 => {
                let width = [1, 2, 4][usize::from((m - if m >= 0xd9 { 0xd9 } else { 0xc4 }) & 3)];
                let n = self.uint(width)?;
                self.take(n).map(drop)
            }
            0xcc | 0xd0 => self.take(1).map(drop),
            0xcd | 0xd1 => self.take(2).map(drop),
            0xca | 0xce | 0xd2 => self.take(4).map(drop),
            0xcb | 0xcf | 0xd3 => self.take(8).map(drop),
            0xd4..=0xd8 => self.take(1 + [1, 2, 4, 8, 16][usize::from(m - 0xd4)]).map(drop),
            0xc7..=0xc9 => {
                let n = self.uint([1, 2, 4][usize::from(m - 0xc7)])?;
                self.take(1 + n).map(drop)
            }
            _ => Err(format!("byte 0x{m:02x} starts no MessagePack value")),
        }
    }

    fn array(&mut self, n: usize) -> Result<(), StrictError> {
        (0..n).try_for_each(|_| self.value())
    }

    fn map(&mut self, n: usize) -> Result<(), StrictError> {
        let mut keys = Vec::with_capacity(n.min(64));
        let mut data_marker = None;
        for _ in 0..n {
            let key = self.key()?;
            if key == "data" {
                data_marker = Some(self.peek()?);
            }
            keys.push(key);
            self.value()?;
        }
        let is_tensor = ["dtype", "shape", "data"]
            .iter()
            .all(|k| keys.iter().any(|x| x == k));
        if let (true, Some(m)) = (is_tensor, data_marker)
            && !(0xc4..=0xc6).contains(&m)
        {
            return Err(format!("a tensor's data must be bin, not {}", kind(m)));
        }
        Ok(())
    }

    fn key(&mut self) -> Result<String, StrictError> {
        let m = self.peek()?;
        let n = match m {
            0xa0..=0xbf => {
                self.at += 1;
                usize::from(m & 0x1f)
            }
            0xd9..=0xdb => {
                self.at += 1;
                self.uint([1, 2, 4][usize::from(m - 0xd9)])?
            }
            _ => return Err(format!("map keys are field names (strings), not {}", kind(m))),
        };
        let bytes = self.take(n)?;
        std::str::from_utf8(bytes)
            .map(str::to_owned)
            .map_err(|_| "a map key is not UTF-8".to_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::check;

    #[test]
    fn only_maps_with_string_keys_and_bin_tensor_data_pass() {
        // {"group": 5}
        assert!(check(&[0x81, 0xa5, b'g', b'r', b'o', b'u', b'p', 0x05]).is_ok());
        // ["py-x", 1]: positional.
        assert!(
            check(&[0x92, 0xa4, b'p', b'y', b'-', b'x', 0x01])
                .unwrap_err()
                .contains("array")
        );
        // {1: 5}: integer key.
        assert!(check(&[0x81, 0x01, 0x05]).unwrap_err().contains("field names"));
        // Trailing bytes.
        assert!(check(&[0x80, 0x00]).unwrap_err().contains("after"));
        // A non-UTF-8 key.
        assert!(check(&[0x81, 0xa1, 0xff, 0x00]).unwrap_err().contains("UTF-8"));
        // Truncated.
        assert!(check(&[0x81, 0xa5, b'g']).is_err());
        assert!(check(&[]).is_err());
    }

    #[test]
    fn tensor_data_must_be_bin() {
        let tensor = |data: &[u8]| {
            let mut v = vec![0x83, 0xa5];
            v.extend(b"dtype");
            v.extend([0xa7]);
            v.extend(b"float32");
            v.extend([0xa5]);
            v.extend(b"shape");
            v.extend([0x91, 0x01, 0xa4]);
            v.extend(b"data");
            v.extend(data);
            // Wrapped as {"t": tensor}.
            let mut m = vec![0x81, 0xa1, b't'];
            m.extend(v);
            m
        };
        assert!(check(&tensor(&[0xc4, 0x04, 0, 0, 0, 0])).is_ok());
        assert!(check(&tensor(&[0x94, 0, 0, 0, 0])).unwrap_err().contains("bin"));
        assert!(
            check(&tensor(&[0xa4, b'a', b'b', b'c', b'd']))
                .unwrap_err()
                .contains("bin")
        );
    }
}
