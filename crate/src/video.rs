//! Rollout videos as PNG sequences: each frame is the agent view at 320×240 with a text band
//! below it holding the instruction, the subtask and the chain of thought (a 5×7 bitmap font), so
//! that a reader sees what the policy was told and what it thought. PNG is written here (zlib by
//! miniz_oxide, CRC-32 by hand): no image crate.

use crate::eval::{self, Policy, Report};
use crate::observe::Renderer;
use crate::scene::{Perturbation, Scene};
use crate::tasks;
use crate::{Error, Result};
use std::path::Path;

/// Frame width, pixels.
pub const WIDTH: usize = 320;
/// Height of the rendered view, pixels.
pub const VIEW_HEIGHT: usize = 240;
/// Lines of text under the view.
const TEXT_LINES: usize = 10;
const LINE_H: usize = 9;
/// Frame height, pixels.
pub const HEIGHT: usize = VIEW_HEIGHT + TEXT_LINES * LINE_H + 6;

/// 5×7 glyphs, one byte per column, bit 0 at the top (the classic HD44780-style font).
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_lowercase() {
        ' ' => [0x00, 0x00, 0x00, 0x00, 0x00],
        '!' => [0x00, 0x00, 0x5F, 0x00, 0x00],
        '(' => [0x00, 0x1C, 0x22, 0x41, 0x00],
        ')' => [0x00, 0x41, 0x22, 0x1C, 0x00],
        ',' => [0x00, 0x50, 0x30, 0x00, 0x00],
        '-' => [0x08, 0x08, 0x08, 0x08, 0x08],
        '.' => [0x00, 0x60, 0x60, 0x00, 0x00],
        '/' => [0x20, 0x10, 0x08, 0x04, 0x02],
        '0' => [0x3E, 0x51, 0x49, 0x45, 0x3E],
        '1' => [0x00, 0x42, 0x7F, 0x40, 0x00],
        '2' => [0x42, 0x61, 0x51, 0x49, 0x46],
        '3' => [0x21, 0x41, 0x45, 0x4B, 0x31],
        '4' => [0x18, 0x14, 0x12, 0x7F, 0x10],
        '5' => [0x27, 0x45, 0x45, 0x45, 0x39],
        '6' => [0x3C, 0x4A, 0x49, 0x49, 0x30],
        '7' => [0x01, 0x71, 0x09, 0x05, 0x03],
        '8' => [0x36, 0x49, 0x49, 0x49, 0x36],
        '9' => [0x06, 0x49, 0x49, 0x29, 0x1E],
        ':' => [0x00, 0x36, 0x36, 0x00, 0x00],
        '<' => [0x08, 0x14, 0x22, 0x41, 0x00],
        '=' => [0x14, 0x14, 0x14, 0x14, 0x14],
        '>' => [0x00, 0x41, 0x22, 0x14, 0x08],
        '\'' => [0x00, 0x05, 0x03, 0x00, 0x00],
        '_' => [0x40, 0x40, 0x40, 0x40, 0x40],
        '%' => [0x23, 0x13, 0x08, 0x64, 0x62],
        'a' => [0x20, 0x54, 0x54, 0x54, 0x78],
        'b' => [0x7F, 0x48, 0x44, 0x44, 0x38],
        'c' => [0x38, 0x44, 0x44, 0x44, 0x20],
        'd' => [0x38, 0x44, 0x44, 0x48, 0x7F],
        'e' => [0x38, 0x54, 0x54, 0x54, 0x18],
        'f' => [0x08, 0x7E, 0x09, 0x01, 0x02],
        'g' => [0x0C, 0x52, 0x52, 0x52, 0x3E],
        'h' => [0x7F, 0x08, 0x04, 0x04, 0x78],
        'i' => [0x00, 0x44, 0x7D, 0x40, 0x00],
        'j' => [0x20, 0x40, 0x44, 0x3D, 0x00],
        'k' => [0x7F, 0x10, 0x28, 0x44, 0x00],
        'l' => [0x00, 0x41, 0x7F, 0x40, 0x00],
        'm' => [0x7C, 0x04, 0x18, 0x04, 0x78],
        'n' => [0x7C, 0x08, 0x04, 0x04, 0x78],
        'o' => [0x38, 0x44, 0x44, 0x44, 0x38],
        'p' => [0x7C, 0x14, 0x14, 0x14, 0x08],
        'q' => [0x08, 0x14, 0x14, 0x18, 0x7C],
        'r' => [0x7C, 0x08, 0x04, 0x04, 0x08],
        's' => [0x48, 0x54, 0x54, 0x54, 0x20],
        't' => [0x04, 0x3F, 0x44, 0x40, 0x20],
        'u' => [0x3C, 0x40, 0x40, 0x20, 0x7C],
        'v' => [0x1C, 0x20, 0x40, 0x20, 0x1C],
        'w' => [0x3C, 0x40, 0x30, 0x40, 0x3C],
        'x' => [0x44, 0x28, 0x10, 0x28, 0x44],
        'y' => [0x0C, 0x50, 0x50, 0x50, 0x3C],
        'z' => [0x44, 0x64, 0x54, 0x4C, 0x44],
        _ => [0x02, 0x01, 0x51, 0x09, 0x06],
    }
}

/// An RGB canvas.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// RGB bytes, row-major.
    pub rgb: Vec<u8>,
}

impl Frame {
    /// A canvas filled with `colour`.
    pub fn new(width: usize, height: usize, colour: [u8; 3]) -> Self {
        Self { width, height, rgb: colour.iter().copied().cycle().take(width * height * 3).collect() }
    }

    /// Draws `text` with its top-left at (x, y); characters past the right edge are dropped.
    pub fn text(&mut self, x: usize, y: usize, text: &str, colour: [u8; 3]) {
        for (i, c) in text.chars().enumerate() {
            let x0 = x + i * 6;
            if x0 + 5 > self.width {
                break;
            }
            for (col, bits) in glyph(c).iter().enumerate() {
                for row in 0..7 {
                    if bits >> row & 1 == 1 && y + row < self.height {
                        let o = ((y + row) * self.width + x0 + col) * 3;
                        self.rgb[o..o + 3].copy_from_slice(&colour);
                    }
                }
            }
        }
    }

    /// The PNG file's bytes (8-bit RGB, no interlace, filter 0 on every row).
    pub fn png(&self) -> Vec<u8> {
        let mut raw = Vec::with_capacity((self.width * 3 + 1) * self.height);
        for row in self.rgb.chunks(self.width * 3) {
            raw.push(0);
            raw.extend_from_slice(row);
        }
        let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = Vec::new();
        ihdr.extend_from_slice(&(self.width as u32).to_be_bytes());
        ihdr.extend_from_slice(&(self.height as u32).to_be_bytes());
        ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
        chunk(&mut out, b"IHDR", &ihdr);
        chunk(&mut out, b"IDAT", &miniz_oxide::deflate::compress_to_vec_zlib(&raw, 6));
        chunk(&mut out, b"IEND", &[]);
        out
    }
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let mut c = Crc32::new();
    c.update(kind);
    c.update(data);
    out.extend_from_slice(&c.value().to_be_bytes());
}

/// CRC-32 (IEEE, reflected, as PNG uses).
struct Crc32(u32);

impl Crc32 {
    fn new() -> Self {
        Self(0xFFFF_FFFF)
    }
    fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u32::from(b);
            for _ in 0..8 {
                self.0 = if self.0 & 1 == 1 { (self.0 >> 1) ^ 0xEDB8_8320 } else { self.0 >> 1 };
            }
        }
    }
    fn value(&self) -> u32 {
        !self.0
    }
}

/// Wraps `text` into lines of at most `width` characters, at spaces.
pub fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        if !line.is_empty() && line.len() + 1 + word.len() > width {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// Side of the wrist-camera inset in the top right corner of a frame, pixels.
pub const WRIST_INSET: usize = 96;

/// One video frame: the scene seen by `renderer`, the wrist camera's view (`wrist`, a
/// [`Renderer::wrist`] of [`WRIST_INSET`] px) inset in the top right corner, and the text band.
pub fn compose(renderer: &mut Renderer, wrist: &mut Renderer, scene: &Scene, instruction: &str, cot: Option<&str>, caption: &str) -> Frame {
    let view = renderer.render(scene);
    let mut f = Frame::new(WIDTH, HEIGHT, [24, 26, 32]);
    for y in 0..VIEW_HEIGHT.min(view.height as usize) {
        let src = &view.rgb[y * view.width as usize * 3..(y * view.width as usize + WIDTH.min(view.width as usize)) * 3];
        f.rgb[y * WIDTH * 3..y * WIDTH * 3 + src.len()].copy_from_slice(src);
    }
    let inset = wrist.render(scene);
    let (iw, ih) = ((inset.width as usize).min(WIDTH), (inset.height as usize).min(VIEW_HEIGHT));
    for y in 0..ih {
        let dst = (y * WIDTH + WIDTH - iw) * 3;
        f.rgb[dst..dst + iw * 3].copy_from_slice(&inset.rgb[y * inset.width as usize * 3..(y * inset.width as usize + iw) * 3]);
    }
    // Its frame: the left and bottom edges, one pixel, white.
    for y in 0..ih.min(VIEW_HEIGHT - 1) + 1 {
        let i = (y * WIDTH + WIDTH - iw - 1) * 3;
        f.rgb[i..i + 3].copy_from_slice(&[255, 255, 255]);
    }
    for x in WIDTH - iw - 1..WIDTH {
        let i = (ih * WIDTH + x) * 3;
        f.rgb[i..i + 3].copy_from_slice(&[255, 255, 255]);
    }
    let cols = WIDTH / 6 - 1;
    let mut lines = vec![(caption.to_string(), [150, 160, 175])];
    lines.extend(wrap(instruction, cols).into_iter().map(|l| (l, [255, 255, 255])));
    if let Some(Ok((think, subtask))) = cot.map(crate::expert::cot::check) {
        lines.extend(wrap(&format!("subtask: {subtask}"), cols).into_iter().map(|l| (l, [250, 204, 21])));
        lines.extend(wrap(&format!("think: {think}"), cols).into_iter().map(|l| (l, [190, 200, 215])));
    }
    for (i, (l, colour)) in lines.iter().take(TEXT_LINES).enumerate() {
        f.text(3, VIEW_HEIGHT + 3 + i * LINE_H, l, *colour);
    }
    f
}

/// Re-runs the first `per_task` episodes of each task of `report` with fresh policies from `make`
/// and writes their frames under `dir/<suite>_<task>_init<k>/frame_NNNN.png`. Each replay must end
/// with the report's trajectory hash (the run is deterministic), else an error says so.
/// Returns the number of episodes written.
pub fn write_report_videos(
    report: &Report,
    make: &dyn Fn() -> Result<Box<dyn Policy>>,
    perturbation: Perturbation,
    per_task: usize,
    dir: &Path,
) -> Result<usize> {
    let mut written = 0;
    let mut seen: Vec<(tasks::Suite, usize, usize)> = Vec::new();
    for e in &report.per_episode {
        let count = seen.iter().filter(|(s, t, _)| *s == e.suite && *t == e.task).count();
        if count >= per_task {
            continue;
        }
        seen.push((e.suite, e.task, e.init));
        let inst = tasks::find(e.suite, e.task)?.any_instance(e.init)?;
        let sub = dir.join(format!("{}_{}_init{:02}", e.suite.name(), e.task, e.init));
        std::fs::create_dir_all(&sub).map_err(|err| Error::Data { file: sub.display().to_string(), reason: format!("cannot create: {err}") })?;
        let mut policy = make()?;
        let mut renderer = Renderer::new(WIDTH as u32, VIEW_HEIGHT as u32);
        renderer.camera_mut().eye.y += perturbation.camera_shift;
        let mut wrist = Renderer::wrist(WRIST_INSET as u32);
        let mut failure: Option<Error> = None;
        let mut n = 0usize;
        let r = eval::run_episode(&inst, policy.as_mut(), perturbation, e.seed, &mut |v| {
            if failure.is_some() {
                return;
            }
            let caption = format!("{} {} init {} tick {}{}", e.suite.name(), e.task, e.init, v.scene.tick(), if v.success { " success" } else { "" });
            let frame = compose(&mut renderer, &mut wrist, v.scene, &inst.instruction, v.cot, &caption);
            let path = sub.join(format!("frame_{n:04}.png"));
            if let Err(err) = std::fs::write(&path, frame.png()) {
                failure = Some(Error::Data { file: path.display().to_string(), reason: format!("cannot write: {err}") });
            }
            n += 1;
        });
        if let Some(err) = failure {
            return Err(err);
        }
        if r.hash != e.hash {
            return Err(Error::invalid("video", sub.display(), format!("the replay ended with hash {} but the evaluation with {}: the run is not deterministic", r.hash, e.hash)));
        }
        written += 1;
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_the_reference_value() {
        // CRC-32 of "123456789" is 0xCBF43926 (the standard check value).
        let mut c = Crc32::new();
        c.update(b"123456789");
        assert_eq!(c.value(), 0xCBF4_3926);
    }

    #[test]
    fn png_has_the_signature_and_inflates_to_the_rows() {
        let mut f = Frame::new(12, 9, [10, 20, 30]);
        f.text(0, 1, "ab", [255, 255, 255]);
        assert!(f.rgb.chunks(3).any(|p| p == [255, 255, 255]), "text should draw pixels");
        let png = f.png();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(&png[12..16], b"IHDR");
        let idat_len = u32::from_be_bytes(png[33..37].try_into().unwrap()) as usize;
        assert_eq!(&png[37..41], b"IDAT");
        let raw = miniz_oxide::inflate::decompress_to_vec_zlib(&png[41..41 + idat_len]).unwrap();
        assert_eq!(raw.len(), (12 * 3 + 1) * 9);
        assert_eq!(&raw[1..4], &[10, 20, 30]);
    }

    #[test]
    fn text_wraps_at_spaces() {
        assert_eq!(wrap("put the red cube on the plate", 12), vec!["put the red", "cube on the", "plate"]);
        assert!(wrap("", 10).is_empty());
    }
}
