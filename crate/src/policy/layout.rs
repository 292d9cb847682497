//! The token sequence and the one attention mask of every decoder (DeepThinkVLA §3.2):
//!
//! ```text
//! [ image patches | instruction words | proprio ] [ <think> CoT … </subtask> ] [ h×7 action tokens ]
//!   prefix: bidirectional within itself             CoT: causal                  actions: see below
//! ```
//!
//! - The prefix attends to the whole prefix.
//! - A CoT token attends to the prefix and to the CoT tokens up to and including itself.
//! - Hybrid: an action token attends to the prefix, the whole CoT and **every** action token, so
//!   the chunk is decoded in one forward pass.
//! - AR and AR-CoT: an action token attends to the prefix, the CoT and the action tokens up to
//!   itself; its input is the previous action token (teacher-forced in training, fed back one at a
//!   time at inference), as π0-FAST and OpenVLA decode.
//!
//! No token carries an absolute position: each role has its own learned position embedding (patch
//! index, word index, CoT index, action (step, dimension)), so the padded training layout and the
//! packed inference layout give the same results. Padding slots are never attended to.

/// Actions per chunk of the committed models (h): 0.4 s at 20 Hz, the length LIBERO policies
/// (OpenVLA-OFT, DeepThinkVLA) predict.
pub const DEFAULT_CHUNK: usize = 8;

/// Which decoder a model is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Decoder {
    /// DeepThinkVLA: causal CoT, then the action block in one bidirectional pass.
    Hybrid,
    /// Autoregressive actions, no CoT (π0-FAST style).
    Ar,
    /// Autoregressive CoT, then autoregressive actions.
    ArCot,
}

impl Decoder {
    /// Every decoder, in the order reports list them.
    pub const ALL: [Decoder; 3] = [Decoder::Hybrid, Decoder::Ar, Decoder::ArCot];

    /// The name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Decoder::Hybrid => "hybrid",
            Decoder::Ar => "ar",
            Decoder::ArCot => "ar-cot",
        }
    }

    /// Parses a name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.name() == s)
    }

    /// Whether the decoder writes a chain of thought.
    pub fn has_cot(self) -> bool {
        self != Decoder::Ar
    }

    /// Whether action tokens see the later action tokens of their chunk.
    pub fn parallel_actions(self) -> bool {
        self == Decoder::Hybrid
    }
}

/// What a token is, for the mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Image patch, instruction word or proprio.
    Prefix,
    /// The `i`-th CoT token.
    Cot(u16),
    /// The `j`-th action token (step `j / 7`, dimension `j % 7`).
    Action(u16),
    /// Padding: attends to the prefix only (its outputs are never read) and is never attended to.
    Pad,
}

/// Whether a token of role `q` may attend to a token of role `k` under `decoder`'s mask.
pub fn allowed(decoder: Decoder, q: Role, k: Role) -> bool {
    use Role::*;
    match (q, k) {
        (_, Pad) => false,
        (_, Prefix) => true,
        (Prefix | Pad, _) => false,
        (Cot(i), Cot(j)) => j <= i,
        (Cot(_), Action(_)) => false,
        (Action(_), Cot(_)) => true,
        (Action(a), Action(b)) => decoder.parallel_actions() || b <= a,
    }
}

/// The mask of a whole sequence, row-major `[q][k]`, `true` where attention is allowed.
pub fn mask(decoder: Decoder, roles: &[Role]) -> Vec<bool> {
    let mut m = Vec::with_capacity(roles.len() * roles.len());
    for &q in roles {
        for &k in roles {
            m.push(allowed(decoder, q, k));
        }
    }
    m
}

/// The roles of a sequence of `prefix` prefix tokens (of which those flagged in `prefix_pad` are
/// padding), `cot` CoT tokens followed by `cot_pad` padding slots, and `actions` action tokens.
pub fn roles(prefix: usize, prefix_pad: &[bool], cot: usize, cot_pad: usize, actions: usize) -> Vec<Role> {
    let mut r: Vec<Role> = (0..prefix).map(|i| if prefix_pad.get(i).copied().unwrap_or(false) { Role::Pad } else { Role::Prefix }).collect();
    r.extend((0..cot).map(|i| Role::Cot(i as u16)));
    r.extend(std::iter::repeat_n(Role::Pad, cot_pad));
    r.extend((0..actions).map(|j| Role::Action(j as u16)));
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_no_cot_and_no_actions_the_hybrid_mask_is_the_prefix_mask() {
        let r = roles(5, &[false, false, false, true, false], 0, 0, 0);
        let m = mask(Decoder::Hybrid, &r);
        for q in 0..5 {
            for k in 0..5 {
                assert_eq!(m[q * 5 + k], k != 3, "q {q} k {k}: the prefix is bidirectional, padding never attended");
            }
        }
        for d in Decoder::ALL {
            assert_eq!(mask(d, &r), m, "{d:?}: every decoder has the same prefix mask");
        }
    }

    #[test]
    fn cot_is_causal_and_actions_are_bidirectional_only_in_the_hybrid() {
        let r = roles(2, &[], 3, 1, 4);
        let n = r.len();
        let h = mask(Decoder::Hybrid, &r);
        let a = mask(Decoder::ArCot, &r);
        let at = |m: &Vec<bool>, q: usize, k: usize| m[q * n + k];
        // CoT token 1 (index 3) sees CoT 0 and itself, not CoT 2, not the actions.
        assert!(at(&h, 3, 2) && at(&h, 3, 3) && !at(&h, 3, 4) && !at(&h, 3, 7));
        // No token sees the padding slot (index 5); the prefix sees nothing after it.
        assert!((0..n).all(|q| !at(&h, q, 5)));
        assert!((2..n).all(|k| !at(&h, 0, k)));
        // Action 0 (index 6) sees action 3 (index 9) in the hybrid, not in AR-CoT.
        assert!(at(&h, 6, 9) && !at(&a, 6, 9) && at(&a, 9, 6));
        // Every action sees the whole CoT.
        assert!((6..n).all(|q| (2..5).all(|k| at(&h, q, k) && at(&a, q, k))));
        assert_eq!(Decoder::parse("ar-cot"), Some(Decoder::ArCot));
        assert_eq!(Decoder::parse("AR"), None);
    }
}
