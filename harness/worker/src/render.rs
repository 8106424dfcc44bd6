//! How a worker renders offscreen: the OpenGL platform MuJoCo uses and, with EGL, which
//! implementation and device. Frames may differ between implementations (llvmpipe, a GPU driver),
//! so run.json records the backend asked for and the renderer each worker reported (`hello.gl`).

use std::fmt;

/// `--render-backend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RenderBackend {
    /// EGL with the implementation glvnd picks: an NVIDIA GPU's driver where one is installed
    /// (its vendor file sorts first), Mesa otherwise (llvmpipe on a machine without a GPU).
    Egl,
    /// EGL through Mesa's software rasterizer (llvmpipe) only, also on a machine with a GPU: the
    /// frames a CPU-only machine renders.
    Cpu,
    /// Mesa's OSMesa (software, no EGL).
    Osmesa,
}

/// glvnd's vendor file for Mesa on Debian (package libegl-mesa0).
const MESA_EGL_VENDOR: &str = "/usr/share/glvnd/egl_vendor.d/50_mesa.json";

impl RenderBackend {
    pub const NAMES: [&'static str; 3] = ["egl", "cpu", "osmesa"];

    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "egl" => Ok(Self::Egl),
            "cpu" => Ok(Self::Cpu),
            "osmesa" => Ok(Self::Osmesa),
            other => Err(format!("unknown render backend {other:?} (egl, cpu, osmesa)")),
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Egl => "egl",
            Self::Cpu => "cpu",
            Self::Osmesa => "osmesa",
        }
    }

    /// MuJoCo's name of the OpenGL platform (MUJOCO_GL, PYOPENGL_PLATFORM).
    pub fn mujoco_gl(self) -> &'static str {
        match self {
            Self::Egl | Self::Cpu => "egl",
            Self::Osmesa => "osmesa",
        }
    }

    /// The environment a worker (or `doctor`'s selfcheck) renders with. `device` is an EGL device
    /// index (`--render-devices`): robosuite's EGL context opens the MUJOCO_EGL_DEVICE_ID-th device
    /// of eglQueryDevicesEXT.
    pub fn env(self, device: Option<u32>) -> Vec<(&'static str, String)> {
        let gl = self.mujoco_gl().to_string();
        let mut env = vec![("MUJOCO_GL", gl.clone()), ("PYOPENGL_PLATFORM", gl)];
        if self == Self::Cpu {
            env.push(("__EGL_VENDOR_LIBRARY_FILENAMES", MESA_EGL_VENDOR.into()));
            env.push(("LIBGL_ALWAYS_SOFTWARE", "1".into()));
        }
        if let Some(d) = device {
            env.push(("MUJOCO_EGL_DEVICE_ID", d.to_string()));
        }
        env
    }

    /// `--render-devices` picks EGL devices, so it goes with `egl` only.
    pub fn check_devices(self, devices: &[u32]) -> Result<(), String> {
        if devices.is_empty() || self == Self::Egl {
            Ok(())
        } else {
            Err(format!("--render-devices picks EGL devices; it needs --render-backend egl, not {self}"))
        }
    }
}

impl fmt::Display for RenderBackend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The EGL device of worker `index`: round-robin over `devices` (none: the backend's default).
pub fn device_of(devices: &[u32], index: usize) -> Option<u32> {
    (!devices.is_empty()).then(|| devices[index % devices.len()])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backends_parse_and_set_their_environment() {
        for name in RenderBackend::NAMES {
            assert_eq!(RenderBackend::parse(name).unwrap().as_str(), name);
        }
        assert!(RenderBackend::parse("gpu").unwrap_err().contains("egl, cpu, osmesa"));
        let cpu = RenderBackend::Cpu.env(None);
        assert!(cpu.contains(&("MUJOCO_GL", "egl".into())) && cpu.contains(&("__EGL_VENDOR_LIBRARY_FILENAMES", MESA_EGL_VENDOR.into())));
        assert_eq!(RenderBackend::Osmesa.env(None)[0], ("MUJOCO_GL", "osmesa".into()));
        assert!(RenderBackend::Egl.env(Some(3)).contains(&("MUJOCO_EGL_DEVICE_ID", "3".into())));
        assert!(RenderBackend::Egl.env(None).iter().all(|(k, _)| *k != "MUJOCO_EGL_DEVICE_ID"));
    }

    #[test]
    fn devices_go_round_robin_and_with_egl_only() {
        let d = [0, 1, 2];
        assert_eq!((0..5).map(|i| device_of(&d, i)).collect::<Vec<_>>(), [Some(0), Some(1), Some(2), Some(0), Some(1)]);
        assert_eq!(device_of(&[], 4), None);
        assert!(RenderBackend::Egl.check_devices(&d).is_ok() && RenderBackend::Cpu.check_devices(&[]).is_ok());
        assert!(RenderBackend::Cpu.check_devices(&d).unwrap_err().contains("needs --render-backend egl, not cpu"));
    }
}
