//! The reasoner's files (world model, value, KDE prior): one small container of named 2-D tensors
//! with a JSON header, in the policy weight file's layout (`policy::weights`) under its own magic,
//! sealed and read with the same parts (`crate::numeric`).
//!
//! ```text
//! "VLARSN\0\0" | version u32 | dtype u32 (0 f32, 1 f16) | kind: len u16 + utf-8
//! | meta: len u32 + JSON | count u32 | per tensor: name (len u16 + utf-8), rows u32, cols u32, values
//! | checksum u64 (the trajectory hash of every byte before it)
//! ```
//!
//! A file names its kind (`world-model`, `value`, `kde`), so loading one in place of another says
//! so; each consumer then checks the names and shapes it needs against its own expectations.

use crate::numeric::{Dtype, Reader, seal, unseal};
use crate::{Error, Result};

/// The file's first bytes.
pub const MAGIC: [u8; 8] = *b"VLARSN\0\0";
/// The format version this build reads and writes.
pub const VERSION: u32 = 1;

/// One named `rows × cols` tensor, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Name.
    pub name: String,
    /// `[rows, cols]`.
    pub shape: [usize; 2],
    /// Values.
    pub data: Vec<f32>,
}

/// A reasoner file in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorFile {
    /// What it holds: `world-model`, `value` or `kde`.
    pub kind: String,
    /// The consumer's configuration (and the training record).
    pub meta: serde_json::Value,
    /// The tensors.
    pub tensors: Vec<Tensor>,
}

impl TensorFile {
    /// The tensor `name`, checked to be `shape`; `file` names the file in the error.
    pub fn get(&self, name: &str, shape: [usize; 2], file: &str) -> Result<&[f32]> {
        let t = self.tensors.iter().find(|t| t.name == name).ok_or_else(|| Error::Data { file: file.into(), reason: format!("no tensor `{name}` (a {} file of another layout?)", self.kind) })?;
        if t.shape != shape {
            return Err(Error::Data { file: file.into(), reason: format!("tensor `{name}`: expected shape {shape:?}, found {:?}", t.shape) });
        }
        Ok(&t.data)
    }

    /// Values in all.
    pub fn parameters(&self) -> usize {
        self.tensors.iter().map(|t| t.data.len()).sum()
    }

    /// The file's bytes, values as `dtype`.
    pub fn to_bytes(&self, dtype: Dtype) -> Vec<u8> {
        let json = serde_json::to_vec(&self.meta).expect("JSON serialises");
        let mut b = Vec::with_capacity(self.parameters() * 4 + json.len() + 256);
        b.extend_from_slice(&MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&(dtype as u32).to_le_bytes());
        b.extend_from_slice(&(self.kind.len() as u16).to_le_bytes());
        b.extend_from_slice(self.kind.as_bytes());
        b.extend_from_slice(&(json.len() as u32).to_le_bytes());
        b.extend_from_slice(&json);
        b.extend_from_slice(&(self.tensors.len() as u32).to_le_bytes());
        for t in &self.tensors {
            b.extend_from_slice(&(t.name.len() as u16).to_le_bytes());
            b.extend_from_slice(t.name.as_bytes());
            b.extend_from_slice(&(t.shape[0] as u32).to_le_bytes());
            b.extend_from_slice(&(t.shape[1] as u32).to_le_bytes());
            dtype.encode(t.shape, &t.data, &mut b);
        }
        seal(&mut b);
        b
    }

    /// Reads a file's bytes, which must be of `kind`; `file` names it in errors.
    pub fn from_bytes(bytes: &[u8], kind: &str, file: &str) -> Result<Self> {
        Self::read(bytes, Some(kind), file)
    }

    /// Reads a reasoner file of any kind (`weights convert`); `file` names it in errors.
    pub fn from_bytes_any(bytes: &[u8], file: &str) -> Result<Self> {
        Self::read(bytes, None, file)
    }

    fn read(bytes: &[u8], kind: Option<&str>, file: &str) -> Result<Self> {
        let bad = |reason: String| Error::Data { file: file.to_string(), reason };
        let what = kind.map_or_else(|| "reasoner file".to_string(), |k| format!("reasoner file; expected a {k} file"));
        let body = unseal(bytes, &MAGIC, VERSION, 8 + 4 + 4 + 2 + 4 + 4 + 8, &what, file)?;
        let mut r = Reader { b: body, at: 12 };
        let short = || bad("truncated".into());
        let code = r.u32();
        let dtype = code.and_then(Dtype::from_code).ok_or_else(|| bad(format!("unknown value type {code:?} ({})", Dtype::CODES)))?;
        let n = r.u16().ok_or_else(short)? as usize;
        let found = r.take(n).and_then(|s| std::str::from_utf8(s).ok()).ok_or_else(short)?.to_string();
        if let Some(kind) = kind.filter(|k| *k != found) {
            return Err(bad(format!("a {found} file where a {kind} file was expected")));
        }
        let n = r.u32().ok_or_else(short)? as usize;
        let meta: serde_json::Value = serde_json::from_slice(r.take(n).ok_or_else(short)?).map_err(|e| bad(format!("header: {e}")))?;
        let count = r.u32().ok_or_else(short)? as usize;
        let mut tensors = Vec::with_capacity(count.min(64));
        for _ in 0..count {
            let n = r.u16().ok_or_else(short)? as usize;
            let name = r.take(n).and_then(|s| std::str::from_utf8(s).ok()).ok_or_else(short)?.to_string();
            let shape = [r.u32().ok_or_else(short)? as usize, r.u32().ok_or_else(short)? as usize];
            let raw = dtype.stored_len(shape).and_then(|v| r.take(v)).ok_or_else(|| bad(format!("tensor `{name}` is truncated")))?;
            let data = dtype.decode(shape, raw);
            if data.iter().any(|v| !v.is_finite()) {
                return Err(bad(format!("tensor `{name}` holds a NaN or infinity")));
            }
            tensors.push(Tensor { name, shape, data });
        }
        if r.at != body.len() {
            return Err(bad(format!("{} bytes after the last tensor", body.len() - r.at)));
        }
        Ok(Self { kind: found, meta, tensors })
    }

    /// The header field `key`, deserialised; `file` names the file in the error.
    pub fn meta_field<T: serde::de::DeserializeOwned>(&self, key: &str, file: &str) -> Result<T> {
        let v = self.meta.get(key).ok_or_else(|| Error::Data { file: file.into(), reason: format!("the header has no `{key}`") })?;
        serde_json::from_value(v.clone()).map_err(|e| Error::Data { file: file.into(), reason: format!("header `{key}`: {e}") })
    }

    /// Writes the file.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn save(&self, path: &std::path::Path, dtype: Dtype) -> Result<()> {
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, self.to_bytes(dtype)).and_then(|()| std::fs::rename(&tmp, path)).map_err(|e| Error::Data { file: path.display().to_string(), reason: e.to_string() })
    }

    /// Reads the file, which must be of `kind`.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn load(path: &std::path::Path, kind: &str) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::Data { file: path.display().to_string(), reason: e.to_string() })?;
        Self::from_bytes(&bytes, kind, &path.display().to_string())
    }
}

/// A multilayer perceptron: linear layers with SiLU between them, for CPU inference (the reasoner's
/// world model and value heads; the training copies live in burn, `reasoner::train`).
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    /// `(weight [in × out], bias [out])` per layer.
    pub layers: Vec<(Vec<f32>, Vec<f32>)>,
    /// Widths: input, hidden..., output.
    pub widths: Vec<usize>,
}

impl Mlp {
    /// Reads layers `{prefix}.{i}.w` / `{prefix}.{i}.b` of `widths` from `f`.
    pub fn from_file(f: &TensorFile, prefix: &str, widths: &[usize], file: &str) -> Result<Self> {
        let mut layers = Vec::new();
        for (i, w) in widths.windows(2).enumerate() {
            let weight = f.get(&format!("{prefix}.{i}.w"), [w[0], w[1]], file)?.to_vec();
            let bias = f.get(&format!("{prefix}.{i}.b"), [1, w[1]], file)?.to_vec();
            layers.push((weight, bias));
        }
        Ok(Self { layers, widths: widths.to_vec() })
    }

    /// The tensors of this MLP under `prefix`.
    pub fn tensors(&self, prefix: &str) -> Vec<Tensor> {
        let mut out = Vec::new();
        for (i, ((w, b), io)) in self.layers.iter().zip(self.widths.windows(2)).enumerate() {
            out.push(Tensor { name: format!("{prefix}.{i}.w"), shape: [io[0], io[1]], data: w.clone() });
            out.push(Tensor { name: format!("{prefix}.{i}.b"), shape: [1, io[1]], data: b.clone() });
        }
        out
    }

    /// The forward pass of `n` rows at once.
    ///
    /// # Shapes
    /// `x: [n, widths[0]]` → `[n, widths.last()]`.
    pub fn forward(&self, x: &[f32], n: usize) -> Vec<f32> {
        let mut h = x.to_vec();
        let last = self.layers.len() - 1;
        for (i, ((w, b), io)) in self.layers.iter().zip(self.widths.windows(2)).enumerate() {
            h = matmul_rows(&h, n, io[0], w, io[1], b);
            if i < last {
                for v in &mut h {
                    *v = crate::numeric::silu(*v);
                }
            }
        }
        h
    }
}

/// `x[n×k] · w[k×m] + b`, four rows at a time: each weight row is read once per four input rows,
/// which is what makes one batched call over all of a node's children cheaper than one call per
/// child (measured by `vla-lab bench reasoner`).
pub fn matmul_rows(x: &[f32], n: usize, k: usize, w: &[f32], m: usize, b: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0f32; n * m];
    for o in out.chunks_exact_mut(m) {
        o.copy_from_slice(b);
    }
    let mut i = 0;
    while i + 4 <= n {
        let (o0, rest) = out[i * m..(i + 4) * m].split_at_mut(m);
        let (o1, rest) = rest.split_at_mut(m);
        let (o2, o3) = rest.split_at_mut(m);
        for kk in 0..k {
            let wr = &w[kk * m..(kk + 1) * m];
            let (a0, a1, a2, a3) = (x[i * k + kk], x[(i + 1) * k + kk], x[(i + 2) * k + kk], x[(i + 3) * k + kk]);
            for j in 0..m {
                let wj = wr[j];
                o0[j] += a0 * wj;
                o1[j] += a1 * wj;
                o2[j] += a2 * wj;
                o3[j] += a3 * wj;
            }
        }
        i += 4;
    }
    for r in i..n {
        let o = &mut out[r * m..(r + 1) * m];
        for kk in 0..k {
            let a = x[r * k + kk];
            for (oj, wj) in o.iter_mut().zip(&w[kk * m..(kk + 1) * m]) {
                *oj += a * wj;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn sample() -> TensorFile {
        let mut r = Rng::new(3);
        let mlp = Mlp { layers: vec![((0..12).map(|_| r.normal()).collect(), vec![0.1; 4]), ((0..8).map(|_| r.normal()).collect(), vec![0.0; 2])], widths: vec![3, 4, 2] };
        TensorFile { kind: "value".into(), meta: serde_json::json!({"widths": [3, 4, 2]}), tensors: mlp.tensors("head") }
    }

    #[test]
    fn files_round_trip_and_bad_files_say_what_is_wrong() {
        let f = sample();
        let bytes = f.to_bytes(Dtype::F32);
        assert_eq!(TensorFile::from_bytes(&bytes, "value", "v.bin").unwrap(), f);
        assert_eq!(TensorFile::from_bytes_any(&bytes, "v.bin").unwrap(), f);
        let err = |b: &[u8], kind: &str| TensorFile::from_bytes(b, kind, "v.bin").unwrap_err().to_string();
        assert!(err(&bytes, "world-model").contains("a value file where a world-model file was expected"), "{}", err(&bytes, "world-model"));
        let mut corrupt = bytes.clone();
        corrupt[40] ^= 1;
        assert!(err(&corrupt, "value").contains("corrupted or truncated"), "{}", err(&corrupt, "value"));
        assert!(err(&bytes[..bytes.len() - 20], "value").contains("corrupted or truncated"));
        assert!(err(b"VLAWGT\0\0 policy weights, not ours", "value").contains("not a vla-lab reasoner file"));
        let mlp = Mlp::from_file(&f, "head", &[3, 4, 2], "v.bin").unwrap();
        let wrong = Mlp::from_file(&f, "head", &[3, 5, 2], "v.bin").unwrap_err().to_string();
        assert!(wrong.contains("tensor `head.0.w`: expected shape [3, 5], found [3, 4]"), "{wrong}");
        // The four-row kernel equals the plain one for every row count.
        for n in 1..10 {
            let x: Vec<f32> = (0..n * 3).map(|i| (i as f32 * 0.37).sin()).collect();
            let fast = mlp.forward(&x, n);
            for r in 0..n {
                let one = mlp.forward(&x[r * 3..r * 3 + 3], 1);
                assert!(one.iter().zip(&fast[r * 2..r * 2 + 2]).all(|(a, b)| (a - b).abs() < 1e-6), "row {r} of {n}");
            }
        }
    }
}
