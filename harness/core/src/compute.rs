//! Where and in what precision an in-process model computes (`--device`, `--dtype`): parsed once
//! where they enter (the command line, a nightly job, a stored session) and typed inward.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// `--device`: cpu, cuda (= cuda:0), cuda:N, or auto (CUDA if this libtorch sees a device).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Device {
    Cpu,
    Cuda(usize),
    Auto,
}

impl FromStr for Device {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(Device::Cpu),
            "cuda" => Ok(Device::Cuda(0)),
            "auto" => Ok(Device::Auto),
            other => other
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .map(Device::Cuda)
                .ok_or_else(|| format!("unknown device {other:?} (cpu, cuda, cuda:N, auto)")),
        }
    }
}

impl fmt::Display for Device {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Device::Cpu => f.write_str("cpu"),
            // The first GPU as users write it (`--device cuda`).
            Device::Cuda(0) => f.write_str("cuda"),
            Device::Cuda(n) => write!(f, "cuda:{n}"),
            Device::Auto => f.write_str("auto"),
        }
    }
}

/// `--dtype`: the compute dtype of an in-process model's VLM (its action head stays float32).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Dtype {
    F32,
    Bf16,
    F16,
}

impl FromStr for Dtype {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f32" | "fp32" | "float32" => Ok(Dtype::F32),
            "bf16" | "bfloat16" => Ok(Dtype::Bf16),
            "f16" | "fp16" | "float16" => Ok(Dtype::F16),
            other => Err(format!("unknown dtype {other:?} (f32, bf16, f16)")),
        }
    }
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Dtype::F32 => "f32",
            Dtype::Bf16 => "bf16",
            Dtype::F16 => "f16",
        })
    }
}

/// Serde through the text form (`FromStr` / `Display`): what users write is what run.json and
/// nightly files hold.
macro_rules! serde_as_text {
    ($t:ty) => {
        impl TryFrom<String> for $t {
            type Error = String;
            fn try_from(s: String) -> Result<Self, String> {
                s.parse()
            }
        }

        impl From<$t> for String {
            fn from(v: $t) -> String {
                v.to_string()
            }
        }
    };
}

serde_as_text!(Device);
serde_as_text!(Dtype);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_and_dtypes_parse_their_spellings_and_print_one() {
        assert_eq!("cuda".parse::<Device>().unwrap(), Device::Cuda(0));
        assert_eq!("cuda:0".parse::<Device>().unwrap().to_string(), "cuda");
        assert_eq!("cuda:3".parse::<Device>().unwrap().to_string(), "cuda:3");
        assert_eq!("auto".parse::<Device>().unwrap(), Device::Auto);
        assert!("gpu".parse::<Device>().unwrap_err().contains("cpu, cuda, cuda:N, auto"));
        assert!("cuda:x".parse::<Device>().is_err());
        assert_eq!("bfloat16".parse::<Dtype>().unwrap().to_string(), "bf16");
        assert_eq!("fp32".parse::<Dtype>().unwrap(), Dtype::F32);
        assert!("int8".parse::<Dtype>().unwrap_err().contains("f32, bf16, f16"));
        let d: Device = serde_json::from_str("\"cuda:1\"").unwrap();
        assert_eq!(serde_json::to_string(&d).unwrap(), "\"cuda:1\"");
        assert!(serde_json::from_str::<Dtype>("\"int8\"").is_err());
    }
}
