//! `fomo-eval policy probe SPEC`: connect to a policy (usually a policy server), send it synthetic
//! LIBERO-shaped observations and report the round-trip latency per request.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};

use crate::image::Image;
use crate::policy::{self, EpisodeKey, Observation, PolicyOptions};

pub struct ProbeArgs {
    pub spec: String,
    pub requests: usize,
    pub batch: usize,
    pub options_config: Option<std::path::PathBuf>,
    pub connect_timeout: Duration,
    pub request_timeout: Duration,
}

pub fn run(args: &ProbeArgs) -> Result<()> {
    let opts = PolicyOptions {
        workers: args.batch,
        config: args.options_config.as_deref(),
        connect_timeout: args.connect_timeout,
        request_timeout: args.request_timeout,
    };
    let policy = policy::from_spec(&args.spec, &opts).map_err(crate::BadInput::from)?;
    let spec = policy.spec().clone();
    println!("policy: {}", spec.name);
    println!("details: {}", policy.describe());
    let [h, w] = spec.image_size;
    let batch: Vec<Observation> = (0..args.batch)
        .map(|i| {
            // A mid-grey frame with a gradient so compression (if any) has work to do.
            let data: Vec<u8> = (0..(h * w * 3) as usize).map(|k| (k % 251) as u8).collect();
            let images: BTreeMap<String, Image> =
                spec.cameras.iter().map(|c| (c.clone(), Image::from_bytes(h as usize, w as usize, data.clone()))).collect();
            let proprio = BTreeMap::from([
                ("robot0_eef_pos".to_string(), vec![-0.2, 0.0, 1.2]),
                ("robot0_eef_quat".to_string(), vec![1.0, 0.0, 0.0, 0.0]),
                ("robot0_gripper_qpos".to_string(), vec![0.04, -0.04]),
                ("robot0_joint_pos".to_string(), vec![0.0; 7]),
            ]);
            Observation {
                episode: EpisodeKey { suite: "probe".into(), task_index: 0, trial: i as u32, init_state_index: 0, seed: 0 },
                step: 0,
                instruction: "pick up the black bowl and place it on the plate".into(),
                images,
                proprio,
            }
        })
        .collect();
    let mut times = Vec::with_capacity(args.requests);
    for _ in 0..args.requests {
        let start = Instant::now();
        for r in policy.act(&batch) {
            r.map_err(|e| anyhow!("request failed: {e:#}"))?;
        }
        times.push(start.elapsed().as_secs_f64() * 1000.0);
    }
    times.sort_by(f64::total_cmp);
    let pct = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
    println!(
        "{} requests of batch {}: p50 {:.2} ms, p90 {:.2} ms, max {:.2} ms (images {}x{}, {} cameras)",
        times.len(),
        args.batch,
        pct(0.5),
        pct(0.9),
        times[times.len() - 1],
        h,
        w,
        spec.cameras.len()
    );
    Ok(())
}
