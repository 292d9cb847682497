//! The value estimate (Section III-D, Eq. 7): task progress in [0, 1] from the rendered image of a
//! (predicted) state.
//!
//! - **Frozen encoder**: the trained hybrid policy's patch embedding (its `patch.w`, `patch.b`,
//!   `patch.pos`) over the image's 16 patches, flattened, and the mean of its instruction word
//!   embeddings (`instr.emb`), so one value network serves every task. The paper freezes an
//!   ImageNet ResNet-34; ours is the encoder this lab already trained, copied into the value file
//!   when the value is trained, so the file stands alone.
//! - **Image value head**: a 2-layer MLP with a sigmoid, trained with MSE on the progress labels of
//!   down-sampled demonstration frames (`vla-lab train value`).
//! - **Token head** (the ablation of the paper's Fig. 6): the same features classified into
//!   [`BUCKETS`] progress buckets with cross-entropy; its value is the preset value of the predicted
//!   bucket, as a reward token would give.

use super::file::{Mlp, Tensor, TensorFile};
use crate::policy::tokens::Vocab;
use crate::{Error, Result};

/// Progress buckets of the token head.
pub const BUCKETS: usize = 5;
/// The preset value of bucket `b`: its centre, `b / (BUCKETS − 1)`.
pub fn bucket_value(b: usize) -> f32 {
    b as f32 / (BUCKETS - 1) as f32
}
/// The bucket of a progress label.
pub fn bucket_of(progress: f32) -> usize {
    ((progress.clamp(0.0, 1.0) * (BUCKETS - 1) as f32).round() as usize).min(BUCKETS - 1)
}

/// Which head scores states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ValueHead {
    /// The regression head (the paper's method).
    Image,
    /// The bucket classifier with preset values (the ablation).
    Token,
}

impl ValueHead {
    /// Both heads.
    pub const ALL: [Self; 2] = [Self::Image, Self::Token];
    /// `image` or `token`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Image => "image",
            Self::Token => "token",
        }
    }
    /// Parses `--value`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "image" => Ok(Self::Image),
            "token" => Ok(Self::Token),
            _ => Err(Error::invalid("--value", s, "expected image or token")),
        }
    }
}

/// The file kind of a value model.
pub const KIND: &str = "value";

/// The header of a value file.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ValueMeta {
    /// Image side, pixels.
    pub image: usize,
    /// Patch side, pixels.
    pub patch: usize,
    /// Embedding width.
    pub d: usize,
    /// Hidden width of each head.
    pub hidden: usize,
    /// The instruction vocabulary's size.
    pub vocab: usize,
}

/// Encoder and heads.
#[derive(Debug, Clone)]
pub struct ValueModel {
    /// Shapes.
    pub meta: ValueMeta,
    patch_w: Vec<f32>,
    patch_b: Vec<f32>,
    patch_pos: Vec<f32>,
    instr_emb: Vec<f32>,
    /// The image value head: features → 1 logit.
    pub value: Mlp,
    /// The token head: features → [`BUCKETS`] logits.
    pub token: Mlp,
    /// Feature standardisation before the heads, `(x − mean) / std` (fit on the training frames).
    pub norm: (Vec<f32>, Vec<f32>),
    vocab: Vocab,
}

impl ValueModel {
    /// The encoder of policy weights `w` and the given heads.
    pub fn new(w: &crate::policy::weights::Weights, value: Mlp, token: Mlp, norm: (Vec<f32>, Vec<f32>)) -> Result<Self> {
        let a = &w.config.arch;
        let meta = ValueMeta { image: a.image, patch: a.patch, d: a.d_model, hidden: value.widths[1], vocab: w.config.instr_vocab.len() };
        let m = Self { meta, patch_w: w.get("patch.w").to_vec(), patch_b: w.get("patch.b").to_vec(), patch_pos: w.get("patch.pos").to_vec(), instr_emb: w.get("instr.emb").to_vec(), value, token, norm, vocab: Vocab::instructions() };
        if m.vocab.len() != m.meta.vocab {
            return Err(Error::invalid("value encoder", m.meta.vocab, format!("the policy's instruction vocabulary has {} words, this build's {}", m.meta.vocab, m.vocab.len())));
        }
        Ok(m)
    }

    /// Feature width: patches × d + d.
    pub fn feature_width(&self) -> usize {
        let g = self.meta.image / self.meta.patch;
        g * g * self.meta.d + self.meta.d
    }

    /// The frozen features of one image (`image × image × 3` RGB) and instruction.
    pub fn features(&self, rgb: &[u8], instruction: &str, out: &mut Vec<f32>) {
        let m = &self.meta;
        let g = m.image / m.patch;
        let patches = crate::numeric::patchify(rgb, m.image, m.patch);
        let pd = m.patch * m.patch * 3;
        let mut e = super::file::matmul_rows(&patches, g * g, pd, &self.patch_w, m.d, &self.patch_b);
        for (v, p) in e.iter_mut().zip(&self.patch_pos) {
            *v += p;
        }
        out.extend_from_slice(&e);
        let ids = self.vocab.encode(instruction);
        let at = out.len();
        out.resize(at + m.d, 0.0);
        for &id in &ids {
            let row = &self.instr_emb[id as usize * m.d..(id as usize + 1) * m.d];
            for (o, v) in out[at..].iter_mut().zip(row) {
                *o += v / ids.len().max(1) as f32;
            }
        }
    }

    /// Values of `n` feature rows under `head`, in one call.
    pub fn score(&self, features: &[f32], n: usize, head: ValueHead) -> Vec<f32> {
        let x = self.normalized(features);
        let logits = self.head(head).forward(&x, n);
        Self::squash(head, &logits)
    }

    /// Feature rows standardised for the heads, `(x − mean) / std`.
    pub fn normalized(&self, features: &[f32]) -> Vec<f32> {
        let mut x = features.to_vec();
        let (mean, std) = &self.norm;
        for row in x.chunks_exact_mut(mean.len().max(1)) {
            for ((v, m), s) in row.iter_mut().zip(mean).zip(std) {
                *v = (*v - m) / s;
            }
        }
        x
    }

    /// The MLP of `head`.
    pub fn head(&self, head: ValueHead) -> &Mlp {
        match head {
            ValueHead::Image => &self.value,
            ValueHead::Token => &self.token,
        }
    }

    /// Values from `head`'s outputs: the image head's logit through a sigmoid, the token head's
    /// most likely bucket's preset value.
    pub fn squash(head: ValueHead, logits: &[f32]) -> Vec<f32> {
        match head {
            ValueHead::Image => logits.iter().map(|&z| 1.0 / (1.0 + crate::mathx::exp(-z))).collect(),
            ValueHead::Token => logits.chunks_exact(BUCKETS).map(|l| bucket_value(crate::numeric::argmax(l))).collect(),
        }
    }

    /// The file's contents.
    pub fn to_file(&self, training: serde_json::Value) -> TensorFile {
        let g = self.meta.image / self.meta.patch;
        let d = self.meta.d;
        let pd = self.meta.patch * self.meta.patch * 3;
        let mut tensors = vec![
            Tensor { name: "patch.w".into(), shape: [pd, d], data: self.patch_w.clone() },
            Tensor { name: "patch.b".into(), shape: [1, d], data: self.patch_b.clone() },
            Tensor { name: "patch.pos".into(), shape: [g * g, d], data: self.patch_pos.clone() },
            Tensor { name: "instr.emb".into(), shape: [self.meta.vocab, d], data: self.instr_emb.clone() },
        ];
        tensors.push(Tensor { name: "feat.mean".into(), shape: [1, self.norm.0.len()], data: self.norm.0.clone() });
        tensors.push(Tensor { name: "feat.std".into(), shape: [1, self.norm.1.len()], data: self.norm.1.clone() });
        tensors.extend(self.value.tensors("value"));
        tensors.extend(self.token.tensors("token"));
        TensorFile { kind: KIND.into(), meta: serde_json::json!({ "value": self.meta, "training": training }), tensors }
    }

    /// From a value file's contents.
    pub fn from_file(f: &TensorFile, file: &str) -> Result<Self> {
        let meta: ValueMeta = f.meta_field("value", file)?;
        if meta.patch == 0 || !meta.image.is_multiple_of(meta.patch) {
            return Err(Error::Data { file: file.into(), reason: format!("patch {} does not divide image {}", meta.patch, meta.image) });
        }
        let g = meta.image / meta.patch;
        let (d, pd) = (meta.d, meta.patch * meta.patch * 3);
        let fw = g * g * d + d;
        let vocab = Vocab::instructions();
        if vocab.len() != meta.vocab {
            return Err(Error::Data { file: file.into(), reason: format!("trained with an instruction vocabulary of {} words, this build has {}", meta.vocab, vocab.len()) });
        }
        Ok(Self {
            patch_w: f.get("patch.w", [pd, d], file)?.to_vec(),
            patch_b: f.get("patch.b", [1, d], file)?.to_vec(),
            patch_pos: f.get("patch.pos", [g * g, d], file)?.to_vec(),
            instr_emb: f.get("instr.emb", [meta.vocab, d], file)?.to_vec(),
            value: Mlp::from_file(f, "value", &[fw, meta.hidden, 1], file)?,
            token: Mlp::from_file(f, "token", &[fw, meta.hidden, BUCKETS], file)?,
            norm: (f.get("feat.mean", [1, fw], file)?.to_vec(), f.get("feat.std", [1, fw], file)?.to_vec()),
            meta,
            vocab,
        })
    }

    /// Reads a value file's bytes.
    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<Self> {
        Self::from_file(&TensorFile::from_bytes(bytes, KIND, file)?, file)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_cover_progress() {
        assert_eq!(bucket_of(0.0), 0);
        assert_eq!(bucket_of(0.3), 1);
        assert_eq!(bucket_of(0.9), 4);
        assert_eq!(bucket_of(7.0), 4);
        assert_eq!(bucket_value(bucket_of(0.5)), 0.5);
    }

    #[test]
    fn the_random_value_is_a_function_of_the_state_spread_over_the_unit_interval() {
        let state = |x: f32| super::super::state::WorldState { poses: vec![[x, 0.1, 0.2, 0.0, 0.0, 0.0, 1.0], [0.3, -0.2, 0.05, 0.0, 0.0, 0.0, 1.0]] };
        assert_eq!(RandomValue::of(&state(0.5)), RandomValue::of(&state(0.5)), "the same state, the same value");
        let vs: Vec<f32> = (0..2000).map(|i| RandomValue::of(&state(0.4 + i as f32 * 1e-5))).collect();
        assert!(vs.iter().all(|v| (0.0..1.0).contains(v)), "in [0, 1)");
        // A centimetre's difference between siblings reorders them as a coin would: about half of
        // the neighbouring pairs rise, and the mean is about a half.
        let rises = vs.windows(2).filter(|w| w[1] > w[0]).count() as f32 / (vs.len() - 1) as f32;
        let mean = vs.iter().sum::<f32>() / vs.len() as f32;
        assert!((rises - 0.5).abs() < 0.05 && (mean - 0.5).abs() < 0.03, "rises {rises}, mean {mean}");
    }
}

/// The privileged value of issue 13's ceiling (`--value oracle`): progress read from the task's
/// goals and the imagined poses, no learning. Per goal, `½·(1 − r/r₀) + ½·(1 − d/d₀)` (each term
/// clamped to [0, 1]): `r` the hand's distance to the goal's object (the drawer, the button, the
/// object to place or push), `d` the distance still to go (the object's xy distance to its
/// support or container; the drawer's extension and the button's depth still missing; the push
/// still missing), `r₀` and `d₀` their values in the episode's first searched state; 1 where the
/// goal's pose criterion holds (the predicate's xy tolerance, the drawer's and the button's
/// thresholds, the push distance; the predicate's release and contact parts are not in the
/// poses). The value is the mean over the task's goals.
#[derive(Debug, Clone, Default)]
pub struct OracleValue {
    goals: Vec<crate::tasks::predicate::Goal>,
    start: Option<Vec<[f32; 2]>>,
}

impl OracleValue {
    /// For the task whose goals are `goals` (the first evaluated state sets the scales).
    pub fn new(goals: Vec<crate::tasks::predicate::Goal>) -> Self {
        Self { goals, start: None }
    }

    /// Per goal, `(r, d, done)` in `state` of `scene`'s bodies, whose names in state order are
    /// `names`.
    fn terms(&self, scene: &crate::scene::Scene, bodies: &super::state::Bodies, names: &[&str], state: &super::state::WorldState) -> Result<Vec<(f32, f32, bool)>> {
        use crate::tasks::predicate::{BUTTON_PRESS_MIN, DRAWER_OPEN_MIN, Goal, ON_CUBE_XY, ON_PLATE_XY, PUSH_MIN};
        let at = |n: &str| -> Result<[f32; 3]> {
            let i = names.iter().position(|&m| m == n).ok_or_else(|| Error::invalid("oracle value", n, "no such body in the scene"))?;
            let p = state.poses.get(i).ok_or_else(|| Error::invalid("oracle value", n, "the state has no pose for it"))?;
            Ok([p[0], p[1], p[2]])
        };
        let dist = |a: [f32; 3], b: [f32; 3]| crate::mathx::hypot(crate::mathx::hypot(a[0] - b[0], a[1] - b[1]), a[2] - b[2]);
        let xy = |a: [f32; 3], b: [f32; 3]| crate::mathx::hypot(a[0] - b[0], a[1] - b[1]);
        let h = state.poses[bodies.hand];
        let hand = [h[0], h[1], h[2]];
        self.goals
            .iter()
            .map(|g| {
                Ok(match g {
                    Goal::On { obj, support } | Goal::In { obj, container: support } => {
                        let (o, s) = (at(obj)?, at(support)?);
                        let tol = match scene.kind(support) {
                            Some(crate::scene::layout::ObjectKind::Plate) => ON_PLATE_XY,
                            Some(crate::scene::layout::ObjectKind::Cube) => ON_CUBE_XY,
                            // Containers: well inside the basket's, the bowl's, the drawer's walls.
                            _ => 0.05,
                        };
                        let d = xy(o, s);
                        (dist(hand, o), d, d < tol && o[2] > s[2])
                    }
                    Goal::PushedFront { obj, from_x } => {
                        let o = at(obj)?;
                        let left = (PUSH_MIN - (o[0] - from_x)).max(0.0);
                        (dist(hand, o), left, left == 0.0)
                    }
                    Goal::DrawerOpen => {
                        let dr = at("drawer")?;
                        let left = (DRAWER_OPEN_MIN - crate::tasks::predicate::drawer_extension_at(dr[0])).max(0.0);
                        (dist(hand, dr), left, left == 0.0)
                    }
                    Goal::ButtonPressed => {
                        let b = at("button")?;
                        let left = (BUTTON_PRESS_MIN - crate::tasks::predicate::button_depth_at(b[2])).max(0.0);
                        (dist(hand, b), left, left == 0.0)
                    }
                })
            })
            .collect()
    }
}

impl super::search::Evaluator for OracleValue {
    fn evaluate(&mut self, scene: &crate::scene::Scene, bodies: &super::state::Bodies, _instruction: &str, states: &[&super::state::WorldState]) -> Result<Vec<f32>> {
        if self.goals.is_empty() {
            return Err(Error::invalid("oracle value", "goals", "not set: the reasoner was not reset with a task"));
        }
        // The stored bodies' names, in state order (as `Bodies::of` lists them).
        let names: Vec<&str> = scene.named_bodies().iter().filter(|b| b.name != "table").map(|b| b.name.as_str()).collect();
        if self.start.is_none() {
            let first = states.first().ok_or_else(|| Error::invalid("oracle value", "states", "none to evaluate"))?;
            self.start = Some(self.terms(scene, bodies, &names, first)?.iter().map(|&(r, d, _)| [r.max(0.02), d.max(0.01)]).collect());
        }
        let start = self.start.clone().unwrap_or_default();
        states
            .iter()
            .map(|s| {
                let t = self.terms(scene, bodies, &names, s)?;
                let v: f32 = t
                    .iter()
                    .zip(&start)
                    .map(|(&(r, d, done), &[r0, d0])| if done { 1.0 } else { 0.5 * (1.0 - (r / r0).min(1.0)) + 0.5 * (1.0 - (d / d0).min(1.0)) })
                    .sum();
                Ok(v / t.len() as f32)
            })
            .collect()
    }
}

/// `--value random`: a value that knows nothing, the ablation of the judge. A state's value is a
/// hash of its poses' bits mapped to [0, 1): the same state scores the same (natively and in
/// wasm, as the search is deterministic), and siblings are ordered as by a coin.
#[derive(Debug, Clone, Copy, Default)]
pub struct RandomValue;

impl RandomValue {
    /// The value of `state`: the poses' bits through SplitMix64's finaliser, the top 24 bits.
    pub fn of(state: &super::state::WorldState) -> f32 {
        use crate::rng::{GAMMA, mix, unit_of};
        unit_of(state.poses.iter().flatten().fold(GAMMA, |h, v| mix((h ^ u64::from(v.to_bits())).wrapping_add(GAMMA))))
    }
}

impl super::search::Evaluator for RandomValue {
    fn evaluate(&mut self, _scene: &crate::scene::Scene, _bodies: &super::state::Bodies, _instruction: &str, states: &[&super::state::WorldState]) -> Result<Vec<f32>> {
        Ok(states.iter().map(|s| Self::of(s)).collect())
    }
}
