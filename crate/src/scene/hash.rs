//! Trajectory hashes for determinism checks: FNV-1a (64-bit) over the bit patterns of every named
//! body's translation and rotation after every tick. Bit patterns, not rounded values: two runs
//! agree only if they agree exactly.

use rapier3d::prelude::Pose;

const FNV_OFFSET: u64 = 0xCBF2_9CE4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01B3;

/// A running FNV-1a hash of poses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrajectoryHash(u64);

impl Default for TrajectoryHash {
    fn default() -> Self {
        Self::new()
    }
}

impl TrajectoryHash {
    /// The empty hash.
    pub fn new() -> Self {
        Self(FNV_OFFSET)
    }

    /// Folds in 32 bits.
    pub fn add_u32(&mut self, v: u32) {
        for byte in v.to_le_bytes() {
            self.0 ^= u64::from(byte);
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
    }

    /// Folds in bytes.
    pub fn add_bytes(&mut self, bytes: &[u8]) {
        for &byte in bytes {
            self.0 ^= u64::from(byte);
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
    }

    /// Folds in one pose: translation x, y, z, then rotation x, y, z, w.
    pub fn add_pose(&mut self, p: &Pose) {
        let t = p.translation;
        let r = p.rotation;
        for v in [t.x, t.y, t.z, r.x, r.y, r.z, r.w] {
            self.add_u32(v.to_bits());
        }
    }

    /// The hash so far.
    pub fn value(&self) -> u64 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_the_reference_vector() {
        // FNV-1a 64 of the bytes "a" is 0xaf63dc4c8601ec8c (the published test vector).
        let mut h = TrajectoryHash::new();
        h.0 ^= u64::from(b'a');
        h.0 = h.0.wrapping_mul(FNV_PRIME);
        assert_eq!(h.value(), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn a_one_ulp_change_changes_the_hash() {
        let p = Pose::translation(0.1, 0.2, 0.3);
        let mut q = p;
        q.translation.x = f32::from_bits(q.translation.x.to_bits() + 1);
        let (mut a, mut b) = (TrajectoryHash::new(), TrajectoryHash::new());
        a.add_pose(&p);
        b.add_pose(&q);
        assert_ne!(a, b);
    }
}
