//! The Language family of the native engine: instruction rewrites from a fixed template bank.
//!
//! A rewrite must never change the goal, so no rule touches an object, a place or a spatial word:
//! they swap the task's verb for a synonym, add a polite or framing prefix, append a clause that asks
//! nothing new ("without touching anything else"), or move "after ..." in front. Severity s applies
//! the first s rule kinds in this order: synonym, politeness, distractor clause, reordering,
//! framing. Each choice among a kind's variants is drawn from the instance's seeded stream.

use super::Rng;

/// Verb phrases LIBERO instructions start with, and goal-preserving replacements.
const SYNONYMS: &[(&str, &[&str])] = &[
    ("pick up", &["grab", "lift", "take"]),
    ("put", &["place", "set"]),
    ("place", &["put", "set"]),
    ("open", &["pull open"]),
    ("close", &["shut", "push closed"]),
    ("turn on", &["switch on"]),
    ("turn off", &["switch off"]),
    ("push", &["shove"]),
    ("stack", &["pile"]),
];

const POLITE: &[&str] = &["please ", "could you ", "kindly "];
const DISTRACTORS: &[&str] = &[", without touching anything else", ", and take your time", ", carefully", ", and then stop"];
const FRAMING: &[&str] = &["your task: ", "robot, ", "here is what to do: "];

fn replace_verb(text: &str, rng: &mut Rng) -> (String, Option<String>) {
    for (verb, options) in SYNONYMS {
        // Only the leading verb and the verb right after " and ": objects are never touched.
        for at in std::iter::once(0).chain(text.match_indices(" and ").map(|(i, _)| i + 5)) {
            let rest = &text[at..];
            if rest.starts_with(verb) && rest[verb.len()..].starts_with(' ') {
                let with = *rng.pick(options);
                let out = format!("{}{with}{}", &text[..at], &rest[verb.len()..]);
                return (out, Some(format!("synonym {verb:?} -> {with:?}")));
            }
        }
    }
    (text.to_string(), None)
}

/// "pick up the X and place it in the Y" -> "after picking up the X, place it in the Y".
fn reorder(text: &str) -> Option<String> {
    // The " and " that starts a second verb phrase ("the plate and the ramekin" does not).
    let at = text.match_indices(" and ").map(|(i, _)| i).find(|&i| {
        let rest = &text[i + 5..];
        ["place ", "put ", "set ", "open ", "close ", "shut ", "turn ", "push ", "switch "].iter().any(|v| rest.starts_with(v))
    })?;
    let (first, second) = (&text[..at], &text[at + 5..]);
    let gerund = |v: &str| -> Option<String> {
        let (verb, rest) = v.split_once(' ')?;
        let g = match verb {
            "pick" => "picking",
            "put" => "putting",
            "open" => "opening",
            "close" => "closing",
            "turn" => "turning",
            "grab" => "grabbing",
            "lift" => "lifting",
            "take" => "taking",
            _ => return None,
        };
        Some(format!("{g} {rest}"))
    };
    Some(format!("after {}, {second}", gerund(first)?))
}

/// The rewritten instruction and the rules applied, in order.
pub fn rewrite(instruction: &str, severity: u8, rng: &mut Rng) -> (String, Vec<String>) {
    let mut text = instruction.trim().to_lowercase();
    let mut rules = Vec::new();
    let s = severity.clamp(1, 5);
    let (t, rule) = replace_verb(&text, rng);
    text = t;
    rules.push(rule.unwrap_or_else(|| "synonym: no known verb".into()));
    if s >= 4 {
        // Reordering reads the original verbs, so it goes before the politeness prefix.
        match reorder(&text) {
            Some(t) => {
                text = t;
                rules.push("reorder: after ..., ...".into());
            }
            None => {
                let d = *rng.pick(DISTRACTORS);
                text.push_str(d);
                rules.push(format!("reorder not applicable; distractor {d:?}"));
            }
        }
    }
    if s >= 2 {
        let p = *rng.pick(POLITE);
        text = format!("{p}{text}");
        rules.push(format!("polite {p:?}"));
    }
    if s >= 3 {
        let d = *rng.pick(DISTRACTORS);
        if !text.ends_with(d) {
            text.push_str(d);
        }
        rules.push(format!("distractor {d:?}"));
    }
    if s >= 5 {
        let f = *rng.pick(FRAMING);
        text = format!("{f}{text}");
        rules.push(format!("framing {f:?}"));
    }
    (text, rules)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TASKS: &[&str] = &[
        "pick up the black bowl between the plate and the ramekin and place it on the plate",
        "open the middle drawer of the cabinet",
        "put the bowl on the stove",
        "turn on the stove",
        "put both the alphabet soup and the tomato sauce in the basket",
        "push the plate to the front of the stove",
    ];

    /// The words that name objects, places and relations: a rewrite keeps every one of them in order.
    fn content_words(s: &str) -> Vec<String> {
        const FUNCTION: &[&str] = &[
            "pick",
            "up",
            "put",
            "place",
            "open",
            "close",
            "turn",
            "push",
            "stack",
            "grab",
            "lift",
            "take",
            "set",
            "shut",
            "pull",
            "switch",
            "shove",
            "pile",
            "after",
            "picking",
            "putting",
            "opening",
            "closing",
            "turning",
            "grabbing",
            "lifting",
            "taking",
            "please",
            "could",
            "you",
            "kindly",
            "without",
            "touching",
            "anything",
            "else",
            "carefully",
            "your",
            "task",
            "robot",
            "here",
            "is",
            "what",
            "to",
            "do",
            "then",
            "stop",
            "time",
            "closed",
            "and",
            "it",
        ];
        s.split(|c: char| !c.is_alphanumeric()).filter(|w| !w.is_empty() && !FUNCTION.contains(w)).map(str::to_string).collect()
    }

    #[test]
    fn rewrites_keep_the_goal_words_and_change_the_text() {
        for task in TASKS {
            for s in 1..=5u8 {
                for seed in 0..4 {
                    let (out, rules) = rewrite(task, s, &mut Rng::for_stream(seed, task));
                    assert_eq!(content_words(&out), content_words(task), "{task:?} s{s} -> {out:?} ({rules:?})");
                    assert!(rules.len() >= s as usize - 1, "{rules:?}");
                    if s >= 2 {
                        assert_ne!(out, *task);
                    }
                }
            }
        }
    }

    #[test]
    fn examples() {
        let (out, _) = rewrite(TASKS[0], 4, &mut Rng::for_stream(1, "x"));
        assert!(out.contains("between the plate and the ramekin, "), "the object phrase stays whole: {out}");
        assert!(out.contains("after ") && out.contains(" it on the plate"), "{out}");
        let (a, _) = rewrite(TASKS[1], 5, &mut Rng::for_stream(7, "y"));
        let (b, _) = rewrite(TASKS[1], 5, &mut Rng::for_stream(7, "y"));
        assert_eq!(a, b, "deterministic for a seed");
    }
}
