//! `fomo-eval policy probe SPEC`: connect to a policy (usually a policy server), send it synthetic
//! LIBERO-shaped observations and report the round-trip latency per request.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};

use crate::image::Image;
use crate::policies::{self, PolicyOptions};
use crate::policy::{EpisodeKey, Observation, Policy, PolicySpec};

#[derive(Clone)]
pub struct ProbeArgs {
    pub spec: policies::PolicyRef,
    pub requests: usize,
    pub batch: usize,
    pub options_config: Option<std::path::PathBuf>,
    pub connect_timeout: Duration,
    pub request_timeout: Duration,
    pub device: Option<fomo_core::compute::Device>,
    pub dtype: Option<fomo_core::compute::Dtype>,
    pub log_stages: bool,
}

fn options(args: &ProbeArgs) -> PolicyOptions<'_> {
    PolicyOptions {
        workers: args.batch,
        config: args.options_config.as_deref(),
        connect_timeout: args.connect_timeout,
        request_timeout: args.request_timeout,
        device: args.device,
        dtype: args.dtype,
        log_stages: args.log_stages,
    }
}

/// `n` LIBERO-shaped observations of distinct episodes for the policy's cameras and image size.
fn synthetic_batch(spec: &PolicySpec, n: usize) -> Vec<Observation> {
    let [h, w] = spec.image_size;
    (0..n)
        .map(|i| {
            // A gradient so compression (if any) has work to do.
            let data: Vec<u8> = (0..(h * w * 3) as usize).map(|k| ((k + 37 * i) % 251) as u8).collect();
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
        .collect()
}

/// Milliseconds per call, sorted.
/// `visuals`: time `act_with_visuals` (what a recorded episode calls) instead of `act`.
fn time_calls(policy: &dyn Policy, batch: &[Observation], calls: usize, visuals: bool) -> Result<Vec<f64>> {
    let mut times = Vec::with_capacity(calls);
    for _ in 0..calls {
        let start = Instant::now();
        let results: Vec<Result<()>> = if visuals {
            policy.act_with_visuals(batch).into_iter().map(|r| r.map(drop)).collect()
        } else {
            policy.act(batch).into_iter().map(|r| r.map(drop)).collect()
        };
        for r in results {
            r.map_err(|e| anyhow!("request failed: {e:#}"))?;
        }
        times.push(start.elapsed().as_secs_f64() * 1000.0);
    }
    times.sort_by(f64::total_cmp);
    Ok(times)
}

fn pct(times: &[f64], p: f64) -> f64 {
    times[((times.len() - 1) as f64 * p).round() as usize]
}

pub fn run(args: &ProbeArgs) -> Result<()> {
    let policy = policies::from_ref(&args.spec, &options(args)).map_err(crate::BadInput::from)?;
    let spec = policy.spec().clone();
    println!("policy: {}", spec.name);
    println!("details: {}", policy.describe());
    let [h, w] = spec.image_size;
    let batch = synthetic_batch(&spec, args.batch);
    let times = time_calls(policy.as_ref(), &batch, args.requests, false)?;
    println!(
        "{} requests of batch {}: p50 {:.2} ms, p90 {:.2} ms, max {:.2} ms (images {}x{}, {} cameras)",
        times.len(),
        args.batch,
        pct(&times, 0.5),
        pct(&times, 0.9),
        times[times.len() - 1],
        h,
        w,
        spec.cameras.len()
    );
    Ok(())
}

/// The threads of this process's libtorch (what an in-process model computes with).
#[cfg(feature = "native")]
fn torch_threads() -> String {
    tch::get_num_threads().to_string()
}

#[cfg(not(feature = "native"))]
fn torch_threads() -> String {
    "none (built without the native feature)".into()
}

/// `fomo-eval policy bench`: latency and throughput per batch size, and the gain of one batched
/// call over as many single calls.
/// `stages`: also print each stage's p50 per batch size (in-process models).
pub fn bench(args: &ProbeArgs, batches: &[usize], warmup: usize, visuals: bool, stages: bool) -> Result<()> {
    let largest = batches.iter().copied().max().unwrap_or(1);
    let args = ProbeArgs { batch: largest, log_stages: stages, ..args.clone() };
    let policy = policies::from_ref(&args.spec, &options(&args)).map_err(crate::BadInput::from)?;
    let spec = policy.spec().clone();
    println!("policy: {}", spec.name);
    println!("details: {}", policy.describe());
    println!(
        "torch threads: {}, {} calls per batch size after {warmup} warm-up calls{}",
        torch_threads(),
        args.requests,
        if visuals { ", with the visual outputs (as in a recorded episode)" } else { "" }
    );
    println!("{:>6} {:>12} {:>12} {:>16}", "batch", "p50 ms", "p90 ms", "observations/s");
    let mut p50 = BTreeMap::new();
    let mut timed_stages = false;
    for &b in batches {
        let obs = synthetic_batch(&spec, b);
        time_calls(policy.as_ref(), &obs, warmup, visuals)?;
        policy.take_stage_times();
        let times = time_calls(policy.as_ref(), &obs, args.requests, visuals)?;
        let m = pct(&times, 0.5);
        p50.insert(b, m);
        println!("{b:>6} {m:>12.2} {:>12.2} {:>16.1}", pct(&times, 0.9), b as f64 * 1000.0 / m);
        let calls = policy.take_stage_times();
        if let Some(first) = calls.first() {
            timed_stages = true;
            let line: Vec<String> = (0..first.len())
                .map(|k| {
                    let mut t: Vec<f64> = calls.iter().map(|c| c[k].1).collect();
                    t.sort_by(f64::total_cmp);
                    format!("{} {:.2}", first[k].0, pct(&t, 0.5))
                })
                .collect();
            println!("{:>6}   p50 ms per stage: {}", "", line.join(", "));
        }
    }
    if stages && !timed_stages {
        println!("({} does not time its stages; --stages applies to in-process models)", spec.name);
    }
    if let (Some(&one), Some(&big)) = (p50.get(&1), p50.get(&largest)) {
        if largest > 1 {
            println!("batch {largest} vs {largest} single calls: {:.2}x throughput", largest as f64 * one / big);
        }
    }
    Ok(())
}
