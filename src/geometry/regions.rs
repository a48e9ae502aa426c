//! Ω₀'s sort for many lines ([`super::tangent`]), region by region: while the caller reads
//! its input, each line's key, normal and σ go straight to one of about `N / 256` regions
//! of consecutive keys (in blocks of [`BLOCK`] lines, so that a region may hold any number
//! of lines); then each region in turn is counting-sorted on its 256 buckets in the L1
//! cache, ordered by an insertion pass and handed to the edge pass.
//!
//! Against one counting sort over all the lines (one bucket per line) this spares, at
//! 65 536 lines, the array of all lines in input order (written once, read twice: for the
//! scatter and for nothing else), the scatter's random writes to 1.5 MB, which the L2 cache
//! does not hold, and two sequential reads of those 1.5 MB (insertion pass, edge pass): the
//! regions are written once, in a few hundred sequential streams, and read once.
//!
//! The order is that of the global sort: the buckets are `key · B / 4` rounded to the
//! nearest integer for `B = 256 R` buckets over `R` regions (a monotone map of the key, so
//! a bucket's keys all precede the next bucket's), region `r` holding buckets `256 r` to
//! `256 r + 255`; within a region the blocks keep the input order, and so do the counting
//! scatter and the insertion pass (ties in input order).

use super::edges::{EdgeSums, EdgeWalk};
use super::tangent::{
    bucket_of, insertion_sort, insertion_sort_keys, Tangent, INSERTION_BUCKET_MAX,
};

/// From this many lines on, [`super::tangent::Tangents`] sorts by regions. Below, the
/// lines fit in the L2 cache and one counting sort costs fewer instructions
/// (`benches/centroid_scipy`, interleaved runs: at 16 384 lines regions were 8 % slower, at
/// 32 768 even, at 65 536 6 % faster).
pub(super) const REGION_MIN: usize = 32_768;
/// Buckets per region (a power of two: the region of a bucket is a shift).
const REGION_SHIFT: u32 = 8;
const BUCKETS_PER_REGION: usize = 1 << REGION_SHIFT;
/// Lines per block of a region.
const BLOCK: usize = 32;

/// One line as a region keeps it: key and normal, and σ (the square root of its weight).
/// 32 bytes, two per cache line.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Kept {
    pub(super) tangent: Tangent,
    pub(super) sigma: f64,
}

/// Where a region's next line goes in the pool: its last block is `at / BLOCK`, holding
/// `at % BLOCK` lines (a full block is linked to a new one at once).
#[derive(Debug, Clone, Copy, Default)]
struct Tail {
    at: u32,
}

impl Tail {
    fn block(self) -> u32 {
        self.at / BLOCK as u32
    }

    fn fill(self) -> usize {
        self.at as usize % BLOCK
    }
}

/// The regions' blocks and bookkeeping, kept between calls (see `Tangents`).
#[derive(Debug, Default)]
pub(super) struct Regions {
    /// Block `b` is `pool[b · BLOCK ..][..BLOCK]`; region `r` starts with block `r`.
    pool: Vec<Kept>,
    /// The block after each full block of its region.
    next: Vec<u32>,
    tails: Vec<Tail>,
    /// Blocks handed out.
    used: u32,
    per_key: f64,
    last_bucket: u32,
    /// A region's lines in key order (with their weights when these differ).
    sorted: Vec<Tangent>,
    weights: Vec<f64>,
}

impl Regions {
    /// Empties the regions for `count` lines: `⌈count / 256⌉` regions of 256 buckets, and
    /// blocks enough for every line (each region has one block that is not full).
    pub(super) fn begin(&mut self, count: usize) {
        let regions = count.div_ceil(BUCKETS_PER_REGION).max(1);
        let buckets = regions << REGION_SHIFT;
        self.per_key = buckets as f64 / 4.0;
        self.last_bucket = (buckets - 1).min(i32::MAX as usize) as u32;
        let blocks = regions + count / BLOCK + 1;
        // Pool positions fit in a u32 (`count < 2³¹` lines are announced at most).
        let blocks = blocks.min(u32::MAX as usize / BLOCK);
        self.tails.clear();
        self.tails.extend((0..regions).map(|r| Tail {
            at: (r * BLOCK) as u32,
        }));
        self.used = regions as u32;
        // The links of full blocks are written before they are read; the pool is
        // overwritten before it is read.
        self.next.truncate(blocks);
        self.next.resize(blocks, 0);
        if self.pool.len() < blocks * BLOCK {
            self.pool.resize(blocks * BLOCK, Kept::default());
        }
    }

    /// The writer of [`Regions::begin`]'s regions, as locals a loop keeps in registers.
    pub(super) fn writer(&mut self) -> Writer<'_> {
        Writer {
            pool: &mut self.pool[..],
            next: &mut self.next[..],
            tails: &mut self.tails[..],
            used: &mut self.used,
            per_key: self.per_key,
            last_bucket: self.last_bucket,
        }
    }

    /// Lines the pool can hold, for `Tangents`' trimming.
    pub(super) fn capacity(&self) -> usize {
        self.pool.capacity()
    }

    /// The edge pass over all the lines in key order, each with weight σ² when `weighted`,
    /// else 1; `None` also unless the regions hold `count` lines.
    pub(super) fn edge_sums(&mut self, weighted: bool, count: usize) -> Option<EdgeSums> {
        if weighted {
            self.edge_sums_of::<true>(count)
        } else {
            self.edge_sums_of::<false>(count)
        }
    }

    /// [`Regions::edge_sums`], compiled once per case (so that a weight of 1 folds away).
    fn edge_sums_of<const WEIGHTED: bool>(&mut self, count: usize) -> Option<EdgeSums> {
        let weighted = WEIGHTED;
        let mut walk = EdgeWalk::default();
        let mut base = 0;
        let mut counts = [0u32; BUCKETS_PER_REGION + 1];
        let Regions {
            pool,
            next,
            tails,
            sorted,
            weights,
            per_key,
            last_bucket,
            ..
        } = self;
        for (region, tail) in tails.iter().enumerate() {
            // The region's lines: its blocks, linked from block `region` to its tail.
            let blocks = RegionBlocks {
                pool,
                next,
                tail: *tail,
                block: Some(region as u32),
                steps: next.len(),
            };
            let first_bucket = region << REGION_SHIFT;
            let local = |key: f64| {
                bucket_of(key, *per_key, *last_bucket).saturating_sub(first_bucket)
                    & (BUCKETS_PER_REGION - 1)
            };
            counts.fill(0);
            let mut len = 0;
            for block in blocks.clone() {
                for line in block {
                    counts[local(line.tangent.key) + 1] += 1;
                }
                len += block.len();
            }
            let mut largest = 0;
            let mut start = 0;
            for count in &mut counts[1..] {
                largest = largest.max(*count);
                start += *count;
                *count = start;
            }
            // Every element of `sorted[..len]` (and `weights[..len]`) is overwritten below;
            // the buffers only grow, so that they are not written twice.
            if sorted.len() < len {
                sorted.resize(len, Tangent::default());
            }
            if weighted && weights.len() < len {
                weights.resize(len, 0.0);
            }
            let sorted = &mut sorted[..len];
            let weights = &mut weights[..if weighted { len } else { 0 }];
            for block in blocks {
                for line in block {
                    let slot = &mut counts[local(line.tangent.key)];
                    let at = *slot as usize;
                    *slot += 1;
                    if let Some(to) = sorted.get_mut(at) {
                        *to = line.tangent;
                    }
                    if weighted {
                        if let Some(to) = weights.get_mut(at) {
                            *to = line.sigma * line.sigma;
                        }
                    }
                }
            }
            // Now counts[j] is the end of bucket j.
            order_buckets(
                sorted,
                weighted.then_some(&mut weights[..]),
                &counts,
                largest,
            );
            let weight = |k: usize| {
                if weighted {
                    weights.get(k - base).copied().unwrap_or(f64::NAN)
                } else {
                    1.0
                }
            };
            walk.feed(sorted, base, &weight);
            base += len;
        }
        // Every line written is in its region's blocks (a block is full only once written).
        if base != count {
            return None;
        }
        walk.finish()
    }
}

/// Orders each bucket of `lines` (bucket `j` ends at `ends[j]`; the largest holds `largest`
/// lines), moving `weights` alongside: one insertion pass over all when no bucket holds
/// more than [`INSERTION_BUCKET_MAX`] lines, else bucket by bucket.
fn order_buckets(
    lines: &mut [Tangent],
    mut weights: Option<&mut [f64]>,
    ends: &[u32],
    largest: u32,
) {
    if largest <= INSERTION_BUCKET_MAX {
        match weights {
            Some(weights) => insertion_sort(lines, Some(weights)),
            None => insertion_sort_keys(lines),
        }
        return;
    }
    let mut start = 0usize;
    for &end in &ends[..ends.len() - 1] {
        let end = (end as usize).min(lines.len());
        let bucket = &mut lines[start..end];
        let weights = weights.as_deref_mut().map(|w| &mut w[start..end]);
        if bucket.len() <= INSERTION_BUCKET_MAX as usize {
            insertion_sort(bucket, weights);
        } else {
            // Stable: ties keep input order.
            let mut order: Vec<usize> = (0..bucket.len()).collect();
            order.sort_by(|&a, &b| bucket[a].key.total_cmp(&bucket[b].key));
            let lines_in: Vec<Tangent> = order.iter().map(|&i| bucket[i]).collect();
            bucket.copy_from_slice(&lines_in);
            if let Some(weights) = weights {
                let weights_in: Vec<f64> = order.iter().map(|&i| weights[i]).collect();
                weights.copy_from_slice(&weights_in);
            }
        }
        start = end;
    }
}

/// The blocks of one region, in order, as slices of its lines.
#[derive(Clone)]
struct RegionBlocks<'a> {
    pool: &'a [Kept],
    next: &'a [u32],
    tail: Tail,
    /// The next block, until the tail was given.
    block: Option<u32>,
    /// Blocks left to give at most (the links cannot cycle, but the loop is bounded anyway).
    steps: usize,
}

impl<'a> Iterator for RegionBlocks<'a> {
    type Item = &'a [Kept];

    fn next(&mut self) -> Option<&'a [Kept]> {
        let block = self.block?;
        if self.steps == 0 {
            return None;
        }
        self.steps -= 1;
        let (len, next) = if block == self.tail.block() {
            (self.tail.fill(), None)
        } else {
            (BLOCK, self.next.get(block as usize).copied())
        };
        self.block = next;
        let start = block as usize * BLOCK;
        self.pool.get(start..start + len)
    }
}

/// [`Regions::writer`]: appends lines to their regions.
pub(super) struct Writer<'a> {
    pool: &'a mut [Kept],
    next: &'a mut [u32],
    tails: &'a mut [Tail],
    used: &'a mut u32,
    per_key: f64,
    last_bucket: u32,
}

impl Writer<'_> {
    /// Appends one line to its region (nothing once the blocks ran out, which
    /// [`Regions::begin`]'s count rules out).
    #[inline(always)]
    pub(super) fn push(&mut self, line: Kept) {
        let region = bucket_of(line.tangent.key, self.per_key, self.last_bucket) >> REGION_SHIFT;
        let Some(tail) = self.tails.get_mut(region) else {
            return;
        };
        let at = tail.at as usize;
        let Some(slot) = self.pool.get_mut(at) else {
            return;
        };
        *slot = line;
        let at = at + 1;
        tail.at = at as u32;
        if at % BLOCK == 0 {
            // The block is full: link a new one (`begin` has enough for every line).
            let block = *self.used;
            if let Some(link) = self.next.get_mut(at / BLOCK - 1) {
                *link = block;
                *self.used += 1;
                tail.at = block * BLOCK as u32;
            }
        }
    }
}
