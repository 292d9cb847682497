//! The generic numeric pieces the policy and the reasoner share: the sealed tensor file's parts
//! (half precision, the checksum, a byte cursor; `policy::weights` and `reasoner::file` build their
//! formats on them), the activations and softmax of the CPU engines, image patches, and the
//! by-name tensor lookup.

use crate::scene::hash::TrajectoryHash;
use crate::{Error, Result};

/// How a file stores its values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// 4 bytes per value (checkpoints).
    F32,
    /// 2 bytes per value, IEEE half precision (the committed weights).
    F16,
    /// 1 byte per value: each row of a matrix as signed bytes times its own scale (an f32 before
    /// the row: the row's largest magnitude over 127); a one-row tensor (a bias, a norm's gain) is
    /// stored as f16. About a quarter of f32, for the page's download.
    I8,
}

impl Dtype {
    /// What the codes in a file's header mean, for error messages.
    pub const CODES: &'static str = "0 is f32, 1 is f16, 2 is int8 with a scale per row";

    /// The dtype of a file's header code.
    pub fn from_code(code: u32) -> Option<Self> {
        [Self::F32, Self::F16, Self::I8].into_iter().find(|d| *d as u32 == code)
    }

    /// The dtype named on a command line (`f32`, `f16`, `i8`).
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "f32" => Some(Self::F32),
            "f16" => Some(Self::F16),
            "i8" | "int8" => Some(Self::I8),
            _ => None,
        }
    }

    /// Bytes a `[rows, cols]` tensor takes (none if that overflows).
    pub fn stored_len(self, [rows, cols]: [usize; 2]) -> Option<usize> {
        let n = rows.checked_mul(cols)?;
        match self {
            Self::F32 => n.checked_mul(4),
            Self::F16 => n.checked_mul(2),
            Self::I8 if rows == 1 => cols.checked_mul(2),
            Self::I8 => rows.checked_mul(cols.checked_add(4)?),
        }
    }

    /// Appends a `[rows, cols]` tensor's values (row-major) as this dtype.
    pub fn encode(self, shape: [usize; 2], values: &[f32], out: &mut Vec<u8>) {
        self.encode_drawn(shape, values, out, &mut || 1.0);
    }

    /// [`Self::encode`], each int8 row's scale multiplied by `factor()` (called once per row, in
    /// order): a factor a little above 1 keeps every code within ±127 and moves which values
    /// round up and which down, another draw of the same rounding error. Other dtypes ignore it.
    pub fn encode_drawn(self, [rows, cols]: [usize; 2], values: &[f32], out: &mut Vec<u8>, factor: &mut dyn FnMut() -> f32) {
        debug_assert_eq!(values.len(), rows * cols);
        match self {
            Self::F32 => values.iter().for_each(|v| out.extend_from_slice(&v.to_le_bytes())),
            Self::I8 if rows > 1 => {
                for row in (0..rows).map(|r| &values[r * cols..(r + 1) * cols]) {
                    let scale = i8_scale(row) * factor();
                    out.extend_from_slice(&scale.to_le_bytes());
                    out.extend(row.iter().map(|&v| i8_code(v, scale) as u8));
                }
            }
            Self::F16 | Self::I8 => values.iter().for_each(|&v| out.extend_from_slice(&f32_to_f16(v).to_le_bytes())),
        }
    }

    /// A `[rows, cols]` tensor's values from its [`Self::stored_len`] bytes.
    pub fn decode(self, [rows, cols]: [usize; 2], raw: &[u8]) -> Vec<f32> {
        match self {
            Self::F32 => raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect(),
            Self::I8 if rows > 1 => raw
                .chunks_exact(cols + 4)
                .flat_map(|row| {
                    let scale = f32::from_le_bytes(row[..4].try_into().expect("4 bytes"));
                    row[4..].iter().map(move |&q| f32::from(q as i8) * scale)
                })
                .collect(),
            Self::F16 | Self::I8 => raw.chunks_exact(2).map(|c| f16_to_f32(u16::from_le_bytes(c.try_into().expect("2 bytes")))).collect(),
        }
    }

    /// What a `[rows, cols]` tensor's values read back as after a round trip through this dtype.
    pub fn round(self, shape: [usize; 2], values: &mut [f32]) {
        let mut b = Vec::with_capacity(values.len() * 4);
        self.encode(shape, values, &mut b);
        values.copy_from_slice(&self.decode(shape, &b));
    }
}

/// An int8 row's scale: its largest magnitude over 127 (0 for an all-zero row).
fn i8_scale(row: &[f32]) -> f32 {
    row.iter().fold(0.0f32, |m, v| m.max(v.abs())) / 127.0
}

/// The signed byte nearest `v / scale` (ties away from zero), within ±127.
fn i8_code(v: f32, scale: f32) -> i8 {
    if scale == 0.0 { 0 } else { (v / scale).round().clamp(-127.0, 127.0) as i8 }
}

/// The nearest IEEE half-precision value of `x` (ties to even; overflow to infinity).
pub fn f32_to_f16(x: f32) -> u16 {
    let b = x.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32;
    let mant = b & 0x7f_ffff;
    if exp == 255 {
        return sign | 0x7c00 | if mant != 0 { 0x200 } else { 0 };
    }
    let e = exp - 127 + 15;
    if e >= 31 {
        return sign | 0x7c00;
    }
    let round = |m: u32, shift: u32| {
        let q = m >> shift;
        let r = m & ((1 << shift) - 1);
        let half = 1 << (shift - 1);
        if r > half || (r == half && q & 1 == 1) { q + 1 } else { q }
    };
    if e <= 0 {
        if e < -10 {
            return sign;
        }
        return sign | round(mant | 0x80_0000, (14 - e) as u32) as u16;
    }
    // A carry out of the mantissa correctly bumps the exponent (up to infinity).
    sign | round(((e as u32) << 23) | mant, 13) as u16
}

/// The f32 value of half-precision bits `h` (exact).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h & 0x8000) << 16;
    let exp = u32::from((h >> 10) & 0x1f);
    let mant = u32::from(h & 0x3ff);
    let bits = match exp {
        0 if mant == 0 => sign,
        0 => {
            let (mut e, mut m) = (127 - 15 + 1, mant);
            while m & 0x400 == 0 {
                m <<= 1;
                e -= 1;
            }
            sign | (e << 23) | ((m & 0x3ff) << 13)
        }
        31 => sign | 0x7f80_0000 | (mant << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

/// Appends the checksum that [`unseal`] checks: the trajectory hash of every byte so far.
pub fn seal(b: &mut Vec<u8>) {
    let mut h = TrajectoryHash::new();
    h.add_bytes(b);
    b.extend_from_slice(&h.value().to_le_bytes());
}

/// Checks a sealed file's magic (`what` names its kind when it is wrong), its format version and
/// its checksum, and returns the bytes before the checksum. `min` is the shortest valid length.
pub fn unseal<'a>(bytes: &'a [u8], magic: &[u8; 8], version: u32, min: usize, what: &str, file: &str) -> Result<&'a [u8]> {
    let bad = |reason: String| Error::Data { file: file.to_string(), reason };
    if bytes.len() < min.max(20) || bytes[..8] != *magic {
        return Err(bad(format!("not a vla-lab {what} (bad magic or too short)")));
    }
    let body = &bytes[..bytes.len() - 8];
    let stored = u64::from_le_bytes(bytes[bytes.len() - 8..].try_into().expect("8 bytes"));
    let found = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if found != version {
        return Err(bad(format!("format version {found}, this build reads version {version}")));
    }
    let mut h = TrajectoryHash::new();
    h.add_bytes(body);
    if h.value() != stored {
        return Err(bad(format!("corrupted or truncated: checksum {:016x}, the file says {stored:016x}", h.value())));
    }
    Ok(body)
}

/// A cursor over a sealed file's bytes.
#[derive(Debug)]
pub struct Reader<'a> {
    /// The bytes.
    pub b: &'a [u8],
    /// The read position.
    pub at: usize,
}

impl<'a> Reader<'a> {
    /// The next `n` bytes (none past the end).
    pub fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.b.get(self.at..self.at.checked_add(n)?)?;
        self.at += n;
        Some(s)
    }
    /// The next little-endian u32.
    pub fn u32(&mut self) -> Option<u32> {
        self.take(4).map(|s| u32::from_le_bytes(s.try_into().expect("4 bytes")))
    }
    /// The next little-endian u16.
    pub fn u16(&mut self) -> Option<u16> {
        self.take(2).map(|s| u16::from_le_bytes(s.try_into().expect("2 bytes")))
    }
}

/// SiLU, `x·σ(x)`.
pub fn silu(x: f32) -> f32 {
    x / (1.0 + crate::mathx::exp(-x))
}

/// Softmax of `v` in place.
pub fn softmax(v: &mut [f32]) {
    let max = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for x in v.iter_mut() {
        *x = crate::mathx::exp(*x - max);
        sum += *x;
    }
    for x in v.iter_mut() {
        *x /= sum;
    }
}

/// Index of the largest value (the first of ties).
pub fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}

/// The image's patches, row-major over the patch grid, each `patch × patch × 3` values
/// `pixel / 255 − 0.5` in (row, column, channel) order (the policy's and the value's image tokens).
pub fn patchify(rgb: &[u8], image: usize, patch: usize) -> Vec<f32> {
    let g = image / patch;
    let mut out = Vec::with_capacity(rgb.len());
    for py in 0..g {
        for px in 0..g {
            for y in 0..patch {
                let row = (py * patch + y) * image + px * patch;
                for &v in &rgb[row * 3..(row + patch) * 3] {
                    out.push(f32::from(v) / 255.0 - 0.5);
                }
            }
        }
    }
    out
}

/// The index of the tensor called `name` among `names`, in a file whose layout the caller
/// already checked (a missing name is a bug, not bad input).
pub fn index_of<'a>(mut names: impl Iterator<Item = &'a str>, name: &str) -> usize {
    names.position(|n| n == name).unwrap_or_else(|| panic!("no tensor `{name}`"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn half_precision_round_trips_and_rounds_to_nearest() {
        for h in 0..=u16::MAX {
            let f = f16_to_f32(h);
            if !f.is_nan() {
                assert_eq!(f32_to_f16(f), h, "{h:#06x} -> {f}");
            }
        }
        let mut r = Rng::new(3);
        for _ in 0..20000 {
            let x = r.normal() * 10f32.powi(r.below(9) as i32 - 6);
            let h = f32_to_f16(x);
            let err = (f16_to_f32(h) - x).abs();
            for n in [h.wrapping_sub(1), h.wrapping_add(1)] {
                let alt = f16_to_f32(n);
                if alt.is_finite() && (alt > 0.0) == (f16_to_f32(h) > 0.0) {
                    assert!(err <= (alt - x).abs(), "{x}: {h:#06x} is not the nearest half");
                }
            }
        }
        assert_eq!(f32_to_f16(1e6), 0x7c00);
        assert_eq!(f32_to_f16(-0.0), 0x8000);
        assert!(f16_to_f32(f32_to_f16(f32::NAN)).is_nan());
    }

    #[test]
    fn int8_rows_keep_their_extremes_and_their_stored_length() {
        // Three rows: a row's largest magnitude comes back (±127 steps, to f32 rounding), an all-zero row stays zero,
        // and every value is within half its own row's step.
        let v = [0.5, -1.0, 0.25, 0.0, 0.0, 0.0, 3e-3, 2e-3, -1e-3];
        let mut b = Vec::new();
        Dtype::I8.encode([3, 3], &v, &mut b);
        assert_eq!(Some(b.len()), Dtype::I8.stored_len([3, 3]));
        assert_eq!(b.len(), 3 * (4 + 3));
        let back = Dtype::I8.decode([3, 3], &b);
        assert!((back[1] + 1.0).abs() <= 1e-6 && (back[6] - 3e-3).abs() <= 1e-8, "{back:?}");
        assert_eq!(&back[3..6], &[0.0; 3]);
        for (row, r) in v.chunks(3).zip(back.chunks(3)) {
            let step = row.iter().fold(0.0f32, |m, x| m.max(x.abs())) / 127.0;
            assert!(row.iter().zip(r).all(|(x, y)| (x - y).abs() <= step * 0.5001), "{row:?} -> {r:?}");
        }
        // A one-row tensor is f16; empty rows still carry their scale.
        let mut b = Vec::new();
        Dtype::I8.encode([1, 3], &v[..3], &mut b);
        assert_eq!(b.len(), 6);
        assert_eq!(Dtype::I8.decode([1, 3], &b), v[..3].iter().map(|&x| f16_to_f32(f32_to_f16(x))).collect::<Vec<_>>());
        let mut b = Vec::new();
        Dtype::I8.encode([2, 0], &[], &mut b);
        assert_eq!(Some(b.len()), Dtype::I8.stored_len([2, 0]));
        assert!(Dtype::I8.decode([2, 0], &b).is_empty());
        // Codes and names.
        for d in [Dtype::F32, Dtype::F16, Dtype::I8] {
            assert_eq!(Dtype::from_code(d as u32), Some(d));
        }
        assert_eq!(Dtype::from_code(3), None);
        assert_eq!(Dtype::parse("i8"), Some(Dtype::I8));
        assert_eq!(Dtype::parse("bf16"), None);
        assert_eq!(Dtype::I8.stored_len([usize::MAX, 2]), None);
    }
}
