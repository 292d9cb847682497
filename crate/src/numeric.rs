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

}
