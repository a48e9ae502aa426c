//! A minimal protocol-buffers wire reader for the OSM PBF messages (the encoding of
//! <https://protobuf.dev/programming-guides/encoding/>): varints, zigzag, length-delimited
//! fields and packed repeated varints, over a borrowed byte slice, with no allocation.
//!
//! Every read is bounds-checked and returns an error rather than panicking: a varint longer
//! than 10 bytes or with bits beyond 64 (overflow: a tenth byte above 1), a length that runs past the end of the
//! message, a group or an unknown wire type. Loops advance by at least one byte per step, so
//! they end within the length of the input.

/// An error of the wire format (a fixed message; the caller adds the context).
pub type WireError = &'static str;

/// A field's value by wire type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Value<'a> {
    /// Wire type 0.
    Varint(u64),
    /// Wire type 1 (8 bytes, little-endian).
    Fixed64(u64),
    /// Wire type 2: the bytes of a string, sub-message or packed array.
    Bytes(&'a [u8]),
    /// Wire type 5 (4 bytes, little-endian).
    Fixed32(u32),
}

impl<'a> Value<'a> {
    /// The bytes of a length-delimited field, or an error naming `what`.
    pub fn bytes(self, what: WireError) -> Result<&'a [u8], WireError> {
        match self {
            Value::Bytes(b) => Ok(b),
            _ => Err(what),
        }
    }

    /// The value of a varint field, or an error naming `what`.
    pub fn varint(self, what: WireError) -> Result<u64, WireError> {
        match self {
            Value::Varint(v) => Ok(v),
            _ => Err(what),
        }
    }
}

/// Zigzag decoding of `sint32`/`sint64`: `(n >> 1) ^ −(n & 1)`.
#[inline]
pub fn zigzag(n: u64) -> i64 {
    ((n >> 1) as i64) ^ -((n & 1) as i64)
}

/// Decodes the varint at `buf[*pos..]` and advances `*pos` past it.
#[inline(always)]
pub fn varint(buf: &[u8], pos: &mut usize) -> Result<u64, WireError> {
    // Fast paths: one- and two-byte varints are the most frequent (string indices, coordinate
    // and id deltas).
    if let Some(&b) = buf.get(*pos) {
        if b < 0x80 {
            *pos += 1;
            return Ok(u64::from(b));
        }
        if let Some(&c) = buf.get(*pos + 1) {
            if c < 0x80 {
                *pos += 2;
                return Ok(u64::from(b & 0x7f) | u64::from(c) << 7);
            }
        }
    }
    varint_slow(buf, pos)
}

#[inline(never)]
fn varint_slow(buf: &[u8], pos: &mut usize) -> Result<u64, WireError> {
    let rest = buf.get(*pos..).ok_or("a varint starts past the end")?;
    let mut value = 0u64;
    for (i, &byte) in rest.iter().take(10).enumerate() {
        if i == 9 && byte > 1 {
            return Err("a varint overflows 64 bits");
        }
        value |= u64::from(byte & 0x7f) << (7 * i);
        if byte < 0x80 {
            *pos += i + 1;
            return Ok(value);
        }
    }
    // The tenth byte either ends the varint or overflows, so only a short input gets here.
    Err("the message ends inside a varint")
}

/// Iterates over the fields of one message: `(field number, value)`.
#[derive(Debug, Clone)]
pub struct Fields<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Fields<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    /// The next field, `Ok(None)` at the end of the message.
    pub fn next_field(&mut self) -> Result<Option<(u32, Value<'a>)>, WireError> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        let key = varint(self.buf, &mut self.pos)?;
        let field = key >> 3;
        if field == 0 || field > u64::from(u32::MAX >> 3) {
            return Err("a field number is 0 or too large");
        }
        let value = match key & 7 {
            0 => Value::Varint(varint(self.buf, &mut self.pos)?),
            1 => Value::Fixed64(u64::from_le_bytes(
                self.take(8)?
                    .try_into()
                    .map_err(|_| "the message ends inside a fixed64 field")?,
            )),
            2 => {
                let len = varint(self.buf, &mut self.pos)?;
                let len = usize::try_from(len).map_err(|_| "a length is too large")?;
                Value::Bytes(self.take(len)?)
            }
            5 => Value::Fixed32(u32::from_le_bytes(
                self.take(4)?
                    .try_into()
                    .map_err(|_| "the message ends inside a fixed32 field")?,
            )),
            3 | 4 => return Err("groups (wire types 3 and 4) are not used by OSM PBF"),
            _ => return Err("an unknown wire type (6 or 7)"),
        };
        Ok(Some((field as u32, value)))
    }

    fn take(&mut self, len: usize) -> Result<&'a [u8], WireError> {
        let end = self
            .pos
            .checked_add(len)
            .filter(|&e| e <= self.buf.len())
            .ok_or("a field runs past the end of its message")?;
        let bytes = &self.buf[self.pos..end];
        self.pos = end;
        Ok(bytes)
    }
}

/// The varints of a packed repeated field, in order.
#[derive(Debug, Clone)]
pub struct Packed<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Packed<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    /// Whether every value has been read.
    pub fn is_empty(&self) -> bool {
        self.pos >= self.buf.len()
    }

    /// The number of values (one per byte below 0x80; the array's length bounds it).
    pub fn count(&self) -> usize {
        self.buf[self.pos.min(self.buf.len())..]
            .iter()
            .filter(|&&b| b < 0x80)
            .count()
    }

    /// The next value, `Ok(None)` at the end.
    #[inline]
    pub fn next_value(&mut self) -> Result<Option<u64>, WireError> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        varint(self.buf, &mut self.pos).map(Some)
    }
}

/// Appends the running sums of the zigzag deltas of a packed `sint64` array to `out`
/// (`x₀ = d₀`, `xᵢ = xᵢ₋₁ + dᵢ`, wrapping on overflow): the DenseNodes ids and coordinates and
/// the way refs. `map` turns each sum into the stored value.
pub fn delta_decode<T>(
    packed: &[u8],
    out: &mut Vec<T>,
    mut map: impl FnMut(i64) -> T,
) -> Result<(), WireError> {
    let mut values = Packed::new(packed);
    out.reserve(values.count());
    let mut sum = 0i64;
    while let Some(v) = values.next_value()? {
        sum = sum.wrapping_add(zigzag(v));
        out.push(map(sum));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encode(mut v: u64) -> Vec<u8> {
        let mut out = Vec::new();
        while v >= 0x80 {
            out.push(v as u8 | 0x80);
            v >>= 7;
        }
        out.push(v as u8);
        out
    }

    #[test]
    fn varints_round_trip_and_reject_overflow() {
        for v in [
            0,
            1,
            127,
            128,
            300,
            u64::from(u32::MAX),
            u64::MAX - 1,
            u64::MAX,
        ] {
            let b = encode(v);
            let mut pos = 0;
            assert_eq!(varint(&b, &mut pos), Ok(v));
            assert_eq!(pos, b.len());
        }
        // 300 is [0xAC, 0x02] (the protobuf documentation's example).
        assert_eq!(varint(&[0xAC, 0x02], &mut 0), Ok(300));
        // Eleven continuation bytes, a tenth byte above 1, a truncated varint.
        assert!(varint(&[0xFF; 11], &mut 0).is_err());
        let mut over = vec![0xFF; 9];
        over.push(0x02);
        assert_eq!(varint(&over, &mut 0), Err("a varint overflows 64 bits"));
        assert_eq!(
            varint(&[0x80, 0x80], &mut 0),
            Err("the message ends inside a varint")
        );
        assert!(varint(&[], &mut 0).is_err());
    }

    #[test]
    fn zigzag_matches_the_specification() {
        // The protobuf documentation's table: 0 → 0, 1 → −1, 2 → 1, 3 → −2, 2³²−1 → −2³¹.
        assert_eq!(zigzag(0), 0);
        assert_eq!(zigzag(1), -1);
        assert_eq!(zigzag(2), 1);
        assert_eq!(zigzag(3), -2);
        assert_eq!(zigzag(4_294_967_295), -2_147_483_648);
        assert_eq!(zigzag(u64::MAX), i64::MIN);
    }

    #[test]
    fn fields_are_bounds_checked() {
        // Field 1 varint 150, field 2 bytes "ab", field 3 fixed32.
        let msg = [0x08, 0x96, 0x01, 0x12, 0x02, b'a', b'b', 0x1D, 1, 0, 0, 0];
        let mut f = Fields::new(&msg);
        assert_eq!(f.next_field(), Ok(Some((1, Value::Varint(150)))));
        assert_eq!(f.next_field(), Ok(Some((2, Value::Bytes(b"ab")))));
        assert_eq!(f.next_field(), Ok(Some((3, Value::Fixed32(1)))));
        assert_eq!(f.next_field(), Ok(None));
        // A length past the end, a huge length, a group, field number 0.
        for bad in [
            &[0x12, 0x05, b'a'][..],
            &[0x12, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x7F][..],
            &[0x0B][..],
            &[0x00, 0x01][..],
        ] {
            assert!(Fields::new(bad).next_field().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn delta_decoding_sums_zigzag_deltas() {
        // Deltas 10, −3, +5 zigzag to 20, 5, 10.
        let mut out = Vec::new();
        delta_decode(&[20, 5, 10], &mut out, |x| x).unwrap();
        assert_eq!(out, vec![10, 7, 12]);
        assert!(delta_decode(&[20, 0x80], &mut out, |x| x).is_err());
    }
}
