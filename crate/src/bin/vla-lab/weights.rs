//! `vla-lab weights convert`: a decoder's or a reasoner part's weight file in another value type
//! (the page's int8 copy of a trained model; the training run's f16 file stays beside it).

use vla_lab::numeric::Dtype;
use vla_lab::policy::weights::Weights;
use vla_lab::reasoner::file::{MAGIC as REASONER_MAGIC, TensorFile};
use vla_lab::{Error, Result};

#[derive(Debug, clap::Subcommand)]
pub enum WeightsCmd {
    /// write FILE's weights (a decoder's, or a reasoner part's: world model, value, KDE) as
    /// --dtype (f32, f16, or i8: a scale per row, a quarter of f32) to --out; prints both sizes
    /// and the largest change per tensor, relative to its largest value
    Convert(ConvertArgs),
}

#[derive(Debug, clap::Args)]
pub struct ConvertArgs {
    /// the weight file to read (any value type)
    #[arg(value_name = "FILE")]
    input: String,
    /// the file to write (refused if it is FILE)
    #[arg(long, value_name = "FILE", required = true)]
    out: String,
    /// the value type to write: f32, f16 or i8
    #[arg(long, value_name = "TYPE", required = true)]
    dtype: String,
    /// with --dtype i8: keep the tensors whose names start with one of these comma-separated
    /// prefixes in f16 (`kp` for the keypoint stems, `patch.,wrist.` for the patch embeddings);
    /// the file then stores a value type per tensor
    #[arg(long, value_name = "PREFIXES")]
    keep_f16: Option<String>,
    /// with --dtype i8: another draw of the rounding, seeded: each row's scale times a factor
    /// uniform in [1, 1.02), so other values round up and others down (README, *The spatial loss
    /// is the rounding's draw*); 0 draws none, the plain conversion
    #[arg(long, value_name = "SEED", default_value_t = 0)]
    draw: u64,
}

pub fn run(w: &WeightsCmd) -> Result<()> {
    match w {
        WeightsCmd::Convert(a) => convert(a),
    }
}

fn convert(a: &ConvertArgs) -> Result<()> {
    let dtype = Dtype::parse(&a.dtype).ok_or_else(|| Error::invalid("--dtype", &a.dtype, "expected f32, f16 or i8"))?;
    let (from, to) = (std::path::Path::new(&a.input), std::path::Path::new(&a.out));
    if from.canonicalize().ok().is_some_and(|f| to.canonicalize().ok() == Some(f)) {
        return Err(Error::invalid("--out", &a.out, "is the input file; write the copy elsewhere"));
    }
    let raw = std::fs::read(from).map_err(|e| Error::Data { file: a.input.clone(), reason: e.to_string() })?;
    if raw.starts_with(&REASONER_MAGIC) {
        return convert_reasoner(a, dtype, &raw);
    }
    let w = Weights::from_bytes(&raw, &a.input)?;
    let keep: Vec<&str> = match &a.keep_f16 {
        None => Vec::new(),
        Some(_) if dtype != Dtype::I8 => return Err(Error::invalid("--keep-f16", a.keep_f16.as_deref().unwrap_or(""), "only applies with --dtype i8")),
        Some(list) => list.split(',').map(str::trim).collect(),
    };
    if a.draw != 0 && dtype != Dtype::I8 {
        return Err(Error::invalid("--draw", a.draw.to_string(), "only applies with --dtype i8"));
    }
    let names: Vec<String> = w.specs().iter().map(|s| s.name.clone()).collect();
    if let Some(p) = keep.iter().find(|p| p.is_empty() || !names.iter().any(|n| n.starts_with(**p))) {
        let e = format!("no tensor's name starts with `{p}` (the tensors: {})", names.join(", "));
        return Err(Error::invalid("--keep-f16", a.keep_f16.as_deref().unwrap_or(""), e));
    }
    let kept = |n: &str| keep.iter().any(|p| n.starts_with(p));
    // One encoding: the bytes written are the ones read back to measure the change.
    let bytes = w.to_bytes_drawn(dtype, (!keep.is_empty()).then_some(&kept as &dyn Fn(&str) -> bool), a.draw);
    let back = Weights::from_bytes(&bytes, &a.out)?;
    std::fs::write(to, &bytes).map_err(|e| Error::Data { file: a.out.clone(), reason: e.to_string() })?;
    let size = raw.len();
    let worst = largest_change(w.specs().iter().zip(w.tensors.iter().zip(&back.tensors)).map(|(s, (x, y))| (s.name.as_str(), &x[..], &y[..])));
    println!("{}: {size} bytes → {}: {} bytes ({:.0} %), {} parameters", a.input, a.out, bytes.len(), 100.0 * bytes.len() as f64 / size.max(1) as f64, w.parameters());
    if !keep.is_empty() {
        let (n, p) = w.specs().iter().zip(&w.tensors).filter(|(s, _)| kept(&s.name)).fold((0, 0), |(n, p), (_, t)| (n + 1, p + t.len()));
        println!("kept in f16: {n} tensors, {p} parameters ({:.1} %)", 100.0 * p as f64 / w.parameters().max(1) as f64);
    }
    println!("largest change {:.4} of a tensor's largest value (tensor `{}`)", worst.0, worst.1);
    Ok(())
}

/// A reasoner file (world model, value, KDE): every tensor in `dtype`, the kind and header kept.
fn convert_reasoner(a: &ConvertArgs, dtype: Dtype, raw: &[u8]) -> Result<()> {
    for (flag, set, value) in [("--keep-f16", a.keep_f16.is_some(), a.keep_f16.clone().unwrap_or_default()), ("--draw", a.draw != 0, a.draw.to_string())] {
        if set {
            return Err(Error::invalid(flag, value, format!("applies to a decoder's weight file; {} is a reasoner file", a.input)));
        }
    }
    let f = TensorFile::from_bytes_any(raw, &a.input)?;
    let bytes = f.to_bytes(dtype);
    let back = TensorFile::from_bytes(&bytes, &f.kind, &a.out)?;
    std::fs::write(&a.out, &bytes).map_err(|e| Error::Data { file: a.out.clone(), reason: e.to_string() })?;
    let worst = largest_change(f.tensors.iter().zip(&back.tensors).map(|(x, y)| (x.name.as_str(), &x.data[..], &y.data[..])));
    println!("{} ({} file): {} bytes → {}: {} bytes ({:.0} %), {} parameters", a.input, f.kind, raw.len(), a.out, bytes.len(), 100.0 * bytes.len() as f64 / raw.len().max(1) as f64, f.parameters());
    println!("largest change {:.4} of a tensor's largest value (tensor `{}`)", worst.0, worst.1);
    Ok(())
}

/// The largest change of any value over its tensor's largest magnitude, and that tensor's name,
/// over `(name, before, after)` triples.
fn largest_change<'a>(tensors: impl Iterator<Item = (&'a str, &'a [f32], &'a [f32])>) -> (f32, String) {
    tensors
        .map(|(name, x, y)| {
            let top = x.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(f32::MIN_POSITIVE);
            (x.iter().zip(y).fold(0.0f32, |m, (p, q)| m.max((p - q).abs())) / top, name)
        })
        .fold((0.0f32, String::new()), |a, (d, name)| if d > a.0 { (d, name.to_string()) } else { a })
}
