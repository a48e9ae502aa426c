//! One BsmP1 line: the fields the ingest reads, or why the line is not a row.
//!
//! The hot path (19 fields, first byte a digit) locates the 12 leading commas with
//! [`comma_positions`] and parses the 7 fields the ingest reads. Anything else goes to
//! [`classify_odd_line`], which tells a header, a row cut short and garbage apart.

use super::super::csv_fields::{comma_positions, parse_f64, parse_u64};

/// Columns of a BsmP1 row, in order (the header, when there is one, names them so; the
/// match is ASCII case-insensitive: some exports write `GenTime`).
pub const COLUMNS: [&str; FIELDS] = [
    "RxDevice",
    "FileId",
    "TxDevice",
    "Gentime",
    "TxRandom",
    "MsgCount",
    "DSecond",
    "Latitude",
    "Longitude",
    "Elevation",
    "Speed",
    "Heading",
    "Ax",
    "Ay",
    "Az",
    "Yawrate",
    "PathCount",
    "RadiusOfCurve",
    "Confidence",
];

const FIELDS: usize = 19;
/// Fields up to and including Heading (index 11), the last one the ingest reads.
const USED_FIELDS: usize = 12;

/// The fields of a BsmP1 row that the ingest reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    RxDevice,
    FileId,
    Gentime,
    Latitude,
    Longitude,
    Speed,
    Heading,
}

impl Field {
    /// Column index of the field.
    fn index(self) -> usize {
        match self {
            Field::RxDevice => 0,
            Field::FileId => 1,
            Field::Gentime => 3,
            Field::Latitude => 7,
            Field::Longitude => 8,
            Field::Speed => 10,
            Field::Heading => 11,
        }
    }

    const ALL: [Field; 7] = [
        Field::RxDevice,
        Field::FileId,
        Field::Gentime,
        Field::Latitude,
        Field::Longitude,
        Field::Speed,
        Field::Heading,
    ];
}

/// A parsed row (syntax only; [`super::aggregate`] validates the values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub rx_device: u32,
    pub file_id: u64,
    pub gentime_us: u64,
    pub lat: f64,
    pub lon: f64,
    pub speed: f64,
    pub heading: f64,
}

/// A line that holds no row but is expected in a BsmP1 file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotARow {
    /// The column header (anywhere: concatenated exports repeat it).
    Header,
    /// Empty or only whitespace.
    Blank,
}

/// Why a line is not a row. [`RowError::Truncated`] is counted as `truncated`, every other
/// variant as `malformed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowError {
    /// A row cut short: fewer than 19 fields (or the last one empty), all made of number
    /// characters, and every complete field that the ingest reads is a valid number.
    Truncated { fields: usize },
    /// More than 19 fields.
    TooManyFields { fields: usize },
    /// A field that the ingest reads is empty or not a number of its kind (an unsigned
    /// integer for the ids and Gentime, RxDevice below 2³²; a decimal for the others).
    BadField(Field),
    /// Text that is neither a row, the header nor a cut row: random bytes, another CSV.
    Garbage,
    /// Longer than 1 MiB without a newline.
    TooLong,
}

impl RowError {
    /// Whether the line is counted as `truncated` (rather than `malformed`).
    pub fn is_truncation(&self) -> bool {
        matches!(self, RowError::Truncated { .. })
    }
}

/// Parses one line (without its `\n`; a trailing `\r` is ignored). `#[inline]`: called
/// per line from another module, which may sit in another codegen unit.
#[inline]
pub fn parse_row(line: &[u8]) -> Result<Result<Row, NotARow>, RowError> {
    let line = match line.last() {
        Some(b'\r') => &line[..line.len() - 1],
        _ => line,
    };
    // Only the 7 columns used (the last is Heading, field 11) are located; the other
    // commas are only counted.
    let mut commas = [0usize; USED_FIELDS];
    let count = comma_positions(line, &mut commas);
    let starts_with_digit = line.first().is_some_and(u8::is_ascii_digit);
    if count != FIELDS - 1 || !starts_with_digit || line.last() == Some(&b',') {
        return classify_odd_line(line, count + 1);
    }
    // Field `i` is `line[start(i)..end(i)]`.
    let start = |i: usize| if i == 0 { 0 } else { commas[i - 1] + 1 };
    let field = |f: Field| &line[start(f.index())..commas[f.index()]];
    let int = |f: Field| parse_u64(field(f)).ok_or(RowError::BadField(f));
    let real = |f: Field| parse_f64(field(f)).ok_or(RowError::BadField(f));
    Ok(Ok(Row {
        rx_device: u32::try_from(int(Field::RxDevice)?)
            .map_err(|_| RowError::BadField(Field::RxDevice))?,
        file_id: int(Field::FileId)?,
        gentime_us: int(Field::Gentime)?,
        lat: real(Field::Latitude)?,
        lon: real(Field::Longitude)?,
        speed: real(Field::Speed)?,
        heading: real(Field::Heading)?,
    }))
}

/// The slow path: a line that is not 19 fields starting with a digit.
#[cold]
fn classify_odd_line(line: &[u8], fields: usize) -> Result<Result<Row, NotARow>, RowError> {
    if line.iter().all(u8::is_ascii_whitespace) {
        return Ok(Err(NotARow::Blank));
    }
    if is_header(line) {
        return Ok(Err(NotARow::Header));
    }
    if fields > FIELDS {
        return Err(RowError::TooManyFields { fields });
    }
    let number_chars = |b: &u8| b.is_ascii_digit() || matches!(b, b'.' | b'-' | b'+' | b'e' | b'E');
    let parts: Vec<&[u8]> = line.split(|&b| b == b',').collect();
    if !parts.iter().all(|p| p.iter().all(number_chars)) {
        return Err(RowError::Garbage);
    }
    // A cut row: every complete field the ingest reads must parse (the last field present
    // may be cut anywhere).
    let complete = parts.len() - 1;
    for f in Field::ALL {
        let i = f.index();
        if i >= complete {
            continue;
        }
        let ok = match f {
            Field::RxDevice => parse_u64(parts[i]).is_some_and(|v| v <= u64::from(u32::MAX)),
            Field::FileId | Field::Gentime => parse_u64(parts[i]).is_some(),
            _ => parse_f64(parts[i]).is_some(),
        };
        if !ok {
            return Err(RowError::BadField(f));
        }
    }
    if fields == FIELDS && !line.ends_with(b",") {
        // 19 fields of number characters that parse, so the first byte is a sign or a dot.
        return Err(RowError::BadField(Field::RxDevice));
    }
    Err(RowError::Truncated { fields })
}

/// Whether `line` is the BsmP1 column header: the 19 names in order, ASCII
/// case-insensitive, each optionally in double quotes or padded with spaces, after an
/// optional UTF-8 byte-order mark.
pub fn is_header(line: &[u8]) -> bool {
    let line = line.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(line);
    let mut names = line.split(|&b| b == b',');
    COLUMNS.iter().all(|column| {
        names.next().is_some_and(|name| {
            let name = name.trim_ascii();
            let name = name
                .strip_prefix(b"\"")
                .and_then(|n| n.strip_suffix(b"\""))
                .unwrap_or(name);
            name.eq_ignore_ascii_case(column.as_bytes())
        })
    }) && names.next().is_none()
}

#[cfg(test)]
mod tests {
    use super::*;

    const LINE: &[u8] = b"6822,2818576,6822,293255069548232,5373,13,3500,42.25531,-83.726051,222.2,14.72,151.425,0.2,-9.0000004E-2,-0.14,-0.28999999,3.0,-1377.2,44";

    #[test]
    fn parses_a_real_row() {
        let row = parse_row(LINE).unwrap().unwrap();
        assert_eq!(row.rx_device, 6822);
        assert_eq!(row.file_id, 2_818_576);
        assert_eq!(row.gentime_us, 293_255_069_548_232);
        assert_eq!((row.lat, row.lon), (42.25531, -83.726051));
        assert_eq!((row.speed, row.heading), (14.72, 151.425));
        let mut crlf = LINE.to_vec();
        crlf.push(b'\r');
        assert_eq!(parse_row(&crlf), parse_row(LINE));
    }

    #[test]
    fn every_prefix_of_a_row_is_truncated() {
        // Cut anywhere before its last field ends, a valid row is a truncated one, never
        // malformed or a header (cut inside the last field, it is still a valid row).
        let last_comma = LINE.iter().rposition(|&b| b == b',').unwrap();
        for cut in 1..=last_comma + 1 {
            let result = parse_row(&LINE[..cut]);
            assert!(
                matches!(result, Err(RowError::Truncated { .. })),
                "cut at {cut}: {result:?}"
            );
        }
    }

    #[test]
    fn headers_blank_lines_and_garbage_are_told_apart() {
        let header = COLUMNS.join(",");
        assert_eq!(parse_row(header.as_bytes()), Ok(Err(NotARow::Header)));
        let shouting = format!(
            "\u{feff}{}\r",
            header.to_uppercase().replace("GENTIME", "GenTime")
        );
        assert_eq!(parse_row(shouting.as_bytes()), Ok(Err(NotARow::Header)));
        let quoted = COLUMNS.map(|c| format!("\"{c}\" ")).join(",");
        assert_eq!(parse_row(quoted.as_bytes()), Ok(Err(NotARow::Header)));
        assert_eq!(parse_row(b" \t\r"), Ok(Err(NotARow::Blank)));
        assert_eq!(parse_row(b""), Ok(Err(NotARow::Blank)));
        // A header prefix, another CSV's header, random text and bytes are malformed.
        for garbage in [
            &b"RxDevice,FileId"[..],
            b"id,name,lat,lon",
            b"Xq7#@!,zz",
            b"\xff\xfe\x00\x13garbage",
            b"6822,28185x6,6822",
            b"nan,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16,17,18",
        ] {
            let result = parse_row(garbage);
            assert!(
                matches!(result, Err(e) if !e.is_truncation()),
                "{:?}: {result:?}",
                String::from_utf8_lossy(garbage)
            );
        }
        let long = [LINE, b",1"].concat();
        assert_eq!(
            parse_row(&long),
            Err(RowError::TooManyFields { fields: 20 })
        );
    }

    #[test]
    fn a_bad_field_is_named() {
        let text = std::str::from_utf8(LINE).unwrap();
        for (f, bad) in [
            (Field::RxDevice, text.replacen("6822", "4294967296", 1)),
            (
                Field::Gentime,
                text.replace("293255069548232", "2932550695.48232"),
            ),
            (Field::Latitude, text.replace("42.25531", "")),
            (Field::Heading, text.replace("151.425", "151.4.25")),
        ] {
            assert_eq!(
                parse_row(bad.as_bytes()),
                Err(RowError::BadField(f)),
                "{bad}"
            );
        }
        // A complete field of a cut row is checked too.
        assert_eq!(
            parse_row(b"6822,2818576,6822,29325.5,5373"),
            Err(RowError::BadField(Field::Gentime))
        );
    }
}
