//! The hand-written PBF reader (`osm::pbf::read_pbf`) against the `osmpbf`-based reference
//! (`osm::pbf::read_pbf_osmpbf`) and against the maps the files were written from, on
//! synthetic maps in every encoding the writer has and on the real Ann Arbor extract (XML in
//! shared/data, written here as PBF); and hostile input: truncation at every byte, flipped
//! bytes, sizes beyond the specification's limits, zip bombs, varint overflow.

mod osm_support;

use std::time::Instant;

use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::osm::pbf::{read_pbf, read_pbf_osmpbf, MAX_BLOB_BYTES, MAX_BLOB_HEADER_BYTES};
use cmm_accuracy::osm::{ClassWeights, OsmError, RoadNetwork};
use osm_support::{
    bytes_field, city, from_xml, manhattan, radial, tags, uint_field, write_blob, write_frame,
    zlib, OsmMap, PbfEncoding,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn fast(bytes: &[u8], threads: usize) -> Result<RoadNetwork, OsmError> {
    read_pbf(
        bytes,
        "test.osm.pbf",
        &ClassWeights::default(),
        threads,
        &CancelToken::new(),
    )
}

fn reference(bytes: &[u8]) -> RoadNetwork {
    read_pbf_osmpbf(
        bytes,
        "test.osm.pbf",
        &ClassWeights::default(),
        2,
        &CancelToken::new(),
    )
    .expect("the reference reader accepts the file")
}

/// Both readers agree on `map`'s PBF, at 1 and 3 threads, and the network holds every node of
/// the map at its coordinates (rounded to the block's granularity) and counts every way.
fn check_agree(label: &str, map: &OsmMap, level: u32) -> RoadNetwork {
    let bytes = map.to_pbf(level);
    let expected = reference(&bytes);
    for threads in [1, 3] {
        let got = fast(&bytes, threads).unwrap_or_else(|e| panic!("{label}: {e}"));
        assert!(
            got == expected,
            "{label}, {threads} threads: networks differ: counts {:?} vs {:?}, {} vs {} ways, {} vs {} nodes",
            got.counts,
            expected.counts,
            got.ways.len(),
            expected.ways.len(),
            got.nodes.len(),
            expected.nodes.len()
        );
    }
    assert_eq!(expected.counts.nodes, map.nodes.len() as u64, "{label}");
    assert_eq!(expected.counts.ways, map.ways.len() as u64, "{label}");
    assert_eq!(
        expected.counts.relations,
        map.relations.len() as u64,
        "{label}"
    );
    let g = if map.encoding.granularity == 0 {
        100
    } else {
        map.encoding.granularity
    };
    let tolerance = g as f64 * 1e-9;
    for (id, lat, lon, _) in map.nodes.iter().step_by(97) {
        let (la, lo) = expected.nodes.get(*id).expect("node present");
        assert!(
            (la - lat).abs() <= tolerance && (lo - lon).abs() <= tolerance,
            "{label}: node {id} at {la}, {lo}, written at {lat}, {lon}"
        );
    }
    expected
}

#[test]
fn readers_agree_on_synthetic_maps_in_every_encoding() {
    let mut grid = manhattan(42.28, -83.74, 12, 100.0, 50.0);
    grid.relations = vec![
        (7, tags(&[("type", "route")])),
        (9, tags(&[("type", "multipolygon")])),
    ];
    let network = check_agree("manhattan", &grid, 6);
    assert_eq!(network.ways.len(), 24);
    check_agree("radial", &radial(42.28, -83.74, 7, 900.0, 30.0, 3.0), 1);
    let mut plain = grid.clone();
    plain.encoding.plain_nodes = true;
    check_agree("plain nodes", &plain, 6);
    let mut coarse = grid.clone();
    coarse.encoding = PbfEncoding {
        plain_nodes: false,
        granularity: 1000,
        offset_nano: (42_000_000_000, -83_000_000_000),
    };
    check_agree("granularity 1000 with offsets", &coarse, 6);
    // Uncompressed level 0 and the default compression of the bench's city.
    check_agree("city", &city(42.2, -83.9, 2.0, 8, 3), 0);
}

#[test]
fn readers_agree_on_the_real_ann_arbor_extract() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/osm/ann-arbor-downtown.osm");
    let path = if path.exists() {
        path
    } else {
        std::path::PathBuf::from("/work/shared/data/osm/ann-arbor-downtown.osm")
    };
    let Ok(text) = std::fs::read_to_string(&path) else {
        eprintln!("skipped: {} is not there", path.display());
        return;
    };
    let map = from_xml(&text);
    assert!(map.nodes.len() > 10_000 && !map.relations.is_empty());
    let network = check_agree("Ann Arbor", &map, 6);
    // The XML reader sees the same roads.
    let xml = cmm_accuracy::osm::xml::read_xml(
        text.as_bytes(),
        "ann-arbor.osm",
        &ClassWeights::default(),
        &CancelToken::new(),
    )
    .unwrap();
    assert_eq!(xml.ways, network.ways);
    assert_eq!(xml.refs, network.refs);
    assert_eq!(xml.counts.tags, network.counts.tags);
    assert_eq!(xml.nodes, network.nodes);
}

fn message(result: Result<RoadNetwork, OsmError>) -> String {
    match result {
        Ok(_) => panic!("accepted"),
        Err(e) => {
            assert!(
                matches!(e, OsmError::Pbf { .. } | OsmError::UnsupportedPbfFeature(_)),
                "{e}"
            );
            e.to_string()
        }
    }
}

fn header_frame() -> Vec<u8> {
    let mut header = Vec::new();
    bytes_field(&mut header, 4, b"OsmSchema-V0.6");
    let mut out = Vec::new();
    write_blob(&mut out, "OSMHeader", &header, 6);
    out
}

#[test]
fn sizes_beyond_the_specification_are_refused_without_allocating() {
    // A BlobHeader length of 64 KiB and of 4 GiB − 1.
    for len in [MAX_BLOB_HEADER_BYTES as u32, u32::MAX] {
        let mut bytes = header_frame();
        bytes.extend_from_slice(&len.to_be_bytes());
        let m = message(fast(&bytes, 2));
        assert!(m.contains("BlobHeader declares"), "{m}");
    }
    // A datasize of 32 MiB + 1 and of 2⁶³.
    for size in [MAX_BLOB_BYTES as u64 + 1, 1 << 63] {
        let mut header = Vec::new();
        bytes_field(&mut header, 1, b"OSMData");
        uint_field(&mut header, 3, size);
        let mut bytes = header_frame();
        bytes.extend_from_slice(&(header.len() as u32).to_be_bytes());
        bytes.extend_from_slice(&header);
        let m = message(fast(&bytes, 2));
        assert!(m.contains("the limit is 33554432"), "{m}");
    }
    // A raw_size of 32 MiB + 1.
    let mut blob = Vec::new();
    uint_field(&mut blob, 2, MAX_BLOB_BYTES as u64 + 1);
    bytes_field(&mut blob, 3, &zlib(b"x", 6));
    let mut bytes = header_frame();
    write_frame(&mut bytes, "OSMData", &blob);
    assert!(message(fast(&bytes, 2)).contains("raw_size of 33554433"));
}

/// A field of a hand-made `Blob`: number, varint value, bytes.
type BlobField<'a> = (u32, Option<u64>, Option<&'a [u8]>);

#[test]
fn zip_bombs_and_wrong_raw_sizes_are_refused() {
    // 64 MiB of zeros (about 64 kB of zlib) declared as 1 000 bytes, and as 32 MiB.
    let bomb = zlib(&vec![0u8; 64 << 20], 9);
    for declared in [1_000u64, MAX_BLOB_BYTES as u64] {
        let mut blob = Vec::new();
        uint_field(&mut blob, 2, declared);
        bytes_field(&mut blob, 3, &bomb);
        let mut bytes = header_frame();
        write_frame(&mut bytes, "OSMData", &blob);
        let started = Instant::now();
        let m = message(fast(&bytes, 2));
        assert!(m.contains("more than its raw_size"), "{m}");
        assert!(started.elapsed().as_secs_f64() < 5.0);
    }
    // raw_size larger than the data, no raw_size, corrupt zlib, LZMA.
    let data = zlib(&[8, 1, 8, 2], 6);
    let cases: [(&[BlobField], &str); 4] = [
        (
            &[(2, Some(9), None), (3, None, Some(&data))],
            "inflates to 4 bytes, raw_size says 9",
        ),
        (&[(3, None, Some(&data))], "no raw_size"),
        (
            &[
                (2, Some(4), None),
                (3, None, Some(&[0x78, 0x9c, 0xff, 0xff, 0xff])),
            ],
            "corrupt or truncated zlib",
        ),
        (&[(2, Some(4), None), (4, None, Some(&[1, 2, 3]))], "LZMA"),
    ];
    for (fields, expected) in cases {
        let mut blob = Vec::new();
        for (f, v, b) in fields {
            if let Some(v) = v {
                uint_field(&mut blob, *f, *v);
            }
            if let Some(b) = b {
                bytes_field(&mut blob, *f, b);
            }
        }
        let mut bytes = header_frame();
        write_frame(&mut bytes, "OSMData", &blob);
        let m = message(fast(&bytes, 1));
        assert!(m.contains(expected), "{expected}: {m}");
    }
}

#[test]
fn wire_defects_in_blocks_are_errors() {
    let raw = |block: &[u8]| {
        let mut blob = Vec::new();
        bytes_field(&mut blob, 1, block);
        let mut bytes = header_frame();
        write_frame(&mut bytes, "OSMData", &blob);
        bytes
    };
    // A field key of 11 bytes 0xFF; a varint overflowing 64 bits in a packed id array;
    // a group whose length runs past the block; DenseNodes arrays of different lengths.
    let mut overflow = vec![0xFFu8; 9];
    overflow.push(0x7F);
    let mut dense = Vec::new();
    bytes_field(&mut dense, 1, &overflow);
    let mut group = Vec::new();
    bytes_field(&mut group, 2, &dense);
    let mut overflow_block = Vec::new();
    bytes_field(&mut overflow_block, 2, &group);
    let mut uneven = Vec::new();
    bytes_field(&mut uneven, 1, &[2, 4]);
    bytes_field(&mut uneven, 8, &[2]);
    bytes_field(&mut uneven, 9, &[2, 2]);
    let mut uneven_group = Vec::new();
    bytes_field(&mut uneven_group, 2, &uneven);
    let mut uneven_block = Vec::new();
    bytes_field(&mut uneven_block, 2, &uneven_group);
    for (block, expected) in [
        (vec![0xFF; 11], "overflows 64 bits"),
        (overflow_block, "overflows 64 bits"),
        (
            vec![0x12, 0x80, 0x80, 0x80, 0x80, 0x10, 1, 2],
            "runs past the end",
        ),
        (uneven_block, "different lengths"),
    ] {
        let m = message(fast(&raw(&block), 2));
        assert!(m.contains(expected), "{expected}: {m}");
        assert!(m.contains("blob 1"), "{m}");
    }
}

#[test]
fn truncation_at_every_byte_and_flipped_bytes_never_panic() {
    let map = manhattan(42.28, -83.74, 4, 100.0, 50.0);
    let bytes = map.to_pbf(6);
    let whole = fast(&bytes, 2).unwrap();
    // Frame boundaries, where a cut leaves a valid shorter file.
    let mut boundaries = vec![0usize];
    let mut at = 0;
    while at < bytes.len() {
        let header_len = u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let header = &bytes[at + 4..at + 4 + header_len];
        // datasize is the last field the writer emits: key 0x18 and a varint.
        let i = header.iter().rposition(|&b| b == 0x18).unwrap();
        let mut size = 0usize;
        for (k, &b) in header[i + 1..].iter().enumerate() {
            size |= usize::from(b & 0x7f) << (7 * k);
        }
        at += 4 + header_len + size;
        boundaries.push(at);
    }
    assert_eq!(*boundaries.last().unwrap(), bytes.len());
    for cut in 0..bytes.len() {
        let result = fast(&bytes[..cut], 2);
        if boundaries.contains(&cut) && cut >= boundaries[1] {
            let network = result.unwrap();
            assert!(network.counts.nodes <= whole.counts.nodes);
        } else {
            message(result);
        }
    }
    // 2 000 copies with one to four random bytes replaced: an error or a network, never a
    // panic or a hang.
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let started = Instant::now();
    let mut errors = 0;
    for _ in 0..2_000 {
        let mut copy = bytes.clone();
        for _ in 0..rng.random_range(1..=4) {
            let i = rng.random_range(0..copy.len());
            copy[i] = rng.random();
        }
        if fast(&copy, 1).is_err() {
            errors += 1;
        }
    }
    assert!(errors > 1_000, "{errors}");
    assert!(started.elapsed().as_secs_f64() < 60.0);
}
