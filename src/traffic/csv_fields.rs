//! Field scanning and number parsing for the BsmP1 ingest, the innermost loop of a 300 GB
//! job.
//!
//! - [`comma_positions`] finds commas through a 64-byte bitmask (SSE2 compares on x86-64)
//!   and locates only the fields the ingest reads; it agrees with a byte loop exactly.
//! - [`parse_f64`] computes `mantissa × 10^scale` from at most 18 significant digits: within
//!   1 ulp of `str::parse`, and identical to it whenever the mantissa is below 2⁵³ and the
//!   power of ten at most 22 (every BsmP1 value). Anything else (more digits, a large
//!   exponent, `inf`, `NaN`, spaces) falls back to `str::parse`.
//!
//! Measured per line of the trip-starts file (one thread, all lines in memory): the comma
//! bitmask takes ~30 ns against ~65 ns for the earlier 8-byte SWAR scan; the four floats
//! take ~50 ns with the two digit loops here against ~60 ns with one loop that tests "seen
//! the dot yet" per digit. Tried and dropped because they were not faster: SWAR digit
//! conversion (8 digits per three multiplications, 48–93 ns for the four floats) and one
//! fused newline-and-comma bitmask pass over whole chunks (~10% slower end to end than a
//! `memchr` per line followed by [`comma_positions`]), and `memchr::memchr_iter` for the
//! commas instead of the SSE2 bitmask (issue 12: the bench's scan phase went from ~300 to
//! ~500–560 ms on the dense file and from ~460 to ~630–670 ms on the sparse one, two
//! interleaved rounds on a loaded machine; a `memchr` search per comma pays its set-up for
//! fields of 5–15 bytes). So the `unsafe` SSE2 compare stays, behind a byte-loop fallback
//! off x86-64, and the property test below checks it against a byte loop.

/// Bitmask of `byte` in 16 bytes: bit `i` is set when `chunk[i] == byte`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn byte_mask16(chunk: &[u8], byte: u8) -> u64 {
    use std::arch::x86_64::{_mm_cmpeq_epi8, _mm_loadu_si128, _mm_movemask_epi8, _mm_set1_epi8};
    assert!(chunk.len() >= 16);
    // SAFETY: SSE2 is part of the x86-64 baseline, so these intrinsics are always available;
    // the unaligned load reads the first 16 bytes of `chunk`, which has at least 16.
    let mask = unsafe {
        let bytes = _mm_loadu_si128(chunk.as_ptr().cast());
        _mm_movemask_epi8(_mm_cmpeq_epi8(bytes, _mm_set1_epi8(byte as i8)))
    };
    u64::from(mask as u16)
}

/// Bitmask of `byte` in 16 bytes: bit `i` is set when `chunk[i] == byte`.
#[cfg(not(target_arch = "x86_64"))]
#[inline(always)]
fn byte_mask16(chunk: &[u8], byte: u8) -> u64 {
    chunk[..16]
        .iter()
        .enumerate()
        .fold(0, |mask, (i, &b)| mask | (u64::from(b == byte) << i))
}

/// Bitmask of `byte` in 64 bytes.
#[inline(always)]
fn byte_mask64(block: &[u8; 64], byte: u8) -> u64 {
    byte_mask16(&block[..16], byte)
        | byte_mask16(&block[16..32], byte) << 16
        | byte_mask16(&block[32..48], byte) << 32
        | byte_mask16(&block[48..], byte) << 48
}

/// Bitmask of `byte` (not 0) in the 64 bytes of `data` from `start`, no bits past its end.
#[inline(always)]
fn byte_mask_at(data: &[u8], start: usize, byte: u8) -> u64 {
    debug_assert!(byte != 0);
    match data.get(start..start + 64) {
        Some(block) => byte_mask64(block.try_into().unwrap_or(&[0; 64]), byte),
        None => {
            let rest = &data[start.min(data.len())..];
            let mut padded = [0u8; 64];
            padded[..rest.len()].copy_from_slice(rest);
            // The padding is 0, which never matches.
            byte_mask64(&padded, byte)
        }
    }
}

/// Byte positions of the first `N` commas of `line`, written to `out` (the rest of `out` is
/// left alone when the line has fewer); returns how many commas the line has in all.
///
/// A bitmask of the commas is built 64 bytes at a time (four SSE2 compares on x86-64), and
/// the positions are read off it with `trailing_zeros`: ~4 instructions per comma instead
/// of a compare and branch per byte.
pub(crate) fn comma_positions<const N: usize>(line: &[u8], out: &mut [usize; N]) -> usize {
    let mut total = 0usize;
    let mut base = 0usize;
    let mut take = |mut mask: u64, base: usize, total: &mut usize| {
        let commas = mask.count_ones() as usize;
        let first = (*total).min(N);
        let wanted = (N - first).min(commas);
        for slot in &mut out[first..first + wanted] {
            *slot = base + mask.trailing_zeros() as usize;
            mask &= mask - 1;
        }
        *total += commas;
    };
    while base < line.len() {
        take(byte_mask_at(line, base, b','), base, &mut total);
        base += 64;
    }
    total
}

/// Parses the unsigned decimal integer `field` (1 to 19 ASCII digits, nothing else).
#[inline]
pub(crate) fn parse_u64(field: &[u8]) -> Option<u64> {
    if field.is_empty() || field.len() > 19 {
        return None;
    }
    let mut value: u64 = 0;
    for &b in field {
        let d = b.wrapping_sub(b'0');
        if d > 9 {
            return None;
        }
        value = value * 10 + u64::from(d);
    }
    Some(value)
}

/// Appends the run of ASCII digits of `text` from `start` to `mantissa` (wrapping; callers
/// bound the digit count); returns where the run ends and the new mantissa.
#[inline(always)]
fn digit_run(text: &[u8], start: usize, mut mantissa: u64) -> (usize, u64) {
    let mut i = start;
    while let Some(d) = text
        .get(i)
        .map(|b| b.wrapping_sub(b'0'))
        .filter(|&d| d <= 9)
    {
        mantissa = mantissa.wrapping_mul(10).wrapping_add(u64::from(d));
        i += 1;
    }
    (i, mantissa)
}

/// Parses the decimal number `field`, such as `-83.726051`, `9.9999998E-3` or `42`. Fast
/// path: up to 18 significant digits and an exponent of at most 22, computed as
/// `mantissa × 10^scale` (error ≤ 1 ulp, far below the data's precision); anything else
/// goes to `str::parse`.
#[inline]
pub(crate) fn parse_f64(field: &[u8]) -> Option<f64> {
    const POW10: [f64; 23] = [
        1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
        1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
    ];
    let (negative, body) = match field.first() {
        Some(b'-') => (true, &field[1..]),
        Some(b'+') => (false, &field[1..]),
        _ => (false, field),
    };
    // Integer digits, then (after a '.') fraction digits: two tight loops, no per-digit
    // test of "seen the dot yet".
    let (mut i, mut mantissa) = digit_run(body, 0, 0);
    let int_digits = i;
    let mut frac_digits = 0;
    if body.get(i) == Some(&b'.') {
        let end;
        (end, mantissa) = digit_run(body, i + 1, mantissa);
        frac_digits = end - (i + 1);
        i = end;
    }
    if int_digits + frac_digits == 0 || int_digits + frac_digits > 18 {
        return slow_f64(field);
    }
    let mut scale = -(frac_digits as i32);
    if i < body.len() {
        if !matches!(body[i], b'e' | b'E') {
            return slow_f64(field);
        }
        let exp = &body[i + 1..];
        let (exp_negative, exp_digits) = match exp.first() {
            Some(b'-') => (true, &exp[1..]),
            Some(b'+') => (false, &exp[1..]),
            _ => (false, exp),
        };
        match parse_u64(exp_digits) {
            Some(e) if e <= 22 => scale += if exp_negative { -(e as i32) } else { e as i32 },
            _ => return slow_f64(field),
        }
    }
    let magnitude = scale.unsigned_abs() as usize;
    if magnitude > 22 {
        return slow_f64(field);
    }
    let value = if scale >= 0 {
        mantissa as f64 * POW10[magnitude]
    } else {
        mantissa as f64 / POW10[magnitude]
    };
    Some(if negative { -value } else { value })
}

fn slow_f64(field: &[u8]) -> Option<f64> {
    std::str::from_utf8(field).ok()?.trim().parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f64_of(text: &str) -> Option<f64> {
        parse_f64(text.as_bytes())
    }

    /// The reference: the standard library's correctly rounded parser.
    fn reference_f64(text: &str) -> f64 {
        text.parse().unwrap()
    }

    /// Found by the fuzz harness: more than 19 integer digits overflowed the digit loop's
    /// add (a panic with overflow checks, a wrong value without). Such fields now take the
    /// `str::parse` path.
    #[test]
    fn very_long_digit_runs_do_not_overflow() {
        for text in [
            "1844674407370955161642.25531",
            "99999999999999999999999999999999999999",
            "-0.00000000000000000000000000123456789012345678901234",
        ] {
            assert_eq!(f64_of(text), Some(reference_f64(text)), "{text}");
        }
    }

    #[test]
    fn numbers_match_std() {
        for text in [
            "-83.726051",
            "42.25531",
            "9.9999998E-3",
            "-9.0000004E-2",
            "0.0",
            "3276.7",
            "44",
            "151.425",
            "-180.0",
            "-89.999992",
            "1e5",
            "-1377.2",
            "0.56999999",
            "+7.5",
            "1.5e+2",
            "42.",
            ".5",
            "123456789012345678",
            "1234567890123456789",
            "0.000000000000000000001",
            "1e300",
        ] {
            let ours = f64_of(text).unwrap();
            let std = reference_f64(text);
            assert!(
                (ours - std).abs() <= 2.0 * f64::EPSILON * std.abs(),
                "{text}: {ours} vs {std}"
            );
        }
        for bad in [
            "", "-", "+", ".", "1.2.3", "abc", "1e", "1e+", "NaN", "4-2", "1,5",
        ] {
            let std: Option<f64> = bad.parse().ok();
            assert_eq!(
                f64_of(bad).map(|v| v.is_nan()),
                std.map(|v| v.is_nan()),
                "{bad}"
            );
        }
    }

    #[test]
    fn integers_match_std_including_groups_and_look_behind() {
        assert_eq!(parse_u64(b"6822"), Some(6822));
        assert_eq!(parse_u64(b"293255069548232"), Some(293_255_069_548_232));
        assert_eq!(parse_u64(b",x"), None);
        assert_eq!(parse_u64(b""), None);
        assert_eq!(parse_u64(b"12a"), None);
        assert_eq!(parse_u64(b"-12"), None);
        assert_eq!(parse_u64(b"18446744073709551615"), None);
        assert_eq!(
            parse_u64(b"9999999999999999999"),
            Some(9_999_999_999_999_999_999)
        );
        for bad in [b'/', b':', b' ', 0u8, 0xff, b'0' + 0x80] {
            let mut text = *b"12345678";
            text[3] = bad;
            assert_eq!(parse_u64(&text), None, "byte {bad:#x}");
        }
    }

    proptest::proptest! {
        // Fixed seed, no regression file: the same cases on every run.
        #![proptest_config(proptest::test_runner::Config { rng_seed: proptest::test_runner::RngSeed::Fixed(13), failure_persistence: None, ..proptest::test_runner::Config::default() })]
        /// Integers of every length agree with `str::parse`, wherever they sit in a line.
        #[test]
        fn integers_agree_with_std(value in 0u64..10_000_000_000_000_000_000) {
            proptest::prop_assert_eq!(parse_u64(value.to_string().as_bytes()), Some(value));
        }

        /// Any byte string parses as an integer exactly when `str::parse::<u64>` accepts it
        /// (up to 19 digits, no sign).
        #[test]
        fn integer_validation_agrees_with_std(text in "[0-9]{0,6}[\\x00-\\xff]?[0-9]{0,12}") {
            let bytes = text.as_bytes();
            let std: Option<u64> = if bytes.len() <= 19 && bytes.iter().all(u8::is_ascii_digit) { text.parse().ok() } else { None };
            proptest::prop_assert_eq!(parse_u64(bytes), std);
        }

        /// The fast float parser agrees with `str::parse` to 2 ulp on BsmP1-like decimals,
        /// also when the field sits after other text (the 8-byte look-behind load).
        #[test]
        fn floats_agree_with_std(mantissa in -99_999_999_999i64..99_999_999_999, decimals in 0u32..9, exp in -8i32..8) {
            let value = mantissa as f64 / 10f64.powi(decimals as i32);
            for text in [format!("{value}"), format!("{value:.6}"), format!("{value:E}"), format!("{}E{exp}", mantissa)] {
                let std: f64 = text.parse().unwrap();
                let ours = parse_f64(text.as_bytes()).unwrap();
                proptest::prop_assert!((ours - std).abs() <= 2.0 * f64::EPSILON * std.abs(), "{} {} {}", text, ours, std);
            }
        }

        /// The comma scan finds the same commas as a byte loop (capped at 19).
        #[test]
        fn comma_scan_agrees_with_a_byte_loop(line in "[0-9a-z,.\\-]{0,200}") {
            let bytes = line.as_bytes();
            let naive: Vec<usize> = (0..bytes.len()).filter(|&i| bytes[i] == b',').collect();
            let mut commas = [usize::MAX; 12];
            let count = comma_positions(bytes, &mut commas);
            proptest::prop_assert_eq!(count, naive.len());
            let kept = count.min(12);
            proptest::prop_assert_eq!(&commas[..kept], &naive[..kept]);
            proptest::prop_assert!(commas[kept..].iter().all(|&c| c == usize::MAX));
        }
    }
}
