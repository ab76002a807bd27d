//! The seeded mutator: generic byte mutations plus format-aware ones (PNG header fields
//! and chunks, with and without a recomputed CRC; text fields and lines; float values).
//!
//! Iteration `i` of a run with seed `s` draws from its own ChaCha stream (`s`, stream `i`),
//! so any input is regenerated exactly from (seed, iteration) alone, in any thread order.

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What a seed input is, for the format-aware mutations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// A PNG file.
    Png,
    /// Line-based text (CSV, `radar.timestamps`) or JSON.
    Text,
    /// Little-endian float32 values (point clouds).
    Floats,
}

/// One seed: a name for reports, its bytes and format.
#[derive(Debug, Clone)]
pub struct Seed {
    /// Where it came from (a fixture file name, or `synthetic: ...`).
    pub name: String,
    /// The bytes.
    pub bytes: Vec<u8>,
    /// The format.
    pub format: Format,
}

/// A mutated input and how it was made.
#[derive(Debug, Clone)]
pub struct Mutant {
    /// Index of the seed it came from.
    pub seed: usize,
    /// The mutations applied, in order (e.g. `bitflip@1234, ihdr-height=2147483647+crc`).
    pub steps: Vec<String>,
    /// The bytes.
    pub bytes: Vec<u8>,
}

/// Interesting 32-bit values for size and length fields.
const U32S: [u32; 24] = [
    0,
    1,
    2,
    11,
    12,
    40,
    120,
    128,
    384,
    399,
    400,
    401,
    3360,
    3371,
    3372,
    3779,
    3780,
    20_000,
    100_000_000,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_fffe,
    0xffff_ffff,
    65_535,
];

/// Interesting float values for point coordinates.
const F32S: [f32; 14] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    0.0,
    -0.0,
    1000.0,
    1000.001,
    -1000.001,
    1.0e30,
    5.9e35,
    f32::MAX,
    f32::MIN_POSITIVE,
    1.0e-40,
    -1.0e38,
];

/// Replacement tokens for text fields.
const TOKENS: [&str; 24] = [
    "",
    " ",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e309",
    "-0",
    "0",
    "00000000000000000000000001",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551616",
    "0x10",
    "1.5",
    "1,5",
    "null",
    "\"",
    "{",
    "[]",
    "../../../../etc",
    "/absolute/path.png",
    "\u{feff}",
    "\t",
];

/// The mutator of one run.
#[derive(Debug, Clone)]
pub struct Mutator {
    seed: u64,
}

impl Mutator {
    /// A mutator drawing from `seed`.
    pub fn new(seed: u64) -> Self {
        Mutator { seed }
    }

    /// The input of iteration `iteration`: a seed picked at random, 1 to 4 stacked
    /// mutations.
    pub fn mutant(&self, seeds: &[Seed], iteration: u64) -> Mutant {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(iteration);
        let seed = rng.random_range(0..seeds.len().max(1));
        let Some(base) = seeds.get(seed) else {
            return Mutant {
                seed,
                steps: Vec::new(),
                bytes: Vec::new(),
            };
        };
        let mut bytes = base.bytes.clone();
        let mut steps = Vec::new();
        for _ in 0..rng.random_range(1..=4) {
            steps.push(mutate_once(&mut bytes, base.format, seeds, &mut rng));
        }
        Mutant { seed, steps, bytes }
    }
}

fn mutate_once(
    bytes: &mut Vec<u8>,
    format: Format,
    seeds: &[Seed],
    rng: &mut ChaCha8Rng,
) -> String {
    // Half of the draws use a mutation of the seed's format, half a generic one.
    if rng.random_bool(0.5) {
        match format {
            Format::Png => return png_mutation(bytes, rng),
            Format::Text => return text_mutation(bytes, rng),
            Format::Floats => return float_mutation(bytes, rng),
        }
    }
    generic_mutation(bytes, seeds, rng)
}

fn pos(rng: &mut ChaCha8Rng, len: usize) -> usize {
    if len == 0 {
        0
    } else {
        rng.random_range(0..len)
    }
}

fn generic_mutation(bytes: &mut Vec<u8>, seeds: &[Seed], rng: &mut ChaCha8Rng) -> String {
    let len = bytes.len();
    match rng.random_range(0..7) {
        0 => {
            let n = rng.random_range(1..=8);
            let mut at = Vec::new();
            for _ in 0..n {
                if len > 0 {
                    let i = pos(rng, len);
                    bytes[i] ^= 1 << rng.random_range(0..8);
                    at.push(i);
                }
            }
            format!("bitflips@{at:?}")
        }
        1 => {
            let i = pos(rng, len);
            let v = *[0u8, 0xff, 0x7f, 0x80, 0x0a, 0x20]
                .get(rng.random_range(0..7))
                .unwrap_or(&rng.random());
            if let Some(b) = bytes.get_mut(i) {
                *b = v;
            }
            format!("byte@{i}={v}")
        }
        2 => {
            let keep = pos(rng, len + 1);
            bytes.truncate(keep);
            format!("truncate@{keep}")
        }
        3 => {
            let i = pos(rng, len + 1);
            let n = rng.random_range(1..=64);
            let mut extra = vec![0u8; n];
            rng.fill_bytes(&mut extra);
            bytes.splice(i..i, extra);
            format!("insert@{i}+{n}")
        }
        4 => {
            let i = pos(rng, len);
            let n = rng.random_range(1..=256).min(len - i.min(len));
            bytes.drain(i..i + n);
            format!("delete@{i}+{n}")
        }
        5 => {
            let i = pos(rng, len);
            let n = rng.random_range(1..=256).min(len - i.min(len));
            let copy: Vec<u8> = bytes[i..i + n].to_vec();
            let at = pos(rng, len + 1);
            bytes.splice(at..at, copy);
            format!("duplicate@{i}+{n}->{at}")
        }
        _ => {
            // Splice the tail of another seed onto this one.
            let other = pos(rng, seeds.len());
            let donor = seeds.get(other).map_or(&[][..], |s| &s.bytes[..]);
            let cut = pos(rng, len + 1);
            let from = pos(rng, donor.len() + 1);
            bytes.truncate(cut);
            bytes.extend_from_slice(&donor[from..]);
            format!("splice@{cut}<-seed{other}@{from}")
        }
    }
}

/// (offset, length) of every chunk (length field to CRC, inclusive) of a PNG.
fn chunks(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 12 <= bytes.len() {
        let len = u32::from_be_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
        let total = 12usize.saturating_add(len as usize);
        if at.saturating_add(total) > bytes.len() {
            break;
        }
        out.push((at, total));
        at += total;
    }
    out
}

/// Recomputes the CRC of the chunk at `at` spanning `total` bytes.
fn fix_crc(bytes: &mut [u8], at: usize, total: usize) {
    let crc = crc32fast::hash(&bytes[at + 4..at + total - 4]);
    bytes[at + total - 4..at + total].copy_from_slice(&crc.to_be_bytes());
}

fn png_mutation(bytes: &mut [u8], rng: &mut ChaCha8Rng) -> String {
    let fix = rng.random_bool(0.5);
    let crc = if fix { "+crc" } else { "" };
    let list = chunks(bytes);
    match rng.random_range(0..4) {
        // IHDR fields: width, height (u32), then bit depth, colour type, compression,
        // filter, interlace (u8).
        0 | 1 if bytes.len() >= 33 => {
            let field = rng.random_range(0..7);
            let name = [
                "width",
                "height",
                "depth",
                "colour",
                "compression",
                "filter",
                "interlace",
            ][field];
            let value = if field < 2 {
                let v = if rng.random_bool(0.8) {
                    U32S[rng.random_range(0..U32S.len())]
                } else {
                    rng.random()
                };
                bytes[16 + 4 * field..20 + 4 * field].copy_from_slice(&v.to_be_bytes());
                u64::from(v)
            } else {
                let v: u8 = *[0u8, 1, 2, 3, 4, 6, 8, 16, 255]
                    .get(rng.random_range(0..10))
                    .unwrap_or(&rng.random());
                bytes[24 + field - 2] = v;
                u64::from(v)
            };
            if fix {
                fix_crc(bytes, 8, 25);
            }
            format!("ihdr-{name}={value}{crc}")
        }
        // A chunk's length field.
        2 if !list.is_empty() => {
            let (at, _) = list[pos(rng, list.len())];
            let v = U32S[rng.random_range(0..U32S.len())];
            bytes[at..at + 4].copy_from_slice(&v.to_be_bytes());
            format!("chunk@{at}-length={v}")
        }
        // Bytes inside one chunk's data, its CRC recomputed or not.
        _ if !list.is_empty() => {
            let (at, total) = list[pos(rng, list.len())];
            let data = total - 12;
            let n = rng.random_range(1..=4);
            for _ in 0..n {
                if data > 0 {
                    let i = at + 8 + pos(rng, data);
                    bytes[i] = rng.random();
                }
            }
            if fix {
                fix_crc(bytes, at, total);
            }
            format!("chunk@{at}-data×{n}{crc}")
        }
        _ => "png-noop".into(),
    }
}

fn text_mutation(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) -> String {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return "text-noop(not utf-8)".into();
    };
    let mut lines: Vec<String> = text.split('\n').map(str::to_owned).collect();
    let n = lines.len();
    let li = pos(rng, n);
    let step = match rng.random_range(0..6) {
        0 => {
            // One field (split on commas, else whitespace) replaced by a token.
            let line = &lines[li];
            let sep = if line.contains(',') { ',' } else { ' ' };
            let mut fields: Vec<String> = line.split(sep).map(str::to_owned).collect();
            let fi = pos(rng, fields.len());
            let token = TOKENS[rng.random_range(0..TOKENS.len())];
            fields[fi] = token.to_owned();
            lines[li] = fields.join(&sep.to_string());
            format!("line{li}-field{fi}={token:?}")
        }
        1 => {
            lines.insert(li, String::new());
            format!("blank-line@{li}")
        }
        2 => {
            lines.remove(li);
            format!("drop-line{li}")
        }
        3 => {
            let copy = lines[li].clone();
            lines.insert(pos(rng, n + 1), copy);
            format!("dup-line{li}")
        }
        4 => {
            let lj = pos(rng, n);
            lines.swap(li, lj);
            format!("swap-lines{li},{lj}")
        }
        _ => {
            // A digit of a number changed: timestamps out of order, values out of range.
            let line = &mut lines[li];
            let digits: Vec<usize> = line
                .char_indices()
                .filter(|(_, c)| c.is_ascii_digit())
                .map(|(i, _)| i)
                .collect();
            if digits.is_empty() {
                return "text-noop(no digit)".into();
            }
            let i = digits[pos(rng, digits.len())];
            let d = char::from(b'0' + rng.random_range(0..10));
            line.replace_range(i..i + 1, &d.to_string());
            format!("line{li}-digit@{i}={d}")
        }
    };
    *bytes = lines.join("\n").into_bytes();
    step
}

fn float_mutation(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) -> String {
    let count = bytes.len() / 4;
    match rng.random_range(0..3) {
        0 | 1 if count > 0 => {
            let i = pos(rng, count);
            let v = F32S[rng.random_range(0..F32S.len())];
            bytes[4 * i..4 * i + 4].copy_from_slice(&v.to_le_bytes());
            format!("float{i}={v}")
        }
        _ => {
            // A whole number of points removed or added: the size stays a multiple of 16.
            let points = rng.random_range(1..=64) * 16;
            if rng.random_bool(0.5) {
                let keep = bytes.len().saturating_sub(points);
                bytes.truncate(keep);
                format!("drop-points@{keep}")
            } else {
                let mut extra = vec![0u8; points];
                rng.fill_bytes(&mut extra);
                bytes.extend_from_slice(&extra);
                format!("random-points+{points}")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seeds() -> Vec<Seed> {
        vec![
            Seed {
                name: "a".into(),
                bytes: b"1547131046353776 1\n1547131046606586 1\n".to_vec(),
                format: Format::Text,
            },
            Seed {
                name: "b".into(),
                bytes: (0..64u8).collect(),
                format: Format::Floats,
            },
        ]
    }

    #[test]
    fn an_iteration_is_reproducible_from_seed_and_index_alone() {
        let m = Mutator::new(42);
        let s = seeds();
        for i in [0u64, 1, 17, 1_000_003] {
            let (a, b) = (m.mutant(&s, i), m.mutant(&s, i));
            assert_eq!((a.seed, &a.bytes, &a.steps), (b.seed, &b.bytes, &b.steps));
        }
        let distinct: std::collections::HashSet<Vec<u8>> =
            (0..200).map(|i| m.mutant(&s, i).bytes).collect();
        assert!(distinct.len() > 150, "{}", distinct.len());
        assert_ne!(Mutator::new(43).mutant(&s, 5).bytes, m.mutant(&s, 5).bytes);
    }

    #[test]
    fn a_fixed_crc_is_the_chunks_crc() {
        let mut png = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
        png.extend_from_slice(&13u32.to_be_bytes());
        png.extend_from_slice(b"IHDR");
        png.extend_from_slice(&[0, 0, 1, 144, 0, 0, 13, 32, 8, 0, 0, 0, 0]);
        png.extend_from_slice(&[0; 4]);
        assert_eq!(chunks(&png), vec![(8, 25)]);
        fix_crc(&mut png, 8, 25);
        assert_eq!(&png[29..33], &crc32fast::hash(&png[12..29]).to_be_bytes());
    }
}
