//! Where the ingest's bytes come from, and how a thread's byte range is cut into lines.
//!
//! Regular files are memory-mapped, one [`WINDOW_BYTES`] window at a time, and parsed in
//! place: that saves the kernel's copy into a user buffer, about 15% of the ingest's time.
//! Anything that cannot be mapped (a pipe, `/dev/stdin`) or any file when mapping is off is
//! read in [`BLOCK_BYTES`] blocks. This module holds the ingest's only `unsafe` block, the
//! mapping itself.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

/// Read size when the file is read rather than mapped: small enough that the block stays in
/// L2 cache between the kernel's copy and the parse (4 MiB blocks made the copy itself ~15%
/// of the profile).
/// (Unit tests use small, unaligned sizes so that small files cross every kind of boundary.)
const BLOCK_BYTES: usize = if cfg!(test) { 7_001 } else { 256 << 10 };
/// Mapped window: the address space and resident pages a thread holds at once.
pub(super) const WINDOW_BYTES: u64 = if cfg!(test) { 40_009 } else { 64 << 20 };
/// Bytes handed out per chunk from a mapped window (the progress granularity).
const MAPPED_CHUNK_BYTES: usize = if cfg!(test) { 10_007 } else { 1 << 20 };
/// A "line" longer than this is garbage: it is reported once as [`Line::TooLong`] and the
/// scan resynchronises at the next newline.
pub(super) const MAX_LINE_BYTES: usize = 1 << 20;

/// The bytes of a file from a start offset to its end, in chunks.
///
/// The input must not be truncated while it is ingested (a mapped page past the new end
/// would fault).
enum ChunkSource {
    Mapped {
        file: File,
        len: u64,
        next_window: u64,
        window: Option<memmap2::Mmap>,
        used: usize,
    },
    Read {
        file: File,
        block: Vec<u8>,
    },
}

impl ChunkSource {
    fn open(path: &Path, start: u64, memory_map: bool) -> std::io::Result<Self> {
        let mut file = File::open(path)?;
        let meta = file.metadata()?;
        if memory_map && meta.is_file() {
            return Ok(Self::Mapped {
                file,
                len: meta.len(),
                next_window: start,
                window: None,
                used: 0,
            });
        }
        if start > 0 {
            file.seek(SeekFrom::Start(start))?;
        }
        Ok(Self::Read {
            file,
            block: vec![0u8; BLOCK_BYTES],
        })
    }

    /// The next bytes of the file; empty at its end.
    fn next_chunk(&mut self) -> std::io::Result<&[u8]> {
        match self {
            Self::Read { file, block } => {
                let read = file.read(block)?;
                Ok(&block[..read])
            }
            Self::Mapped {
                file,
                len,
                next_window,
                window,
                used,
            } => {
                if window.as_ref().is_none_or(|w| *used >= w.len()) {
                    *window = None;
                    if *next_window >= *len {
                        return Ok(&[]);
                    }
                    let size = (*len - *next_window).min(WINDOW_BYTES) as usize;
                    // SAFETY: the map is read-only and private to this thread; it is only
                    // unsound if another process truncates or rewrites the file meanwhile,
                    // which the ingest documents as unsupported.
                    let map = unsafe {
                        memmap2::MmapOptions::new()
                            .offset(*next_window)
                            .len(size)
                            .map(&*file)?
                    };
                    // Read-ahead hint only; failure changes nothing but speed.
                    let _ = map.advise(memmap2::Advice::Sequential);
                    *next_window += size as u64;
                    *used = 0;
                    *window = Some(map);
                }
                let Some(map) = window.as_ref() else {
                    return Ok(&[]);
                };
                let begin = *used;
                *used = (begin + MAPPED_CHUNK_BYTES).min(map.len());
                Ok(&map[begin..*used])
            }
        }
    }
}

/// One line handed to the consumer of [`scan_lines`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Line<'a> {
    /// The bytes of a line, without its `\n` (a `\r` before it is kept).
    Text(&'a [u8]),
    /// More than [`MAX_LINE_BYTES`] without a newline.
    TooLong,
}

/// Calls `on_line` for every line that starts in `[start, end)` of `path` (a thread owns
/// the lines that start in its range), in order. `progress` is raised by the bytes read.
pub(super) fn scan_lines(
    path: &Path,
    start: u64,
    end: u64,
    memory_map: bool,
    progress: &AtomicU64,
    mut on_line: impl FnMut(Line<'_>),
) -> std::io::Result<()> {
    // Begin one byte early so that a line starting exactly at `start` is seen as owned.
    let mut pos = start.saturating_sub(1);
    let mut source = ChunkSource::open(path, pos, memory_map)?;
    let mut skip_first = start > 0;
    let mut carry: Vec<u8> = Vec::new();
    loop {
        let mut data = source.next_chunk()?;
        let read = data.len();
        if read == 0 {
            break;
        }
        progress.fetch_add(read as u64, Ordering::Relaxed);
        let block_start = pos;
        pos += read as u64;
        let mut line_start = block_start;
        if skip_first {
            match memchr::memchr(b'\n', data) {
                Some(i) => {
                    data = &data[i + 1..];
                    line_start = block_start + i as u64 + 1;
                    skip_first = false;
                }
                None => continue,
            }
        }
        let mut done = false;
        // memchr per line measured faster here than one fused newline-and-comma bitmask
        // pass over the chunk (which was ~10% slower end to end).
        let mut begin = 0usize;
        while let Some(i) = memchr::memchr(b'\n', &data[begin..]) {
            let newline = begin + i;
            let owner_start = if carry.is_empty() {
                line_start
            } else {
                line_start - carry.len() as u64
            };
            if owner_start >= end {
                done = true;
                break;
            }
            if carry.is_empty() {
                on_line(Line::Text(&data[begin..newline]));
            } else {
                carry.extend_from_slice(&data[begin..newline]);
                let line = std::mem::take(&mut carry);
                on_line(Line::Text(&line));
            }
            line_start += (newline + 1 - begin) as u64;
            begin = newline + 1;
        }
        if done {
            carry.clear();
            break;
        }
        carry.extend_from_slice(&data[begin..]);
        if carry.len() > MAX_LINE_BYTES {
            on_line(Line::TooLong);
            carry.clear();
            skip_first = true;
        }
        if pos > end.saturating_add(MAX_LINE_BYTES as u64) && carry.is_empty() {
            break;
        }
    }
    if !carry.is_empty() {
        let owner_start = pos - carry.len() as u64;
        if owner_start < end {
            // Last line without a trailing newline.
            on_line(Line::Text(&carry));
        }
    }
    Ok(())
}
