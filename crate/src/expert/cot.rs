//! The chain of thought, written by templates from privileged state in DeepThinkVLA's format
//! (appendix A.1 of the paper): `<think>…</think><subtask>…</subtask>`, one paragraph of at most
//! 50 words; every instruction-relevant object tagged with its location in the image, e.g.
//! `red cube (left-front)`; the subtask is the immediate next subgoal with no numerals, or exactly
//! `finish` once the task is done. [`check`] is the schema check every written frame passes.

use super::Expert;
use crate::scene::Scene;
use crate::tasks::{Goal, display_name};

/// Most words in one chain of thought (the paper's prompt: ≤ 50 words).
pub const MAX_WORDS: usize = 50;

/// Where `name` is in the agent-view image: `left`/`right` (−y/+y) and `front`/`back` (toward the
/// camera/robot), from its position relative to the middle of the objects' region; `centre` when
/// neither.
pub fn location(scene: &Scene, name: &str) -> &'static str {
    let Some(b) = scene.body(name) else { return "centre" };
    let p = b.translation();
    let side = if p.y < -0.11 { 1 } else if p.y > 0.01 { 2 } else { 0 };
    let depth = if p.x > 0.50 { 1 } else if p.x < 0.42 { 2 } else { 0 };
    const TAGS: [[&str; 3]; 3] = [["centre", "front", "back"], ["left", "left-front", "left-back"], ["right", "right-front", "right-back"]];
    TAGS[side][depth]
}

/// The objects `goals` name, each once, in order (for a placement: the object, then where it goes).
pub fn relevant(goals: &[Goal]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut add = |n: &str| {
        if !out.iter().any(|o| o == n) {
            out.push(n.to_string());
        }
    };
    for g in goals {
        match g {
            Goal::On { obj, support } => {
                add(obj);
                add(support);
            }
            Goal::In { obj, container } => {
                add(obj);
                add(container);
            }
            Goal::PushedFront { obj, .. } => add(obj),
            Goal::DrawerOpen => add("drawer"),
            Goal::ButtonPressed => add("button"),
        }
    }
    out
}

/// The chain of thought of `expert` for the current tick of `scene`.
pub fn write(expert: &Expert, scene: &Scene) -> String {
    let opening = if scene.tick() == 0 {
        "initial frame.".to_string()
    } else {
        match expert.held() {
            Some("drawer") => "the gripper holds the drawer handle.".to_string(),
            Some(h) => format!("the gripper holds the {}.", display_name(h)),
            None if scene.gripper_closed() => "the gripper is closed.".to_string(),
            None => "the gripper is open.".to_string(),
        }
    };
    let tags: Vec<String> = relevant(expert.goals()).iter().map(|n| format!("{} ({})", display_name(n), location(scene, n))).collect();
    format!("<think>{opening} {}. {}</think><subtask>{}</subtask>", tags.join(", "), expert.reason(), expert.subtask())
}

/// Checks one chain of thought against the schema: the two tags once each, in order, nothing
/// outside them, one line, at most [`MAX_WORDS`] words, no digits in the subtask, and a non-empty
/// subtask. Returns the think and subtask texts.
pub fn check(text: &str) -> Result<(&str, &str), String> {
    if text.contains('\n') {
        return Err("contains a line break".into());
    }
    let rest = text.strip_prefix("<think>").ok_or("does not start with <think>")?;
    let (think, rest) = rest.split_once("</think>").ok_or("no </think>")?;
    let rest = rest.strip_prefix("<subtask>").ok_or("</think> is not followed by <subtask>")?;
    let subtask = rest.strip_suffix("</subtask>").ok_or("does not end with </subtask>")?;
    if think.contains('<') || subtask.contains('<') {
        return Err("a tag is repeated or nested".into());
    }
    if subtask.trim().is_empty() {
        return Err("empty subtask".into());
    }
    if subtask.chars().any(|c| c.is_ascii_digit()) {
        return Err(format!("numerals in the subtask `{subtask}`"));
    }
    let words = think.split_whitespace().count() + subtask.split_whitespace().count();
    if words > MAX_WORDS {
        return Err(format!("{words} words, more than {MAX_WORDS}"));
    }
    Ok((think, subtask))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schema_accepts_the_format_and_names_what_is_wrong() {
        assert!(check("<think>initial frame. red cube (left).</think><subtask>grasp the red cube</subtask>").is_ok());
        assert!(check("<think>a</think><subtask>finish</subtask>").is_ok());
        assert!(check("<think>a</think><subtask>move two cm</subtask>").is_ok());
        assert!(check("<think>a</think><subtask>move 2 cm</subtask>").unwrap_err().contains("numerals"));
        assert!(check("<think>a</think>").unwrap_err().contains("<subtask>"));
        assert!(check("x<think>a</think><subtask>b</subtask>").unwrap_err().contains("start"));
        assert!(check("<think>a</think><subtask></subtask>").unwrap_err().contains("empty"));
        let long = format!("<think>{}</think><subtask>b</subtask>", "w ".repeat(60));
        assert!(check(&long).unwrap_err().contains("words"));
    }
}
