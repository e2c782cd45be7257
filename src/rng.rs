//! `SplitMix64`: the engine's one small seedable generator (view order, initial points, test
//! scenes, benchmark data). Not cryptographic; chosen for being tiny, fast and reproducible.

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// The high 32 bits of the next value.
    pub fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A standard normal draw (Box–Muller, two uniforms per draw).
    pub fn next_normal(&mut self) -> f64 {
        let (u, v) = (self.next_f64().max(1e-300), self.next_f64());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// Indices `0..n` in shuffled epochs: each epoch a fresh Fisher–Yates permutation, handed out
/// from its end (the training views' order of `adapt` and `avatar train`).
#[derive(Clone, Debug)]
pub struct ShuffledEpochs {
    rng: SplitMix64,
    n: usize,
    left: Vec<usize>,
}

impl ShuffledEpochs {
    pub fn new(n: usize, seed: u64) -> Self {
        Self { rng: SplitMix64(seed), n, left: Vec::new() }
    }

    /// The next index (0 when `n` is 0).
    pub fn next_index(&mut self) -> usize {
        if self.left.is_empty() {
            self.left = (0..self.n).collect();
            for i in (1..self.left.len()).rev() {
                self.left.swap(i, (self.rng.next_u64() % (i as u64 + 1)) as usize);
            }
        }
        self.left.pop().unwrap_or(0)
    }
}
