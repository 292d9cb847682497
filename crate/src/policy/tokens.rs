//! The policy's discrete inputs and outputs, before any network: word vocabularies for the
//! instructions and the chains of thought, and the quantisation of actions into bins (OpenVLA's
//! and DeepThinkVLA's action tokens: each dimension clipped to its 1st–99th percentile range from
//! the dataset's statistics and cut into equal-width bins).
//!
//! Words are lowercase runs of letters; every other visible character is a token of its own, so
//! `red cube (left-front).` is `red cube ( left - front ) .`. Decoding joins words with spaces and
//! attaches punctuation the way the CoT templates write it, so `decode(encode(s)) == s` for every
//! instruction and for the think and subtask texts the expert writes (tested; the tags around
//! them are for the model to carry as tokens of their own).

use crate::{Error, Result};

/// Reserved token ids, the same in every vocabulary.
pub const PAD: u32 = 0;
/// Unknown word.
pub const UNK: u32 = 1;
/// Begin of sequence.
pub const BOS: u32 = 2;
/// End of sequence.
pub const EOS: u32 = 3;
const SPECIALS: [&str; 4] = ["<pad>", "<unk>", "<bos>", "<eos>"];
/// The CoT format's tags, each one token in the CoT vocabulary.
pub const COT_TAGS: [&str; 4] = ["<think>", "</think>", "<subtask>", "</subtask>"];

/// Splits `text` into word and punctuation tokens.
pub fn split(text: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let bytes = text.as_bytes();
    let mut i = 0;
    while i < bytes.len() {
        let c = bytes[i];
        if c.is_ascii_whitespace() {
            i += 1;
        } else if c.is_ascii_alphabetic() {
            let j = bytes[i..].iter().position(|b| !b.is_ascii_alphabetic()).map_or(bytes.len(), |k| i + k);
            out.push(&text[i..j]);
            i = j;
        } else {
            let len = text[i..].chars().next().map_or(1, char::len_utf8);
            out.push(&text[i..i + len]);
            i += len;
        }
    }
    out
}

/// A fixed word vocabulary.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Vocab {
    /// Token strings by id; ids 0–3 are the specials.
    pub tokens: Vec<String>,
}

impl Vocab {
    /// The vocabulary of every token in `texts`, sorted (so it does not depend on their order),
    /// after the four specials.
    pub fn from_texts<'a>(texts: impl IntoIterator<Item = &'a str>) -> Self {
        let mut words: Vec<String> = texts.into_iter().flat_map(|t| split(t).into_iter().map(str::to_lowercase)).collect();
        words.sort_unstable();
        words.dedup();
        let mut tokens: Vec<String> = SPECIALS.iter().map(|s| s.to_string()).collect();
        tokens.extend(words);
        Self { tokens }
    }

    /// The vocabulary of the 40 task instructions.
    pub fn instructions() -> Self {
        let tasks = crate::tasks::all_tasks();
        Self::from_texts(tasks.iter().map(|t| t.instruction.as_str()))
    }

    /// The CoT vocabulary: every word of the think and subtask `texts` plus the four tags
    /// [`COT_TAGS`] as tokens of their own.
    pub fn cot<'a>(texts: impl IntoIterator<Item = &'a str>) -> Self {
        let mut v = Self::from_texts(texts);
        v.tokens.extend(COT_TAGS.iter().map(|t| t.to_string()));
        v.tokens[SPECIALS.len()..].sort_unstable();
        v.tokens.dedup();
        v
    }

    /// The id of tag `tag` (one of [`COT_TAGS`]).
    ///
    /// # Panics
    /// If this vocabulary was not made by [`Vocab::cot`].
    pub fn tag(&self, tag: &str) -> u32 {
        let id = self.id(tag);
        assert!(id != UNK && COT_TAGS.contains(&tag), "`{tag}` is not a CoT tag of this vocabulary");
        id
    }

    /// Token ids of a whole chain of thought `<think>T</think><subtask>S</subtask>`: the four tags
    /// as single tokens around the words of T and S. Unknown words are an error naming them.
    pub fn encode_cot(&self, text: &str) -> Result<Vec<u32>> {
        let (think, subtask) = crate::expert::cot::check(text).map_err(|r| Error::invalid("chain of thought", text, r))?;
        let mut ids = vec![self.tag(COT_TAGS[0])];
        ids.extend(self.encode_strict(think)?);
        ids.push(self.tag(COT_TAGS[1]));
        ids.push(self.tag(COT_TAGS[2]));
        ids.extend(self.encode_strict(subtask)?);
        ids.push(self.tag(COT_TAGS[3]));
        Ok(ids)
    }

    /// The text of CoT ids (possibly partial, as it streams): tags written as tags, the words
    /// between them as [`Vocab::decode`] writes them.
    pub fn decode_cot(&self, ids: &[u32]) -> String {
        let mut out = String::new();
        let mut run: Vec<u32> = Vec::new();
        for &id in ids {
            match self.tokens.get(id as usize).map(String::as_str) {
                Some(t) if COT_TAGS.contains(&t) => {
                    out.push_str(&self.decode(&run));
                    run.clear();
                    out.push_str(t);
                }
                _ => run.push(id),
            }
        }
        out.push_str(&self.decode(&run));
        out
    }

    /// Number of tokens, specials included.
    pub fn len(&self) -> usize {
        self.tokens.len()
    }

    /// Whether only the specials are there.
    pub fn is_empty(&self) -> bool {
        self.tokens.len() <= SPECIALS.len()
    }

    /// The id of `word`, or [`UNK`].
    pub fn id(&self, word: &str) -> u32 {
        let w = word.to_lowercase();
        self.tokens[SPECIALS.len()..].binary_search(&w).map_or(UNK, |i| (i + SPECIALS.len()) as u32)
    }

    /// Token ids of `text` (no BOS/EOS).
    pub fn encode(&self, text: &str) -> Vec<u32> {
        split(text).into_iter().map(|w| self.id(w)).collect()
    }

    /// Like [`Vocab::encode`], but an unknown word is an error that names it.
    pub fn encode_strict(&self, text: &str) -> Result<Vec<u32>> {
        split(text)
            .into_iter()
            .map(|w| match self.id(w) {
                UNK => Err(Error::invalid("token", w, format!("not in the vocabulary of {} tokens (text: `{text}`)", self.len()))),
                id => Ok(id),
            })
            .collect()
    }

    /// The text of `ids`: words joined by spaces, punctuation attached as the templates write it
    /// (`(` and `<` open, `)` `,` `.` `>` close, `-` joins); specials are skipped.
    pub fn decode(&self, ids: &[u32]) -> String {
        let mut out = String::new();
        let mut glue = true;
        for &id in ids {
            let Some(t) = self.tokens.get(id as usize) else { continue };
            if (id as usize) < SPECIALS.len() {
                continue;
            }
            let t = t.as_str();
            let attach_left = matches!(t, ")" | "," | "." | "-" | ">" | "/");
            if !out.is_empty() && !glue && !attach_left {
                out.push(' ');
            }
            out.push_str(t);
            glue = matches!(t, "(" | "-" | "<" | "/");
        }
        out
    }
}

/// Quantisation of each action dimension into `bins` equal-width bins over `[low, high]` (values
/// outside are clipped): DeepThinkVLA and OpenVLA use 256 bins over the 1st–99th percentiles.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ActionBins {
    /// Bins per dimension.
    pub bins: usize,
    /// Lower edge per dimension.
    pub low: Vec<f32>,
    /// Upper edge per dimension.
    pub high: Vec<f32>,
}

impl ActionBins {
    /// Bins over the dataset's q01–q99 action range.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn from_stats(stats: &crate::dataset::Stats, bins: usize) -> Result<Self> {
        Self::new(stats.q01.clone(), stats.q99.clone(), bins)
    }

    /// Bins over `[low, high]` per dimension (a dimension whose range is empty or not finite,
    /// such as a gripper that only takes ±1 at those percentiles, gets at least [-1, 1]).
    pub fn new(mut low: Vec<f32>, mut high: Vec<f32>, bins: usize) -> Result<Self> {
        if bins < 2 {
            return Err(Error::invalid("bins", bins, "need at least 2 bins per dimension"));
        }
        if low.len() != high.len() {
            return Err(Error::invalid("action bins", format!("{} lows, {} highs", low.len(), high.len()), "need one low and one high per dimension"));
        }
        for (l, h) in low.iter_mut().zip(high.iter_mut()) {
            if !(l.is_finite() && h.is_finite()) || *h - *l < 1e-3 {
                *l = l.min(-1.0);
                *h = h.max(1.0);
            }
        }
        Ok(Self { bins, low, high })
    }

    /// The bin of value `v` in dimension `d`.
    pub fn bin(&self, d: usize, v: f32) -> u32 {
        let x = self.position(d, v.clamp(self.low[d], self.high[d])).floor() as i64;
        x.clamp(0, self.bins as i64 - 1) as u32
    }

    /// How far value `v` of dimension `d` lies from the nearest edge between two bins, in bins
    /// (0.5 at a bin's centre; the range's ends are no edges: a value beyond them stays in the
    /// end bin).
    pub fn edge_distance(&self, d: usize, v: f32) -> f32 {
        let x = self.position(d, v);
        (x - x.round().clamp(1.0, self.bins as f32 - 1.0)).abs()
    }

    /// Where value `v` of dimension `d` lies on the bin grid, in bins from the range's low end
    /// (bin `b` spans `b..b + 1`).
    pub fn position(&self, d: usize, v: f32) -> f32 {
        (v - self.low[d]) / (self.high[d] - self.low[d]) * self.bins as f32
    }

    /// The centre of bin `b` in dimension `d`.
    pub fn value(&self, d: usize, b: u32) -> f32 {
        let (l, h) = (self.low[d], self.high[d]);
        l + (b.min(self.bins as u32 - 1) as f32 + 0.5) * (h - l) / self.bins as f32
    }

    /// Bins of a whole action.
    pub fn encode(&self, action: &[f32]) -> Vec<u32> {
        action.iter().enumerate().map(|(d, &v)| self.bin(d, v)).collect()
    }

    /// The action of `bins` (bin centres).
    pub fn decode(&self, bins: &[u32]) -> Vec<f32> {
        bins.iter().enumerate().map(|(d, &b)| self.value(d, b)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_instruction_round_trips_through_its_vocabulary() {
        let v = Vocab::instructions();
        for t in crate::tasks::all_tasks() {
            let ids = v.encode_strict(&t.instruction).unwrap();
            assert_eq!(v.decode(&ids), t.instruction);
        }
        assert!(v.len() < 60, "the instructions should need few words, not {}", v.len());
        let e = v.encode_strict("pick up the banana").unwrap_err().to_string();
        assert!(e.contains("banana"), "{e}");
        assert_eq!(v.encode("the banana")[1], UNK);
    }

    #[test]
    fn punctuation_is_tokenised_and_restored() {
        let s = "<think>initial frame. red cube (left-front), plate (centre).</think><subtask>finish</subtask>";
        assert_eq!(split("red cube (left-front)."), vec!["red", "cube", "(", "left", "-", "front", ")", "."]);
        let v = Vocab::from_texts([s]);
        assert!(!v.encode(s).contains(&UNK));
        let inner = "initial frame. red cube (left-front), plate (centre).";
        assert_eq!(v.decode(&v.encode(inner)), inner);
    }

    #[test]
    fn the_experts_think_and_subtask_texts_round_trip() {
        let inst = crate::tasks::find(crate::tasks::Suite::Long, 5).unwrap().instance(0).unwrap();
        let mut scene = crate::scene::Scene::with_layout(inst.layout.clone());
        let mut e = crate::expert::Expert::new(&inst, crate::expert::Mode::Nominal, crate::rng::Rng::new(2));
        let mut texts = Vec::new();
        for _ in 0..inst.max_steps {
            let a = e.act(&scene);
            texts.push(e.cot(&scene));
            scene.step(&a).unwrap();
        }
        let parts: Vec<(String, String)> = texts
            .iter()
            .map(|c| {
                let (t, s) = crate::expert::cot::check(c).unwrap();
                (t.to_string(), s.to_string())
            })
            .collect();
        let v = Vocab::from_texts(parts.iter().flat_map(|(t, s)| [t.as_str(), s.as_str()]));
        for (t, s) in &parts {
            assert_eq!(v.decode(&v.encode_strict(t).unwrap()), *t);
            assert_eq!(v.decode(&v.encode_strict(s).unwrap()), *s);
        }
    }

    #[test]
    fn a_whole_cot_encodes_with_single_token_tags_and_decodes_back() {
        let text = "<think>initial frame. red cube (left-front), plate (centre).</think><subtask>pick up the red cube</subtask>";
        let (t, s) = crate::expert::cot::check(text).unwrap();
        let v = Vocab::cot([t, s]);
        let ids = v.encode_cot(text).unwrap();
        assert_eq!(ids[0], v.tag("<think>"));
        assert_eq!(*ids.last().unwrap(), v.tag("</subtask>"));
        assert_eq!(ids.iter().filter(|&&i| COT_TAGS.iter().any(|t| v.tag(t) == i)).count(), 4);
        assert_eq!(v.decode_cot(&ids), text);
        assert_eq!(v.decode_cot(&ids[..3]), "<think>initial frame");
        assert!(v.encode_cot("<think>a banana</think><subtask>b</subtask>").unwrap_err().to_string().contains("banana"));
        assert!(v.encode_cot("no tags").is_err());
    }

    #[test]
    fn bins_cover_the_range_and_decode_within_half_a_bin() {
        let stats = crate::dataset::Stats {
            mean: vec![0.0; 2],
            std: vec![1.0; 2],
            min: vec![-1.0; 2],
            max: vec![1.0; 2],
            q01: vec![-0.5, 1.0],
            q99: vec![0.5, 1.0],
        };
        let b = ActionBins::from_stats(&stats, 256).unwrap();
        assert!(ActionBins::new(vec![0.0], vec![], 8).is_err());
        assert_eq!((b.low[1], b.high[1]), (-1.0, 1.0), "an empty range widens to [-1, 1]");
        for i in 0..=100 {
            let v = -0.5 + i as f32 / 100.0;
            let back = b.value(0, b.bin(0, v));
            assert!((back - v).abs() <= 0.5 / 256.0 + 1e-6, "{v} -> {back}");
        }
        assert_eq!(b.bin(0, -9.0), 0);
        assert_eq!(b.bin(0, 9.0), 255);
        assert!(ActionBins::from_stats(&stats, 1).is_err());
    }
}
