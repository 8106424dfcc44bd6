//! `--record mcap,rerun,video` end to end: real episodes recorded by the real binary, read back by
//! the reference readers: Python's MCAP reader with CRC validation and Foxglove's protobuf schema
//! (tests/support/check_mcap.py), `rerun rrd verify` / `rerun rrd print` from the matching
//! rerun-sdk (.venv-rerun), and ffprobe.

mod common;

use std::time::Duration;

use common::*;

const MIN: Duration = Duration::from_secs(60);

/// Rows per entity path of an .rrd file, from `rerun rrd print -v` (after `rerun rrd verify` passed).
fn rrd_rows(file: &std::path::Path) -> std::collections::BTreeMap<String, u64> {
    let rerun = repo().join(".venv-rerun/bin/rerun");
    let o =
        std::process::Command::new(&rerun).args(["rrd", "verify"]).arg(file).output().expect("rerun from .venv-rerun (scripts/setup.sh)");
    assert!(o.status.success(), "rerun rrd verify: {}", text(&o));
    let o = std::process::Command::new(&rerun).args(["rrd", "print", "-v"]).arg(file).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let mut rows = std::collections::BTreeMap::new();
    for line in String::from_utf8_lossy(&o.stdout).lines().filter(|l| l.starts_with("Chunk(")) {
        // Chunk(ID) with N rows (SIZE) - /entity - data columns: [...]
        let n: u64 = line.split(" with ").nth(1).and_then(|r| r.split(' ').next()).and_then(|n| n.parse().ok()).unwrap();
        let entity = line.split(" - ").nth(1).unwrap().to_string();
        *rows.entry(entity).or_default() += n;
    }
    rows
}

#[test]
fn recordings_are_valid_mcap_with_foxglove_images_and_only_the_chosen_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let o = run(
        &[
            "run",
            "libero-goal",
            "--tasks",
            "0",
            "--trials",
            "2",
            "--max-steps",
            "12",
            "--policy",
            "random:2",
            "--record",
            "mcap,rerun,video",
            "--record-episodes",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
        5 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let dir = out.join("recordings/libero_goal");
    let mut files: Vec<String> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    files.sort();
    assert_eq!(
        files,
        vec!["task00_trial00.mcap", "task00_trial00.mp4", "task00_trial00.rrd"],
        "--record-episodes 1 records the first trial of each task only"
    );
    // The .rrd: both cameras at each of the 2 policy calls, 12 actions per dimension on the step
    // timeline, the proprio state, and the instruction and outcome events.
    let rows = rrd_rows(&dir.join("task00_trial00.rrd"));
    assert_eq!(rows.get("/camera/agentview"), Some(&2), "{rows:?}");
    assert_eq!(rows.get("/camera/robot0_eye_in_hand"), Some(&2), "{rows:?}");
    assert_eq!(rows.get("/action/6"), Some(&12), "{rows:?}");
    assert_eq!(rows.get("/state/robot0_eef_pos/2"), Some(&2), "{rows:?}");
    assert!(rows.get("/events").copied().unwrap_or(0) >= 2, "{rows:?}");
    // The MP4: H.264 in yuv420p, both 224x224 cameras side by side, one frame per policy call.
    let probe = std::process::Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-count_frames",
            "-select_streams",
            "v:0",
            "-show_entries",
            "stream=codec_name,pix_fmt,width,height,nb_read_frames",
            "-of",
            "json",
        ])
        .arg(dir.join("task00_trial00.mp4"))
        .output()
        .unwrap();
    assert!(probe.status.success(), "{}", text(&probe));
    let stream = &serde_json::from_slice::<serde_json::Value>(&probe.stdout).unwrap()["streams"][0];
    assert_eq!(stream["codec_name"], "h264", "{stream}");
    assert_eq!(stream["pix_fmt"], "yuv420p");
    assert_eq!((stream["width"].as_u64(), stream["height"].as_u64()), (Some(448), Some(224)));
    assert_eq!(stream["nb_read_frames"], "2");
    let summary = mcap_summary(&dir.join("task00_trial00.mcap"));
    assert_eq!(
        summary["schemas"],
        serde_json::json!([
            "fomo.Action:jsonschema",
            "fomo.EpisodeEvent:jsonschema",
            "fomo.State:jsonschema",
            "foxglove.RawImage:protobuf"
        ])
    );
    assert_eq!(summary["chunk_compressions"], serde_json::json!(["zstd"]), "{summary}");
    // random:2 runs 8-action chunks: 12 steps = 2 policy calls, 12 executed actions; both cameras.
    assert_eq!(summary["topics"]["/camera/agentview"], 2, "{summary}");
    assert_eq!(summary["topics"]["/camera/robot0_eye_in_hand"], 2, "{summary}");
    assert_eq!(summary["actions"], 12);
    let img = &summary["images"][1];
    assert_eq!(
        (img[1].as_u64(), img[2].as_u64(), img[3].as_str(), img[4].as_u64()),
        (Some(224), Some(224), Some("rgb8"), Some(224 * 224 * 3))
    );
    let rec = &episodes(&out)[0];
    let meta = &summary["metadata"]["episode"];
    assert_eq!(meta["outcome"], rec["outcome"]);
    assert_eq!(meta["instruction"], rec["instruction"]);
    assert_eq!(meta["steps"], rec["steps"].to_string());
    assert_eq!(summary["events"][1]["event"], "outcome");

    // The HTML report links the recorded episode.
    let o = run(&["report", out.to_str().unwrap(), "--format", "html"], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let html = std::fs::read_to_string(out.join("report/report.html")).unwrap();
    assert!(html.contains("Recorded episodes") && html.contains("task00_trial00.mcap\">"), "no link to the recording");

    // A partial file left by a killed run is removed when the run resumes.
    let stale = dir.join("task00_trial01.mcap.partial");
    std::fs::write(&stale, b"MCAP half-written").unwrap();
    let o = run(&["run", "--resume", out.to_str().unwrap()], 2 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    assert!(!stale.exists(), "stale partial recording kept");

    let o = run(&["run", "libero-goal", "--record", "hologram", "--out", tmp.path().join("v").to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("unknown recording format \"hologram\" (mcap, mcap:jpeg, rerun, video)"), "{}", text(&o));
}

/// `--record mcap:jpeg`: the cameras as `foxglove.CompressedImage` JPEG frames that Pillow (its
/// libjpeg-turbo) decodes to exactly the pixels of fomo-eval's own libjpeg model.
#[test]
fn mcap_images_can_be_jpeg_frames_that_libjpeg_decodes_as_modelled() {
    use fomo_core::image::Image;
    use fomo_core::jpeg::{self, Idct, Settings};
    let tmp = tempfile::tempdir().unwrap();
    for (h, w, quality) in [(224usize, 224usize, 90u8), (37, 50, 95)] {
        let img = Image::from_bytes(h, w, (0..h * w * 3).map(|i| ((i * 7919 % 65521) ^ (i / 97)) as u8).collect());
        let file = tmp.path().join(format!("{h}x{w}.jpg"));
        std::fs::write(&file, jpeg::encode(&img, quality, true)).unwrap();
        let o = std::process::Command::new(python())
            .args(["-c", "import sys; from PIL import Image; sys.stdout.buffer.write(Image.open(sys.argv[1]).convert('RGB').tobytes())"])
            .arg(&file)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
        let modelled = jpeg::round_trip(&img, Settings { quality, chroma_420: true, idct: Idct::Accurate });
        assert!(o.stdout == modelled.data, "{h}x{w} q{quality}: Pillow's decode differs from the model");
    }
    let out = tmp.path().join("run");
    let args = ["run", "libero-goal", "--tasks", "0", "--trials", "1", "--max-steps", "8", "--policy", "random:2", "--record", "mcap:jpeg"];
    let o = run(&[&args[..], &["--out", out.to_str().unwrap()]].concat(), 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let summary = mcap_summary(&out.join("recordings/libero_goal/task00_trial00.mcap"));
    assert!(summary["schemas"].as_array().unwrap().contains(&serde_json::json!("foxglove.CompressedImage:protobuf")), "{summary}");
    assert_eq!(summary["topics"]["/camera/agentview"], 1, "{summary}");
    let img = &summary["images"][0];
    assert_eq!(
        (img[1].as_u64(), img[2].as_u64(), img[3].as_str(), img[4].as_u64()),
        (Some(224), Some(224), Some("jpeg"), Some(224 * 224 * 3))
    );
}

/// FoMoVLA's optional heads in every format: point tracks as Foxglove ImageAnnotations in the
/// camera's pixels, the change heatmap as an image and the raw numbers as JSON (MCAP); line strips,
/// query points and a heatmap overlay under the camera entity (Rerun); painted frames (MP4).
#[test]
fn fomovla_predictions_are_drawn_in_every_recording() {
    let tmp = tempfile::tempdir().unwrap();
    let ckpt = tmp.path().join("demo");
    let o = run(&["policy", "init-demo", ckpt.to_str().unwrap()], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let out = tmp.path().join("run");
    let policy = format!("fomovla:{}", ckpt.display());
    let o = run(
        &[
            "run",
            "libero-spatial",
            "--tasks",
            "0",
            "--trials",
            "1",
            "--max-steps",
            "16",
            "--policy",
            &policy,
            "--record",
            "mcap,rerun,video",
            "--out",
            out.to_str().unwrap(),
        ],
        5 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let dir = out.join("recordings/libero_spatial");
    let summary = mcap_summary(&dir.join("task00_trial00.mcap"));
    // The demo's 8-action chunks: 16 steps = 2 policy calls, each with its predictions.
    assert_eq!(summary["topics"]["/foresight/agentview/tracks"], 2, "{summary}");
    assert_eq!(summary["topics"]["/foresight/agentview/change"], 2, "{summary}");
    assert_eq!(summary["topics"]["/foresight"], 2, "{summary}");
    let a = &summary["annotations"][1];
    // 64 tokens (8x8) -> 64 tracks of the query and T = 8 future points, one colour per segment.
    assert_eq!(
        (a["strips"].as_u64(), a["strip_points"].as_u64(), a["segment_colors"].as_u64(), a["dots"].as_u64()),
        (Some(64), Some(9), Some(8), Some(64)),
        "{a}"
    );
    assert_eq!(a["first"], serde_json::json!([14.0, 14.0]), "token 0's centre in 224x224 pixels");
    assert_eq!(a["log_time"], 8 * 50_000_000u64, "drawn at the observation it was predicted from");
    let heat = summary["images"].as_array().unwrap().iter().find(|i| i[6] == "/foresight/agentview/change").unwrap();
    assert_eq!((heat[1].as_u64(), heat[2].as_u64(), heat[3].as_str()), (Some(224), Some(224), Some("rgb8")));
    let f = &summary["foresight"][0];
    assert_eq!(f["cameras"][0]["grid"], serde_json::json!([8, 8]));
    assert_eq!(f["cameras"][0]["change"].as_array().unwrap().len(), 64);
    assert_eq!(f["cameras"][0]["tracks"]["visibility"][0].as_array().unwrap().len(), 8);

    let rows = rrd_rows(&dir.join("task00_trial00.rrd"));
    for entity in ["/camera/agentview/tracks", "/camera/agentview/track_queries", "/camera/agentview/change"] {
        assert_eq!(rows.get(entity), Some(&2), "{entity}: {rows:?}");
    }
    // The report links every recording of the episode relative to itself, the video inline.
    let o = run(&["report", out.to_str().unwrap(), "--format", "html"], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let html = std::fs::read_to_string(out.join("report/report.html")).unwrap();
    for ext in ["mcap", "rrd", "mp4"] {
        assert!(html.contains(&format!("href=\"../recordings/libero_spatial/task00_trial00.{ext}\"")), "{ext}: {html}");
    }
    assert!(html.contains("<video controls preload=\"metadata\" width=\"256\" src=\"../recordings/libero_spatial/task00_trial00.mp4\">"));
    assert!(!html.contains("file://"), "{html}");

    // The MP4: the same episode recorded from the same checkpoint without its `heads` section
    // (the head tensors are then ignored, the actions and frames are the same) differs only by
    // what was painted on it.
    let plain = tmp.path().join("plain");
    std::fs::create_dir_all(&plain).unwrap();
    for f in std::fs::read_dir(&ckpt).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, plain.join(f.file_name().unwrap())).unwrap();
    }
    let mut config = json(&plain.join("config.json"));
    config.as_object_mut().unwrap().remove("heads");
    std::fs::write(plain.join("config.json"), config.to_string()).unwrap();
    let out2 = tmp.path().join("run-plain");
    let policy2 = format!("fomovla:{}", plain.display());
    let o = run(
        &[
            "run",
            "libero-spatial",
            "--tasks",
            "0",
            "--trials",
            "1",
            "--max-steps",
            "16",
            "--policy",
            &policy2,
            "--record",
            "video",
            "--out",
            out2.to_str().unwrap(),
        ],
        5 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(episodes(&out)[0]["frames_sha256"], episodes(&out2)[0]["frames_sha256"], "the heads never change the episode");
    let frame = |run: &std::path::Path| {
        let o = std::process::Command::new("ffmpeg")
            .args(["-v", "error", "-i"])
            .arg(run.join("recordings/libero_spatial/task00_trial00.mp4"))
            .args(["-frames:v", "1", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
        o.stdout
    };
    let (painted, bare) = (frame(&out), frame(&out2));
    assert_eq!(painted.len(), bare.len());
    let mean_diff = painted.iter().zip(&bare).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>() / painted.len() as f64;
    assert!(mean_diff > 10.0, "tracks and heatmap are painted on the video frame (mean difference {mean_diff:.1})");

    // `view` of the two runs: the episode is one row, each run's video beside the other, and
    // both decode in real headless Chromium (linked relative to the page, played from disk).
    let page = tmp.path().join("view");
    let o = run(&["view", out.to_str().unwrap(), out2.to_str().unwrap(), "--labels", "heads,plain", "--out", page.to_str().unwrap()], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let script = "(async () => {\
        const vs = [...document.querySelectorAll('#episodes tbody tr video')];\
        await Promise.all(vs.map(v => v.readyState >= 2 ? null : new Promise((ok, no) => {\
            v.addEventListener('loadeddata', ok); v.addEventListener('error', () => no(new Error('cannot play ' + v.src))); v.preload = 'auto'; v.load(); })));\
        return JSON.stringify({rows: document.querySelectorAll('#episodes tbody tr').length,\
            videos: vs.map(v => [v.getAttribute('src'), v.videoWidth, v.videoHeight])}); })()";
    let r = chromium_check(page.join("index.html").to_str().unwrap(), Some(script));
    assert_eq!((&r["console_errors"], &r["exceptions"]), (&serde_json::json!([]), &serde_json::json!([])), "{r}");
    let got: serde_json::Value = serde_json::from_str(r["script"].as_str().expect("the script's JSON")).unwrap();
    assert_eq!(
        got,
        serde_json::json!({"rows": 1, "videos": [
            ["../run/recordings/libero_spatial/task00_trial00.mp4", 224, 224],
            ["../run-plain/recordings/libero_spatial/task00_trial00.mp4", 224, 224]]}),
        "{r}"
    );
}
