//! The Reed-Solomon construction as `docs/protocol.md` states it, implemented from the text
//! alone (field, Cantor basis, skew factors, the additive FFT, both rates, the shard byte
//! layout), gives the same parity as the `reed-solomon-simd` crate the endpoint uses, for
//! every (k, m) the protocol allows with shard lengths that exercise the short last block.

use reed_solomon_simd::engine::DefaultEngine;
use reed_solomon_simd::rate::{HighRateEncoder, LowRateEncoder, RateEncoder};

/// GF(2^16) as the document defines it: 16-bit values in the Cantor basis, with exp and
/// log tables, log(0) = 65535.
struct Field {
    exp: Vec<u16>,
    log: Vec<u16>,
    skew: Vec<u16>,
}

const MODULUS: u32 = 65535;
const CANTOR_BASIS: [u16; 16] = [
    0x0001, 0xACCA, 0x3C0E, 0x163E, 0xC582, 0xED2E, 0x914C, 0x4012, 0x6C98, 0x10D8, 0x6A72, 0xB900,
    0xFDB8, 0xFB34, 0xFF38, 0x991E,
];

/// Multiplies two polynomials over GF(2) modulo x^16 + x^5 + x^3 + x^2 + 1.
fn poly_mul(a: u16, b: u16) -> u16 {
    let (mut a, mut product) = (u32::from(a), 0u32);
    for bit in 0..16 {
        if b & (1 << bit) != 0 {
            product ^= a;
        }
        a <<= 1;
        if a & 0x1_0000 != 0 {
            a ^= 0x1_002D;
        }
    }
    product as u16
}

impl Field {
    fn new() -> Field {
        // Cantor value -> polynomial-basis value.
        let to_poly = |x: usize| {
            (0..16)
                .filter(|b| x & (1 << b) != 0)
                .fold(0u16, |acc, b| acc ^ CANTOR_BASIS[b])
        };
        // Discrete logs in the polynomial basis, generator x (0x0002).
        let mut poly_log = vec![0u16; 65536];
        let mut v: u16 = 1;
        for i in 0..MODULUS {
            poly_log[usize::from(v)] = i as u16;
            v = poly_mul(v, 2);
        }
        let log: Vec<u16> = (0..65536)
            .map(|x| match to_poly(x) {
                0 => 65535,
                p => poly_log[usize::from(p)],
            })
            .collect();
        let mut exp = vec![0u16; 65536];
        for x in 1..65536 {
            exp[usize::from(log[x])] = x as u16;
        }
        exp[65535] = exp[0];
        let mut f = Field {
            exp,
            log,
            skew: Vec::new(),
        };
        f.skew = f.skew_table();
        f
    }

    fn add_mod(a: u32, b: u32) -> u32 {
        let s = a + b;
        (s + (s >> 16)) & 0xffff
    }

    /// x times the element whose log is `log_m`.
    fn mul(&self, x: u16, log_m: u16) -> u16 {
        if x == 0 {
            return 0;
        }
        let e = Self::add_mod(u32::from(self.log[usize::from(x)]), u32::from(log_m));
        self.exp[e as usize]
    }

    fn skew_table(&self) -> Vec<u16> {
        let mut skew = vec![0u16; 65535];
        let mut temp: Vec<u16> = (1..16).map(|i| 1u16 << i).collect();
        for m in 0..15 {
            let step = 1usize << (m + 1);
            skew[(1 << m) - 1] = 0;
            for (i, &t) in temp.iter().enumerate().skip(m) {
                let s = 1usize << (i + 1);
                let mut j = (1usize << m) - 1;
                while j < s {
                    skew[j + s] = skew[j] ^ t;
                    j += step;
                }
            }
            let t = self.mul(temp[m], self.log[usize::from(temp[m] ^ 1)]);
            temp[m] = (MODULUS - u32::from(self.log[usize::from(t)])) as u16;
            for i in m + 1..15 {
                let sum = Self::add_mod(
                    u32::from(self.log[usize::from(temp[i] ^ 1)]),
                    u32::from(temp[m]),
                );
                temp[i] = self.mul(temp[i], sum as u16);
            }
        }
        skew.iter().map(|&s| self.log[usize::from(s)]).collect()
    }

    /// `a ^= b * log_m` over whole shards of elements, skipped when `log_m` is 65535.
    fn mul_add(&self, a: &mut [u16], b: &[u16], log_m: u16) {
        if u32::from(log_m) != MODULUS {
            for (x, &y) in a.iter_mut().zip(b) {
                *x ^= self.mul(y, log_m);
            }
        }
    }

    fn fft(&self, w: &mut [Vec<u16>], pos: usize, size: usize, skew_delta: usize) {
        let mut dist = size / 2;
        while dist > 0 {
            for r in (0..size).step_by(2 * dist) {
                let log_m = self.skew[r + dist + skew_delta - 1];
                for i in pos + r..pos + r + dist {
                    let (lo, hi) = w.split_at_mut(i + dist);
                    self.mul_add(&mut lo[i], &hi[0], log_m);
                    xor(&mut hi[0], &lo[i]);
                }
            }
            dist /= 2;
        }
    }

    fn ifft(&self, w: &mut [Vec<u16>], pos: usize, size: usize, skew_delta: usize) {
        let mut dist = 1;
        while dist < size {
            for r in (0..size).step_by(2 * dist) {
                let log_m = self.skew[r + dist + skew_delta - 1];
                for i in pos + r..pos + r + dist {
                    let (lo, hi) = w.split_at_mut(i + dist);
                    xor(&mut hi[0], &lo[i]);
                    self.mul_add(&mut lo[i], &hi[0], log_m);
                }
            }
            dist *= 2;
        }
    }

    /// The recovery shards (as element vectors) of `originals` by the rate rule.
    fn encode(&self, originals: &[Vec<u16>], m: usize, high: bool) -> Vec<Vec<u16>> {
        let k = originals.len();
        let width = originals[0].len();
        let zero = vec![0u16; width];
        if high {
            let c = m.next_power_of_two();
            let mut w: Vec<Vec<u16>> = originals.to_vec();
            w.resize(k.next_multiple_of(c), zero);
            self.ifft(&mut w, 0, c, c);
            for s in (c..w.len()).step_by(c) {
                self.ifft(&mut w, s, c, s + c);
                for i in 0..c {
                    let chunk = w[s + i].clone();
                    xor(&mut w[i], &chunk);
                }
            }
            self.fft(&mut w, 0, c, 0);
            w.truncate(m);
            w
        } else {
            let c = k.next_power_of_two();
            let mut w: Vec<Vec<u16>> = originals.to_vec();
            w.resize(c, zero);
            self.ifft(&mut w, 0, c, 0);
            let transformed = w.clone();
            while w.len() < m {
                w.extend(transformed.iter().cloned());
            }
            for s in (0..m).step_by(c) {
                self.fft(&mut w, s, c, s + c);
            }
            w.truncate(m);
            w
        }
    }
}

fn xor(a: &mut [u16], b: &[u16]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x ^= y;
    }
}

/// The document's rate rule.
fn high_rate(k: usize, m: usize) -> bool {
    let (kp, mp) = (k.next_power_of_two(), m.next_power_of_two());
    kp > mp || (kp == mp && k <= m)
}

/// Shard bytes -> elements: 64-byte blocks (the last one shorter, L bytes), element j of a
/// block being byte j (low) and byte L/2 + j (high).
fn to_elements(shard: &[u8]) -> Vec<u16> {
    shard
        .chunks(64)
        .flat_map(|b| {
            let half = b.len() / 2;
            (0..half).map(move |j| u16::from(b[j]) | u16::from(b[half + j]) << 8)
        })
        .collect()
}

fn to_bytes(elements: &[u16]) -> Vec<u8> {
    elements
        .chunks(32)
        .flat_map(|e| {
            let lo = e.iter().map(|x| *x as u8);
            let hi = e.iter().map(|x| (*x >> 8) as u8);
            lo.chain(hi).collect::<Vec<_>>()
        })
        .collect()
}

fn shards(k: usize, len: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut state = seed;
    (0..k)
        .map(|_| {
            (0..len)
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (state >> 56) as u8
                })
                .collect()
        })
        .collect()
}

fn crate_rate(k: usize, m: usize, originals: &[Vec<u8>], high: bool) -> Vec<Vec<u8>> {
    fn run<E: RateEncoder<DefaultEngine>>(mut e: E, originals: &[Vec<u8>]) -> Vec<Vec<u8>> {
        for o in originals {
            e.add_original_shard(o).unwrap();
        }
        e.encode()
            .unwrap()
            .recovery_iter()
            .map(<[u8]>::to_vec)
            .collect()
    }
    let len = originals[0].len();
    if high {
        run(
            HighRateEncoder::new(k, m, len, DefaultEngine::new(), None).unwrap(),
            originals,
        )
    } else {
        run(
            LowRateEncoder::new(k, m, len, DefaultEngine::new(), None).unwrap(),
            originals,
        )
    }
}

#[test]
fn the_documented_construction_is_the_crates() {
    let field = Field::new();
    let mut cases = Vec::new();
    for k in 1..=12 {
        for m in 1..=9 {
            cases.push((k, m));
        }
    }
    cases.extend([
        (5, 1),
        (32, 4),
        (100, 3),
        (3, 100),
        (191, 1),
        (1, 191),
        (96, 96),
    ]);
    for (i, &(k, m)) in cases.iter().enumerate() {
        let len = [2, 20, 64, 66, 130, 1236][i % 6];
        let originals = shards(k, len, i as u64);
        let expected = reed_solomon_simd::encode(k, m, &originals).unwrap();
        let elements: Vec<Vec<u16>> = originals.iter().map(|s| to_elements(s)).collect();
        assert_eq!(to_bytes(&elements[0]), originals[0], "layout round trip");
        let ours: Vec<Vec<u8>> = field
            .encode(&elements, m, high_rate(k, m))
            .iter()
            .map(|r| to_bytes(r))
            .collect();
        assert_eq!(ours, expected, "k = {k}, m = {m}, {len}-byte shards");
        // Both rates of the crate agree with the text for every case either supports.
        for high in [true, false] {
            let theirs = crate_rate(k, m, &originals, high);
            let ours: Vec<Vec<u8>> = field
                .encode(&elements, m, high)
                .iter()
                .map(|r| to_bytes(r))
                .collect();
            assert_eq!(ours, theirs, "k = {k}, m = {m}, high rate {high}");
        }
    }
}
