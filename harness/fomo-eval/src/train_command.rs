//! `fomo-eval policy train`: the options checked, the trainer run (harness/fomovla/src/train), and
//! its events shown: a bar with the loss and the ETA on a terminal, a line per save otherwise.

use std::io::IsTerminal;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use anyhow::bail;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::fomovla::train::{self, Event, Init, TrainOptions, TrainRequest};
use crate::BadInput;

fn check(options: &TrainOptions) -> anyhow::Result<()> {
    let o = &options.optimizer;
    if !(o.lr.is_finite() && o.lr > 0.0 && o.lr < 1.0) {
        bail!("--lr must be in (0, 1), got {}", o.lr);
    }
    if !(o.weight_decay.is_finite() && (0.0..1.0).contains(&o.weight_decay)) {
        bail!("--weight-decay must be in [0, 1), got {}", o.weight_decay);
    }
    if !(options.clip_grad_norm.is_finite() && options.clip_grad_norm > 0.0) {
        bail!("--clip-grad-norm must be positive, got {}", options.clip_grad_norm);
    }
    if let Some(f) = &options.foresight {
        if !(f.weight.is_finite() && f.weight > 0.0) {
            bail!("--foresight takes a positive weight (the paper's: 0.1), got {}", f.weight);
        }
        if !(0.0..1.0).contains(&f.momentum) {
            bail!("--foresight-momentum must be in [0, 1), got {}", f.momentum);
        }
    }
    if options.warmup >= options.steps {
        bail!("--warmup ({}) must be below --steps ({})", options.warmup, options.steps);
    }
    Ok(())
}

fn init_of(path: &Path) -> anyhow::Result<Init> {
    if path.is_dir() {
        Ok(Init::Checkpoint(path.to_path_buf()))
    } else if path.is_file() && path.extension().is_some_and(|e| e == "json") {
        Ok(Init::Config(path.to_path_buf()))
    } else {
        bail!("--init {}: neither a config .json nor a checkpoint directory", path.display())
    }
}

pub fn run(
    data: &[PathBuf],
    init: &Path,
    out: &Path,
    options: TrainOptions,
    save_every: u64,
    resume: bool,
    device: fomo_core::compute::Device,
) -> anyhow::Result<()> {
    check(&options).map_err(BadInput::from)?;
    let req = TrainRequest {
        data,
        init: init_of(init).map_err(BadInput::from)?,
        out,
        options,
        save_every,
        resume,
        device: crate::fomovla::policy::tch_device(device).map_err(BadInput::from)?,
    };
    let tty = std::io::stderr().is_terminal();
    let bar = ProgressBar::with_draw_target(
        Some(req.options.steps),
        if tty { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() },
    );
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} steps  eta {eta}  {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    // A hidden bar prints nothing, not even its println: logs get plain lines.
    let say = |line: String| if tty { bar.println(line) } else { eprintln!("{line}") };
    let mut started = false;
    let mut last_loss = f64::NAN;
    let mut on_event = |e: Event| {
        match e {
            Event::Started { from_step, steps, demos, samples } => {
                started = true;
                bar.set_position(from_step);
                let from = if from_step > 0 { format!(", resuming at step {from_step}") } else { String::new() };
                say(format!("training on {demos} demonstrations ({samples} samples) for {steps} steps{from}"));
            }
            Event::Step(l) => {
                last_loss = l.loss;
                bar.set_position(l.step);
                let foresight = l.loss_foresight.map_or(String::new(), |f| format!(" (foresight {f:.4})"));
                bar.set_message(format!("loss {:.4}{foresight}  lr {:.2e}", l.loss, l.lr));
            }
            Event::Saved { step } => {
                say(format!("step {step}: loss {last_loss:.4}; saved {}", out.display()));
            }
        }
        ControlFlow::Continue(())
    };
    let result = train::train(&req, &mut on_event);
    bar.finish_and_clear();
    match result {
        // Nothing was computed yet: the data, the init or the resume was refused.
        Err(e) if !started => Err(BadInput(e).into()),
        Err(e) => Err(e),
        Ok(steps) => {
            let last = steps.last().map_or(String::from("nothing left to train"), |l| format!("final loss {:.4}", l.loss));
            println!("trained {} steps ({last}); checkpoint: {}", steps.len(), out.display());
            println!("log: {}  curve: {}", out.join("train/log.jsonl").display(), out.join("train/loss.svg").display());
            println!("try: fomo-eval run libero-object --policy fomovla:{} --trials 1", out.display());
            Ok(())
        }
    }
}
