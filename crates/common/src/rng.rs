//! A small counter-based random stream (SplitMix64). Each draw site derives its own
//! stream from `(seed, a, b)`, so results do not depend on the thread count or on
//! the order in which rayon visits items.

const GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// SplitMix64 generator: tiny, fast, good enough for sampling indices and uniforms.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
}

/// SplitMix64's finaliser: a bijective 64-bit mix.
#[inline(always)]
pub(crate) fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Rng {
    /// A stream for `(seed, a, b)`; distinct triples give independent-looking streams.
    pub fn stream(seed: u64, a: u64, b: u64) -> Self {
        let s = mix(seed ^ 0x9e37_79b9_7f4a_7c15)
            ^ mix(a.wrapping_add(0x632b_e59b_d9b4_e019))
            ^ mix(b.wrapping_mul(0xd6e8_feb8_6659_fd93).wrapping_add(1));
        Rng { state: mix(s) }
    }

    /// The `j`-th word after the current one (`j = 0` is what `next_u64` returns next),
    /// without advancing: SplitMix64 is a counter, so words can be drawn in any order.
    #[inline(always)]
    pub fn peek(&self, j: u64) -> u64 {
        mix(self.state.wrapping_add(GAMMA.wrapping_mul(j + 1)))
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GAMMA);
        mix(self.state)
    }

    /// Uniform in [0, 1) with 53 bits of precision.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi) (or [hi, lo) when hi < lo, like NumPy).
    pub fn uniform_range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n); `n` must be > 0. Lemire's multiply-shift, unbiased.
    pub fn below(&mut self, n: u64) -> u64 {
        debug_assert!(n > 0);
        loop {
            let x = self.next_u64();
            let m = (x as u128) * (n as u128);
            let low = m as u64;
            if low >= n.wrapping_neg() % n {
                return (m >> 64) as u64;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::stream(1, 2, 3).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(
            Rng::stream(1, 2, 3).next_u64(),
            Rng::stream(1, 2, 4).next_u64()
        );
    }

    #[test]
    fn below_and_uniform_stay_in_range() {
        let mut r = Rng::stream(7, 0, 0);
        let mut counts = [0usize; 5];
        for _ in 0..50_000 {
            counts[r.below(5) as usize] += 1;
            let u = r.uniform();
            assert!((0.0..1.0).contains(&u));
        }
        for c in counts {
            assert!((9_000..11_000).contains(&c), "{counts:?}");
        }
    }
}
