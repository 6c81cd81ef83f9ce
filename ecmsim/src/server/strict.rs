//! The one encoding requests may use (PROTOCOL.md §2), checked before decoding: rmp-serde alone
//! would also read a struct from an array by position, integer keys, tensor data as a list or a
//! string, and ignore trailing bytes; every client is held to maps keyed by UTF-8 names instead.
//! It walks nested values with an explicit depth bound, so that no payload under the request
//! limit can exhaust a worker's stack: nesting past [`MAX_NESTING`] is refused before recursing.

use protocol::MAX_NESTING;

/// Why a payload is not in the protocol's encoding.
pub type StrictError = String;

/// Checks that `payload` is exactly one MessagePack map whose keys (at every depth) are UTF-8
/// strings, in which every tensor (a map with `dtype`, `shape` and `data`) has `data` as bin, and
/// whose maps and arrays nest at most [`MAX_NESTING`] deep (the request's own map is level 1).
pub fn check(payload: &[u8]) -> Result<(), StrictError> {
    let mut r = Reader {
        buf: payload,
        at: 0,
        depth: 0,
    };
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
    /// Maps and arrays open around the value being read.
    depth: usize,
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

    /// Enters one more level of maps and arrays, refusing it past the bound.
    fn nested(
        &mut self,
        inner: impl FnOnce(&mut Self) -> Result<(), StrictError>,
    ) -> Result<(), StrictError> {
        if self.depth >= MAX_NESTING {
            return Err(format!(
                "nesting deeper than {MAX_NESTING} levels of maps and arrays"
            ));
        }
        self.depth += 1;
        let r = inner(self);
        self.depth -= 1;
        r
    }

    fn array(&mut self, n: usize) -> Result<(), StrictError> {
        self.nested(|r| (0..n).try_for_each(|_| r.value()))
    }

    fn map(&mut self, n: usize) -> Result<(), StrictError> {
        self.nested(|r| r.map_entries(n))
    }

    fn map_entries(&mut self, n: usize) -> Result<(), StrictError> {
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
    use proptest::prelude::*;
    use protocol::MAX_NESTING;

    use super::check;

    /// `levels` of maps (`{"k": …}`), arrays (`[…]`) or both in turn around a 0, as a field's
    /// value inside `{"group": 1, "f": …}`: built without recursion, so any depth can be tried.
    fn nested_request(levels: usize, kind: &str) -> Vec<u8> {
        let mut v = vec![0x82, 0xa5, b'g', b'r', b'o', b'u', b'p', 0x01, 0xa1, b'f'];
        for level in 0..levels {
            let map = kind == "maps" || (kind == "mixed" && level % 2 == 0);
            v.extend_from_slice(if map { &[0x81, 0xa1, b'k'][..] } else { &[0x91][..] });
        }
        v.push(0x00);
        v
    }

    #[test]
    fn nesting_is_refused_past_the_bound_at_any_depth() {
        for kind in ["maps", "arrays", "mixed"] {
            // The request's own map is level 1: its field may nest MAX_NESTING − 1 more.
            assert!(check(&nested_request(MAX_NESTING - 1, kind)).is_ok(), "{kind}");
            for levels in [MAX_NESTING, 1_000, 10_000, 100_000, 1_000_000] {
                let e = check(&nested_request(levels, kind)).unwrap_err();
                assert!(e.contains("nesting deeper than 64"), "{kind} {levels}: {e}");
                // The decoders that run after the check hold the same bound, without recursing.
                let d = protocol::decode::<protocol::Close>(&nested_request(levels, kind)).unwrap_err();
                assert!(
                    matches!(d, protocol::ProtocolError::TooDeep),
                    "{kind} {levels}: {d}"
                );
            }
        }
    }

    /// Every request and reply type the server and the Rust client decode, on the same bytes.
    fn decode_all(bytes: &[u8]) {
        let _ = protocol::decode::<protocol::CreateGroup>(bytes);
        let _ = protocol::decode::<protocol::Reset>(bytes);
        let _ = protocol::decode::<protocol::Step>(bytes);
        let _ = protocol::decode::<protocol::DemosRequest>(bytes);
        let _ = protocol::decode::<protocol::Envelope>(bytes);
        let _ = protocol::decode::<protocol::StepReply>(bytes);
        let _ = protocol::decode::<protocol::DemosReply>(bytes);
        let _ = protocol::decode::<protocol::Info>(bytes);
        let _ = protocol::decode::<protocol::ErrorReply>(bytes);
    }

    /// MessagePack values with string keys, up to `depth` levels of maps and arrays.
    fn value(depth: u32) -> impl Strategy<Value = rmpv::Value> {
        let leaf = prop_oneof![
            any::<u64>().prop_map(rmpv::Value::from),
            any::<i64>().prop_map(rmpv::Value::from),
            any::<f64>().prop_map(rmpv::Value::from),
            "[a-z]{0,6}".prop_map(rmpv::Value::from),
            proptest::collection::vec(any::<u8>(), 0..8).prop_map(rmpv::Value::from),
            Just(rmpv::Value::Nil),
        ];
        leaf.prop_recursive(depth, 256, 4, |inner| {
            prop_oneof![
                proptest::collection::vec(inner.clone(), 0..4).prop_map(rmpv::Value::Array),
                proptest::collection::vec(("[a-z]{1,4}", inner), 0..4)
                    .prop_map(|kv| rmpv::Value::Map(kv.into_iter().map(|(k, v)| (k.into(), v)).collect())),
            ]
        })
    }

    fn nesting(v: &rmpv::Value) -> usize {
        match v {
            rmpv::Value::Array(a) => 1 + a.iter().map(nesting).max().unwrap_or(0),
            rmpv::Value::Map(m) => {
                1 + m
                    .iter()
                    .map(|(k, v)| nesting(k).max(nesting(v)))
                    .max()
                    .unwrap_or(0)
            }
            _ => 0,
        }
    }

    proptest! {
        // Bounded: a few thousand cases in a couple of seconds, in every test run.
        #![proptest_config(ProptestConfig { cases: 2_000, failure_persistence: None, ..ProptestConfig::default() })]

        /// The fuzz target: arbitrary bytes never panic the check or any decoder.
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
            let _ = check(&bytes);
            decode_all(&bytes);
        }

        /// Structured messages, also past the bound: the check passes exactly those within it,
        /// and what it passes decodes (or is refused) without a panic.
        #[test]
        fn the_check_passes_exactly_the_messages_within_the_bound(
            fields in proptest::collection::vec(("[a-z]{1,4}", value(16)), 1..4),
            wraps in 0usize..100,
        ) {
            // Random trees are shallow: the wraps take the first field to either side of the bound.
            let mut fields: Vec<(rmpv::Value, rmpv::Value)> = fields.into_iter().map(|(k, v)| (k.into(), v)).collect();
            for w in 0..wraps {
                let inner = std::mem::replace(&mut fields[0].1, rmpv::Value::Nil);
                fields[0].1 = if w % 3 == 0 { rmpv::Value::Map(vec![("w".into(), inner)]) } else { rmpv::Value::Array(vec![inner]) };
            }
            let top = rmpv::Value::Map(fields);
            let mut bytes = Vec::new();
            rmpv::encode::write_value(&mut bytes, &top).unwrap();
            prop_assert_eq!(check(&bytes).is_ok(), nesting(&top) <= MAX_NESTING, "nesting {}", nesting(&top));
            decode_all(&bytes);
        }

        /// Valid requests with bytes flipped, inserted or cut off.
        #[test]
        fn mutated_requests_never_panic(
            which in 0usize..3,
            edits in proptest::collection::vec((any::<u16>(), any::<u8>(), 0u8..3), 1..6),
        ) {
            let mut m = [
                protocol::encode(&protocol::CreateGroup { client_id: "c".into(), num_envs: 2, ..Default::default() }),
                protocol::encode(&protocol::Step {
                    group: 3,
                    actions: protocol::Tensor::from_f32(&[1, 6], &[0.5; 6]),
                }),
                protocol::encode(&protocol::DemosRequest { split: Some("test".into()), count: 1, ..Default::default() }),
            ][which].clone();
            for (at, byte, op) in edits {
                let i = usize::from(at) % (m.len() + 1);
                match op {
                    0 if i < m.len() => m[i] = byte,
                    1 => m.truncate(i),
                    _ => m.insert(i, byte),
                }
            }
            let _ = check(&m);
            decode_all(&m);
        }
    }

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
