//! numpy's default random generator, bit for bit: `SeedSequence` seeding a
//! `PCG64` bit generator, and `Generator.uniform`/`random` on top of it.
//! gymnasium seeds every environment with
//! `np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))`, so
//! drawing through this type is what makes `reset(seed)` give gymnasium's
//! initial states. Constants and algorithms follow numpy's
//! `bit_generator.pyx` and `pcg64.h` (read for facts, not copied).

/// SeedSequence's hashing constants.
const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
const XSHIFT: u32 = 16;
const POOL_SIZE: usize = 4;

/// PCG's default 128-bit LCG multiplier.
const PCG_MULTIPLIER: u128 = 0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645;

/// `np.random.SeedSequence(seed)` for a non-negative integer seed, reduced
/// to its entropy pool.
pub struct SeedSequence {
    pool: [u32; POOL_SIZE],
}

fn hashmix(value: u32, hash_const: &mut u32) -> u32 {
    let mut value = value ^ *hash_const;
    *hash_const = hash_const.wrapping_mul(MULT_A);
    value = value.wrapping_mul(*hash_const);
    value ^ (value >> XSHIFT)
}

fn mix(x: u32, y: u32) -> u32 {
    let result = MIX_MULT_L.wrapping_mul(x).wrapping_sub(MIX_MULT_R.wrapping_mul(y));
    result ^ (result >> XSHIFT)
}

impl SeedSequence {
    /// The entropy pool `np.random.SeedSequence(seed)` computes (from the
    /// seed as one 32-bit word, or two above 2^32 - 1).
    pub fn new(seed: u64) -> Self {
        // The integer as little-endian 32-bit words, at least one.
        let entropy: Vec<u32> = if seed >> 32 == 0 { vec![seed as u32] } else { vec![seed as u32, (seed >> 32) as u32] };
        let mut hash_const = INIT_A;
        let mut pool = [0u32; POOL_SIZE];
        for (i, slot) in pool.iter_mut().enumerate() {
            *slot = hashmix(entropy.get(i).copied().unwrap_or(0), &mut hash_const);
        }
        for src in 0..POOL_SIZE {
            for dst in 0..POOL_SIZE {
                if src != dst {
                    let hashed = hashmix(pool[src], &mut hash_const);
                    pool[dst] = mix(pool[dst], hashed);
                }
            }
        }
        for &word in entropy.iter().skip(POOL_SIZE) {
            for slot in pool.iter_mut() {
                let hashed = hashmix(word, &mut hash_const);
                *slot = mix(*slot, hashed);
            }
        }
        Self { pool }
    }

    /// `generate_state(n, np.uint32)`.
    pub fn generate_state_u32(&self, n: usize) -> Vec<u32> {
        let mut hash_const = INIT_B;
        (0..n)
            .map(|i| {
                let mut value = self.pool[i % POOL_SIZE] ^ hash_const;
                hash_const = hash_const.wrapping_mul(MULT_B);
                value = value.wrapping_mul(hash_const);
                value ^ (value >> XSHIFT)
            })
            .collect()
    }

    /// `generate_state(n, np.uint64)`: pairs of 32-bit words, low word first.
    pub fn generate_state_u64(&self, n: usize) -> Vec<u64> {
        self.generate_state_u32(2 * n).chunks_exact(2).map(|w| w[0] as u64 | ((w[1] as u64) << 32)).collect()
    }
}

/// `np.random.PCG64`: a 128-bit LCG with the XSL-RR output function.
#[derive(Clone, Debug)]
pub struct Pcg64 {
    state: u128,
    increment: u128,
}

impl Pcg64 {
    /// Seeded as `np.random.PCG64(seq)` seeds itself: from four 64-bit
    /// words of `seq`'s state, two for the initial state, two for the stream.
    pub fn from_seed_sequence(seq: &SeedSequence) -> Self {
        let words = seq.generate_state_u64(4);
        // numpy passes words 0-1 as the initial state and 2-3 as the stream,
        // the first word of each pair being the high half.
        let init_state = ((words[0] as u128) << 64) | words[1] as u128;
        let init_seq = ((words[2] as u128) << 64) | words[3] as u128;
        let mut rng = Self { state: 0, increment: (init_seq << 1) | 1 };
        rng.step();
        rng.state = rng.state.wrapping_add(init_state);
        rng.step();
        rng
    }

    fn step(&mut self) {
        self.state = self.state.wrapping_mul(PCG_MULTIPLIER).wrapping_add(self.increment);
    }

    /// Advances the LCG one step and returns its 64-bit output (numpy's
    /// `random_raw()`).
    pub fn next_u64(&mut self) -> u64 {
        self.step();
        let rotation = (self.state >> 122) as u32;
        (((self.state >> 64) as u64) ^ (self.state as u64)).rotate_right(rotation)
    }
}

/// `np.random.Generator(PCG64(SeedSequence(seed)))`: the draws gymnasium's
/// environments make.
#[derive(Clone, Debug)]
pub struct NpRandom {
    bits: Pcg64,
    /// numpy's PCG64 hands out 32-bit draws in pairs: the low half of a
    /// 64-bit output first, then the high half, kept here until asked for.
    /// 64-bit draws (`random`, `uniform`) leave it untouched, as in numpy.
    spare_u32: Option<u32>,
}

impl NpRandom {
    /// `np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))`:
    /// the generator gymnasium seeds an environment with for `reset(seed)`.
    pub fn new(seed: u64) -> Self {
        Self { bits: Pcg64::from_seed_sequence(&SeedSequence::new(seed)), spare_u32: None }
    }

    fn next_u32(&mut self) -> u32 {
        if let Some(spare) = self.spare_u32.take() {
            return spare;
        }
        let both = self.bits.next_u64();
        self.spare_u32 = Some((both >> 32) as u32);
        both as u32
    }

    /// `Generator.integers(low, high)` (int64, `high` excluded) for ranges
    /// below 2^32: numpy's Lemire rejection sampler on 32-bit draws.
    pub fn integers(&mut self, low: i64, high: i64) -> i64 {
        assert!(low < high && high - low <= u32::MAX as i64, "integers({low}, {high}): range must be 1..2^32");
        let range = (high - low - 1) as u32; // numpy's closed-interval `rng`
        if range == 0 {
            return low;
        }
        let span = range as u64 + 1;
        let mut m = self.next_u32() as u64 * span;
        let mut leftover = m as u32;
        if (leftover as u64) < span {
            let threshold = ((u32::MAX - range) as u64 % span) as u32;
            while leftover < threshold {
                m = self.next_u32() as u64 * span;
                leftover = m as u32;
            }
        }
        low + (m >> 32) as i64
    }

    /// `Generator.random()`: a double in [0, 1) with 53 random bits.
    pub fn random(&mut self) -> f64 {
        (self.bits.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// `Generator.uniform(low, high)`.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.random()
    }

    /// A standard normal draw by Box-Muller from two `random()` draws. Not
    /// numpy's `standard_normal` (a ziggurat): for irl's own environments
    /// (uav-landing, air-purifier), which no gymnasium trace checks.
    pub fn box_muller_normal(&mut self) -> f64 {
        let u1 = 1.0 - self.random();
        let u2 = self.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Reference values printed by numpy 2.x:
    //   ss = np.random.SeedSequence(S); ss.generate_state(4, np.uint32)
    //   g = np.random.Generator(np.random.PCG64(S)); g.random(3); g.uniform(-0.05, 0.05, 4)
    // (see tests/python/np_random_reference.py).
    include!("np_random_reference.rs");

    #[test]
    fn seed_sequence_matches_numpy() {
        for (seed, state, _, _) in REFERENCE {
            assert_eq!(SeedSequence::new(*seed).generate_state_u32(4), state.to_vec(), "seed {seed}");
        }
    }

    #[test]
    fn generator_matches_numpy() {
        for (seed, _, randoms, uniforms) in REFERENCE {
            let mut g = NpRandom::new(*seed);
            for want in randoms.iter() {
                assert_eq!(g.random(), *want, "seed {seed}");
            }
            for want in uniforms.iter() {
                assert_eq!(g.uniform(-0.05, 0.05), *want, "seed {seed}");
            }
        }
    }

    #[test]
    fn integers_and_their_32_bit_buffer_match_numpy() {
        for (seed, ints, after) in INTEGERS_REFERENCE {
            let mut g = NpRandom::new(*seed);
            for want in ints.iter() {
                assert_eq!(g.integers(-9999, 9999), *want, "seed {seed}");
            }
            // A 64-bit draw in between takes a fresh word and keeps the buffer.
            assert_eq!(g.random(), after[0], "seed {seed}");
            assert_eq!(g.integers(-9999, 9999) as f64, after[1], "seed {seed}");
        }
    }
}
