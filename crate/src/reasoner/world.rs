//! World models (Section III-B b, Eq. 3): `s' = W(s, a)` for an action chunk `a`, behind one trait so
//! the search does not know which it runs:
//!
//! - [`LearnedWorld`]: action-conditioned and learned from the demonstrations plus the failure
//!   rollouts (`vla-lab train world-model`). One MLP shared by every body predicts that body's pose
//!   change over the chunk from its pose, its class, the hand's pose, the gripper's width, where it
//!   is relative to the hand, and the chunk; all bodies of all children of a node go through it in
//!   one batched call.
//! - [`OracleWorld`]: the real simulator stepped from a physics snapshot: the upper bound of what a
//!   world model could give the search (an ablation no paper has).

use super::file::{Mlp, TensorFile};
use super::state::{Bodies, BodyPose, WorldState};
use crate::scene::{ACTION_DIM, Scene, Snapshot};
use crate::{Error, Result};

/// What the search calls to imagine the future.
pub trait WorldModel: Send {
    /// `learned` or `oracle` (reports and the page carry it).
    fn name(&self) -> &'static str;
    /// Starts a search whose root (node 0) is the state of `scene`.
    fn begin(&mut self, scene: &Scene, bodies: &Bodies) -> Result<()>;
    /// The next states of `children` (node indices) of node `parent`, whose state is `from`, one per
    /// action chunk of `actions` (`[children.len()][chunk × 7]`), in one call; written to `out`.
    fn predict(&mut self, parent: usize, from: &WorldState, children: &[usize], actions: &[f32], out: &mut Vec<WorldState>) -> Result<()>;
    /// The learned model, where this is one: its MLP can run elsewhere (the page's WebGPU
    /// kernels, [`super::search::Leaves`]) between [`LearnedWorld::rows`] and
    /// [`LearnedWorld::states`].
    fn as_learned(&mut self) -> Option<&mut LearnedWorld> {
        None
    }
}

/// Features per body row of the learned model: pose, class one-hot, hand pose, gripper width,
/// offset from the hand, the chunk.
pub fn feature_width(classes: usize, chunk: usize) -> usize {
    7 + classes + 7 + 1 + 3 + chunk * ACTION_DIM
}

/// The learned model's rows for one (state, chunk): one per body, appended to `out`.
///
/// # Shapes
/// `actions: [chunk × 7]` → appends `[bodies, feature_width]`.
pub fn features(state: &WorldState, bodies: &Bodies, actions: &[f32], out: &mut Vec<f32>) {
    let classes = bodies.classes();
    let hand = state.poses[bodies.hand];
    let (f0, f1) = (state.poses[bodies.fingers[0]], state.poses[bodies.fingers[1]]);
    let width = ((f0[0] - f1[0]).powi(2) + (f0[1] - f1[1]).powi(2) + (f0[2] - f1[2]).powi(2)).sqrt();
    for (i, p) in state.poses.iter().enumerate() {
        out.extend_from_slice(p);
        let at = out.len();
        out.resize(at + classes, 0.0);
        out[at + bodies.class[i].min(classes - 1)] = 1.0;
        out.extend_from_slice(&hand);
        out.push(width);
        out.extend_from_slice(&[p[0] - hand[0], p[1] - hand[1], p[2] - hand[2]]);
        out.extend_from_slice(actions);
    }
}

/// A body's pose after applying a predicted change `[dx, dy, dz, dqx, dqy, dqz, dqw]`.
pub fn apply_delta(p: &BodyPose, d: &[f32]) -> BodyPose {
    let mut q = [p[3] + d[3], p[4] + d[4], p[5] + d[5], p[6] + d[6]];
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    if n > 1e-6 {
        q.iter_mut().for_each(|v| *v /= n);
    } else {
        q = [p[3], p[4], p[5], p[6]];
    }
    [p[0] + d[0], p[1] + d[1], p[2] + d[2], q[0], q[1], q[2], q[3]]
}

/// The change from `a` to `b` that [`apply_delta`] undoes (the quaternion's sign chosen nearest).
pub fn delta(a: &BodyPose, b: &BodyPose) -> [f32; 7] {
    let dot: f32 = (3..7).map(|i| a[i] * b[i]).sum();
    let s = if dot < 0.0 { -1.0 } else { 1.0 };
    [b[0] - a[0], b[1] - a[1], b[2] - a[2], s * b[3] - a[3], s * b[4] - a[4], s * b[5] - a[5], s * b[6] - a[6]]
}

/// The file kind of a learned world model.
pub const KIND: &str = "world-model";

/// The learned world model.
#[derive(Debug, Clone)]
pub struct LearnedWorld {
    /// The shared per-body MLP (normalised features → normalised pose change).
    pub mlp: Mlp,
    /// Feature normalisation, `(x − mean) / std`.
    pub in_mean: Vec<f32>,
    /// See `in_mean`.
    pub in_std: Vec<f32>,
    /// Output denormalisation, `y · std + mean`.
    pub out_mean: Vec<f32>,
    /// See `out_mean`.
    pub out_std: Vec<f32>,
    /// Body classes it was trained with.
    pub classes: usize,
    /// Actions per chunk.
    pub chunk: usize,
    bodies: Option<Bodies>,
    rows: Vec<f32>,
}

/// The header of a world-model file.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WorldMeta {
    /// Body classes (arm bodies + object kinds).
    pub classes: usize,
    /// Actions per chunk.
    pub chunk: usize,
    /// MLP widths.
    pub widths: Vec<usize>,
}

impl LearnedWorld {
    /// From a world-model file's contents; `file` names it in errors.
    pub fn from_file(f: &TensorFile, file: &str) -> Result<Self> {
        let meta: WorldMeta = f.meta_field("world", file)?;
        let fw = feature_width(meta.classes, meta.chunk);
        if meta.widths.first() != Some(&fw) || meta.widths.last() != Some(&7) {
            return Err(Error::Data { file: file.into(), reason: format!("widths {:?} do not map {fw} features to 7 pose changes", meta.widths) });
        }
        let v = |n: &str, w: usize| f.get(n, [1, w], file).map(<[f32]>::to_vec);
        Ok(Self {
            mlp: Mlp::from_file(f, "mlp", &meta.widths, file)?,
            in_mean: v("in.mean", fw)?,
            in_std: v("in.std", fw)?,
            out_mean: v("out.mean", 7)?,
            out_std: v("out.std", 7)?,
            classes: meta.classes,
            chunk: meta.chunk,
            bodies: None,
            rows: Vec::new(),
        })
    }

    /// Reads a world-model file's bytes.
    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<Self> {
        Self::from_file(&TensorFile::from_bytes(bytes, KIND, file)?, file)
    }

    /// The file's contents.
    pub fn to_file(&self, training: serde_json::Value) -> TensorFile {
        let mut tensors = self.mlp.tensors("mlp");
        for (n, v) in [("in.mean", &self.in_mean), ("in.std", &self.in_std), ("out.mean", &self.out_mean), ("out.std", &self.out_std)] {
            tensors.push(super::file::Tensor { name: n.into(), shape: [1, v.len()], data: v.clone() });
        }
        let meta = WorldMeta { classes: self.classes, chunk: self.chunk, widths: self.mlp.widths.clone() };
        TensorFile { kind: KIND.into(), meta: serde_json::json!({ "world": meta, "training": training }), tensors }
    }

    /// A model from its parts (training).
    pub fn new(mlp: Mlp, norm: [Vec<f32>; 4], classes: usize, chunk: usize) -> Self {
        let [in_mean, in_std, out_mean, out_std] = norm;
        Self { mlp, in_mean, in_std, out_mean, out_std, classes, chunk, bodies: None, rows: Vec::new() }
    }

    /// The next state of each `(state, chunk)` pair, all in one MLP call.
    pub fn predict_states(&mut self, bodies: &Bodies, from: &[&WorldState], actions: &[f32]) -> Vec<WorldState> {
        let n = self.rows(bodies, from, actions);
        let y = self.mlp.forward(&self.rows, n);
        self.states(bodies, from, y)
    }

    /// The MLP's normalised input rows for each `(state, chunk)` pair, one per body, kept in
    /// [`LearnedWorld::input`]; returns how many.
    pub fn rows(&mut self, bodies: &Bodies, from: &[&WorldState], actions: &[f32]) -> usize {
        let a = self.chunk * ACTION_DIM;
        self.rows.clear();
        for (s, act) in from.iter().zip(actions.chunks_exact(a)) {
            features(s, bodies, act, &mut self.rows);
        }
        let fw = self.in_mean.len();
        for row in self.rows.chunks_exact_mut(fw) {
            for ((v, m), s) in row.iter_mut().zip(&self.in_mean).zip(&self.in_std) {
                *v = (*v - m) / s;
            }
        }
        self.rows.len() / fw
    }

    /// The rows [`LearnedWorld::rows`] made last.
    pub fn input(&self) -> &[f32] {
        &self.rows
    }

    /// The next states of the pairs [`LearnedWorld::rows`] was given, from the MLP's output `y`
    /// over its rows (normalised pose changes, 7 per row).
    pub fn states(&self, bodies: &Bodies, from: &[&WorldState], mut y: Vec<f32>) -> Vec<WorldState> {
        for row in y.chunks_exact_mut(7) {
            for ((v, m), s) in row.iter_mut().zip(&self.out_mean).zip(&self.out_std) {
                *v = *v * s + m;
            }
        }
        let nb = bodies.handles.len();
        from.iter().enumerate().map(|(c, s)| WorldState { poses: s.poses.iter().enumerate().map(|(i, p)| apply_delta(p, &y[(c * nb + i) * 7..(c * nb + i + 1) * 7])).collect() }).collect()
    }

    /// The bodies of the search [`WorldModel::begin`] started.
    pub fn bodies(&self) -> Result<Bodies> {
        self.bodies.clone().ok_or_else(|| Error::invalid("world model", "predict", "called before begin"))
    }
}

impl WorldModel for LearnedWorld {
    fn name(&self) -> &'static str {
        "learned"
    }
    fn begin(&mut self, _scene: &Scene, bodies: &Bodies) -> Result<()> {
        if bodies.classes() != self.classes {
            return Err(Error::invalid("world model", format!("{} body classes", self.classes), format!("this scene has {} (an arm of {} bodies); retrain it", bodies.classes(), bodies.arm)));
        }
        self.bodies = Some(bodies.clone());
        Ok(())
    }
    fn predict(&mut self, _parent: usize, from: &WorldState, children: &[usize], actions: &[f32], out: &mut Vec<WorldState>) -> Result<()> {
        let bodies = self.bodies()?;
        let froms = vec![from; children.len()];
        *out = self.predict_states(&bodies, &froms, actions);
        Ok(())
    }
    fn as_learned(&mut self) -> Option<&mut LearnedWorld> {
        Some(self)
    }
}

/// The oracle: a scratch copy of the scene, restored to the parent's physics snapshot and stepped
/// through the chunk with the real simulator. Snapshots are kept per node.
#[derive(Default)]
pub struct OracleWorld {
    scratch: Option<Scene>,
    snaps: Vec<Option<Snapshot>>,
    bodies: Option<Bodies>,
}

impl std::fmt::Debug for OracleWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OracleWorld").field("nodes", &self.snaps.len()).finish()
    }
}

impl WorldModel for OracleWorld {
    fn name(&self) -> &'static str {
        "oracle"
    }
    fn begin(&mut self, scene: &Scene, bodies: &Bodies) -> Result<()> {
        let same = self.scratch.as_ref().is_some_and(|s| s.layout().seed == scene.layout().seed && s.layout().objects.len() == scene.layout().objects.len() && s.perturbation() == scene.perturbation());
        if !same {
            self.scratch = Some(Scene::with_perturbation(scene.layout().clone(), *scene.perturbation()));
        }
        self.snaps.clear();
        self.snaps.push(Some(scene.snapshot()));
        self.bodies = Some(bodies.clone());
        Ok(())
    }
    fn predict(&mut self, parent: usize, _from: &WorldState, children: &[usize], actions: &[f32], out: &mut Vec<WorldState>) -> Result<()> {
        let (Some(scene), Some(bodies)) = (self.scratch.as_mut(), self.bodies.as_ref()) else {
            return Err(Error::invalid("world model", "predict", "called before begin"));
        };
        let snap = self.snaps.get(parent).cloned().flatten().ok_or_else(|| Error::invalid("oracle world model", parent, "no snapshot for this node"))?;
        let per = actions.len() / children.len().max(1);
        out.clear();
        for (&child, act) in children.iter().zip(actions.chunks_exact(per)) {
            scene.restore(&snap);
            for a in act.chunks_exact(ACTION_DIM) {
                scene.step(a)?;
            }
            out.push(WorldState::of(scene, bodies));
            if self.snaps.len() <= child {
                self.snaps.resize(child + 1, None);
            }
            self.snaps[child] = Some(scene.snapshot());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::{Suite, find};

    #[test]
    fn the_oracle_reproduces_the_simulators_next_state_exactly() {
        let inst = find(Suite::Spatial, 2).unwrap().instance(7).unwrap();
        let mut scene = Scene::with_layout(inst.layout.clone());
        scene.step(&[0.3, 0.2, -0.5, 0.0, 0.0, 0.1, -1.0]).unwrap();
        let bodies = Bodies::of(&scene);
        let root = WorldState::of(&scene, &bodies);
        let chunk: Vec<f32> = (0..8).flat_map(|t| [0.5, -0.2, -0.4, 0.0, 0.0, 0.05 * t as f32, if t > 4 { 1.0 } else { -1.0 }]).collect();
        let other: Vec<f32> = chunk.iter().map(|v| -v).collect();
        let mut oracle = OracleWorld::default();
        oracle.begin(&scene, &bodies).unwrap();
        let mut out = Vec::new();
        oracle.predict(0, &root, &[1, 2], &[chunk.clone(), other].concat(), &mut out).unwrap();
        // Depth 2: from node 1's snapshot.
        let mut deeper = Vec::new();
        oracle.predict(1, &out[0], &[3], &chunk, &mut deeper).unwrap();
        for a in chunk.chunks_exact(7) {
            scene.step(a).unwrap();
        }
        assert_eq!(out[0], WorldState::of(&scene, &bodies), "one chunk ahead");
        assert_ne!(out[0], out[1]);
        for a in chunk.chunks_exact(7) {
            scene.step(a).unwrap();
        }
        assert_eq!(deeper[0], WorldState::of(&scene, &bodies), "two chunks ahead");
    }

    #[test]
    fn deltas_invert_and_features_have_their_width() {
        let a = [0.1, 0.2, 0.3, 0.0, 0.0, 0.38268343, 0.9238795];
        let b = [0.15, 0.1, 0.35, 0.0, 0.0, -0.70710677, -0.70710677];
        let back = apply_delta(&a, &delta(&a, &b));
        let dot: f32 = (3..7).map(|i| back[i] * b[i]).sum();
        assert!((0..3).all(|i| (back[i] - b[i]).abs() < 1e-6) && dot.abs() > 0.99999, "{back:?} vs {b:?}");
        let inst = find(Suite::Goal, 0).unwrap().instance(0).unwrap();
        let scene = Scene::with_layout(inst.layout.clone());
        let bodies = Bodies::of(&scene);
        let mut rows = Vec::new();
        features(&WorldState::of(&scene, &bodies), &bodies, &[0.0; 56], &mut rows);
        assert_eq!(rows.len(), bodies.handles.len() * feature_width(bodies.classes(), 8));
    }
}
