//! SplitMix64 mixing (Steele, Lea and Flood, *Fast splittable pseudorandom number
//! generators*, OOPSLA 2014): the finaliser that turns `(seed, index)` pairs into
//! decorrelated 64-bit seeds for ChaCha generators, so that every draw is reproducible on its
//! own whatever the thread count or evaluation order.
//!
//! Used by `theory::sample_seed` and `traffic::predict::draw_seed`; a leaf module, like
//! `cancel`, so that both layers share it without depending on each other.

/// One SplitMix64 step: `z + γ` (γ = 0x9E37_79B9_7F4A_7C15, the golden-ratio increment),
/// then the variant-13 finaliser `z ^= z >> 30; z *= 0xBF58_476D_1CE4_E5B9; z ^= z >> 27;
/// z *= 0x94D0_49BB_1331_11EB; z ^= z >> 31` (all wrapping).
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_reference_sequence() {
        // The reference generator (Vigna, splitmix64.c) with state x = 0 returns
        // splitmix64(0), then splitmix64(γ), ...: its first outputs are published values.
        assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
        assert_eq!(splitmix64(0x9E37_79B9_7F4A_7C15), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(
            splitmix64(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(2)),
            0x06C4_5D18_8009_454F
        );
    }
}
