//! The MP4 part of a recording: the policy's camera images side by side, one frame per policy
//! call, encoded H.264 (yuv420p, playable by common players) by the `ffmpeg` binary (Debian's
//! `ffmpeg` package, installed by `make setup`), fed raw RGB frames on its stdin.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};

use anyhow::{bail, Context, Result};

use crate::image::Image;
use crate::policy::{Observation, PolicyVisuals};

/// The video of an episode: one frame per observation, written once the policy's visual outputs,
/// if any, are painted on it (at the next observation or the end).
pub struct VideoSink {
    video: VideoEpisode,
    pending: Vec<(String, Image)>,
}

impl VideoSink {
    pub fn new(partial: PathBuf, fps: f64) -> Self {
        VideoSink { video: VideoEpisode::new(partial, fps), pending: Vec::new() }
    }

    pub fn observation(&mut self, obs: &Observation) -> Result<()> {
        self.flush()?;
        self.pending = obs.images.iter().map(|(c, i)| (c.clone(), i.clone())).collect();
        Ok(())
    }

    /// Paints the policy's predictions onto the pending frame's cameras.
    pub fn paint(&mut self, v: &PolicyVisuals) {
        for cam in &v.cameras {
            if let Some((_, img)) = self.pending.iter_mut().find(|(c, _)| *c == cam.camera) {
                crate::overlay::paint(img, cam);
            }
        }
    }

    fn flush(&mut self) -> Result<()> {
        let frame = std::mem::take(&mut self.pending);
        if frame.is_empty() {
            return Ok(());
        }
        self.video.frame(frame.iter().map(|(_, i)| i).collect::<Vec<_>>().as_slice())
    }

    pub fn finish(mut self) -> Result<()> {
        self.flush()?;
        self.video.finish()
    }
}

pub fn check_ffmpeg() -> Result<()> {
    match Command::new("ffmpeg").arg("-version").stdout(Stdio::null()).stderr(Stdio::null()).status() {
        Ok(s) if s.success() => Ok(()),
        _ => bail!("--record video needs the ffmpeg binary (Debian package `ffmpeg`; `make setup` installs it)"),
    }
}

struct VideoEpisode {
    partial: PathBuf,
    fps: f64,
    encoder: Option<(Child, ChildStdin, usize, usize)>,
}

impl VideoEpisode {
    fn new(partial: PathBuf, fps: f64) -> Self {
        VideoEpisode { partial, fps, encoder: None }
    }

    /// Appends one frame: the cameras' images left to right (all of one height).
    fn frame(&mut self, images: &[&Image]) -> Result<()> {
        let Some(first) = images.first() else { return Ok(()) };
        let (h, w) = (first.height, images.iter().map(|i| i.width).sum::<usize>());
        if images.iter().any(|i| i.height != h) {
            bail!("camera images of different heights cannot share a video frame");
        }
        if self.encoder.is_none() {
            let mut child = Command::new("ffmpeg")
                .args(["-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", &format!("{w}x{h}")])
                .args(["-r", &format!("{}", self.fps), "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-preset", "veryfast"])
                .args(["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-movflags", "+faststart", "-f", "mp4"])
                .arg(&self.partial)
                .stdin(Stdio::piped())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .context("cannot start ffmpeg")?;
            let stdin = child.stdin.take().expect("stdin is piped");
            self.encoder = Some((child, stdin, w, h));
        }
        let (_, stdin, ew, eh) = self.encoder.as_mut().expect("encoder started above");
        if (*ew, *eh) != (w, h) {
            bail!("frame size changed within an episode");
        }
        let mut row = Vec::with_capacity(w * 3);
        for y in 0..h {
            row.clear();
            for img in images {
                row.extend_from_slice(&img.data[y * img.width * 3..(y + 1) * img.width * 3]);
            }
            stdin.write_all(&row).context("ffmpeg stopped reading frames")?;
        }
        Ok(())
    }

    /// Ends the stream and waits for the encoder.
    fn finish(mut self) -> Result<()> {
        let Some((child, stdin, _, _)) = self.encoder.take() else { return Ok(()) };
        drop(stdin);
        let out = child.wait_with_output().context("ffmpeg did not finish")?;
        if !out.status.success() {
            bail!("ffmpeg failed: {}", String::from_utf8_lossy(&out.stderr).trim());
        }
        Ok(())
    }
}

impl Drop for VideoEpisode {
    fn drop(&mut self) {
        if let Some((mut child, stdin, _, _)) = self.encoder.take() {
            drop(stdin);
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
