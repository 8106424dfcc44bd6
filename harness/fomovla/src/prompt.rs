//! The prompt: the chat template written out as explicit segments (no template engine), tokenized
//! with HF `tokenizers` from the checkpoint's `tokenizer.json`.

use std::path::Path;

use anyhow::{anyhow, bail, Result};

use super::config::{LayoutConfig, PromptConfig, Segment};
use super::layout::SpecialIds;

pub struct PromptBuilder {
    tokenizer: tokenizers::Tokenizer,
    prompt: PromptConfig,
    layout: LayoutConfig,
    pub ids: SpecialIds,
}

impl PromptBuilder {
    pub fn load(path: &Path, prompt: &PromptConfig, layout: &LayoutConfig) -> Result<Self> {
        let tokenizer = tokenizers::Tokenizer::from_file(path).map_err(|e| anyhow!("cannot load tokenizer {}: {e}", path.display()))?;
        Self::new(tokenizer, prompt, layout)
    }

    pub fn new(tokenizer: tokenizers::Tokenizer, prompt: &PromptConfig, layout: &LayoutConfig) -> Result<Self> {
        let id = |tok: &str| tokenizer.token_to_id(tok).map(i64::from).ok_or_else(|| anyhow!("the tokenizer has no token {tok:?}"));
        let mut missing = Vec::new();
        let mut get = |tok: &str| match id(tok) {
            Ok(i) => i,
            Err(e) => {
                missing.push(e.to_string());
                -1
            }
        };
        let image = get(&prompt.image_token);
        let pad = get(&prompt.pad_token);
        get(&prompt.vision_start_token);
        get(&prompt.vision_end_token);
        let foresight = (layout.num_foresight_tokens > 0).then(|| get(&prompt.foresight_token));
        if !missing.is_empty() {
            bail!("{}", missing.join("; "));
        }
        Ok(PromptBuilder { tokenizer, prompt: prompt.clone(), layout: layout.clone(), ids: SpecialIds { image, foresight, pad } })
    }

    pub fn vocab_size(&self) -> usize {
        self.tokenizer.get_vocab_size(true)
    }

    /// The user turn for one observation: prefix, segments in layout order, suffix.
    pub fn text(&self, instruction: &str, images: usize, tokens_per_image: usize) -> String {
        let p = &self.prompt;
        let mut s = p.prefix.clone();
        for seg in &self.layout.order {
            match seg {
                Segment::Instruction => s.push_str(&p.instruction.replace("{instruction}", instruction)),
                Segment::Image => {
                    for _ in 0..images {
                        s.push_str(&p.vision_start_token);
                        s.push_str(&p.image_token.repeat(tokens_per_image));
                        s.push_str(&p.vision_end_token);
                    }
                }
                Segment::Foresight => s.push_str(&p.foresight_token.repeat(self.layout.num_foresight_tokens)),
            }
        }
        s.push_str(&p.suffix);
        s
    }

    /// Token ids of the prompt. An instruction that itself contains special-token text would
    /// change the sequence's structure: that is refused rather than fed to the model.
    pub fn encode(&self, instruction: &str, images: usize, tokens_per_image: usize) -> Result<Vec<i64>> {
        let text = self.text(instruction, images, tokens_per_image);
        let enc = self.tokenizer.encode(text, true).map_err(|e| anyhow!("cannot tokenize the prompt: {e}"))?;
        let ids: Vec<i64> = enc.get_ids().iter().map(|&i| i64::from(i)).collect();
        let count = |t: i64| ids.iter().filter(|&&x| x == t).count();
        let want_fs = self.layout.num_foresight_tokens;
        if count(self.ids.image) != images * tokens_per_image || self.ids.foresight.is_some_and(|f| count(f) != want_fs) {
            bail!("the instruction {instruction:?} contains special-token text (image or foresight placeholders)");
        }
        Ok(ids)
    }
}
