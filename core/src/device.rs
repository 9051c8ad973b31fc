//! Where the learner's tensors live: `irl-server --device` and a job's
//! `[learner] device`, each `auto`, `cpu`, `cuda` or `cuda:N`. Workers
//! always act on the CPU.
//!
//! The libtorch that scripts/setup.sh installs is PyTorch's own wheel, a
//! CUDA build; what a machine without `IRL_CUDA=1` lacks are the CUDA
//! libraries (cuBLAS, cuDNN, ...) its CUDA half loads. So the binaries do not
//! link libtorch_cuda (they could not start without those libraries, and the
//! linker drops it anyway: nothing calls it by name); asking for CUDA loads
//! it then, once, and a failure to load says which library is missing.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The most CUDA devices `cuda:N` may name: N is below it.
pub const MAX_CUDA_INDEX: usize = 64;

/// A device as a person asks for one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DeviceChoice {
    /// The first CUDA device if libtorch sees one, else the CPU.
    #[default]
    Auto,
    /// The CPU, whatever the machine has.
    Cpu,
    /// A CUDA device: `cuda` is `cuda:0`.
    Cuda(usize),
}

/// Why a device string is not one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("'{0}' is not a device: auto, cpu, cuda or cuda:N (N from 0 to {max})", max = MAX_CUDA_INDEX - 1)]
pub struct DeviceSyntaxError(
    /// The text given.
    pub String,
);

impl FromStr for DeviceChoice {
    type Err = DeviceSyntaxError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let bad = || DeviceSyntaxError(text.to_string());
        match text {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda(0)),
            _ => {
                let index = text.strip_prefix("cuda:").ok_or_else(bad)?;
                // "cuda:+1" and "cuda:01" parse as numbers; neither is a way to write one.
                if index.is_empty() || !index.bytes().all(|b| b.is_ascii_digit()) || (index.len() > 1 && index.starts_with('0')) {
                    return Err(bad());
                }
                match index.parse::<usize>() {
                    Ok(i) if i < MAX_CUDA_INDEX => Ok(Self::Cuda(i)),
                    _ => Err(bad()),
                }
            }
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Auto => f.write_str("auto"),
            Self::Cpu => f.write_str("cpu"),
            Self::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

impl Serialize for DeviceChoice {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for DeviceChoice {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Why the device asked for is not on this machine.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceError {
    #[error(
        "CUDA is not available: libtorch's CUDA library did not load ({0}); on a machine with an NVIDIA GPU, `IRL_CUDA=1 ./scripts/setup.sh` installs the CUDA libraries it needs"
    )]
    /// libtorch_cuda.so would not load; the loader's message.
    NotLoaded(String),
    #[error("CUDA is not available: libtorch's CUDA library loaded but sees no GPU (no NVIDIA driver, or CUDA_VISIBLE_DEVICES hides them)")]
    /// The library loaded; no GPU is visible.
    NoGpu,
    #[error("cuda:{index}: this machine has {count} CUDA device(s), cuda:0 to cuda:{}", count - 1)]
    /// `cuda:N` past the devices there are.
    NoSuchGpu {
        /// The N asked for.
        index: usize,
        /// The devices there are.
        count: usize,
    },
}

#[cfg(feature = "torch")]
impl DeviceChoice {
    /// The tch device this choice is on this machine.
    pub fn resolve(self) -> Result<tch::Device, DeviceError> {
        match self {
            Self::Cpu => Ok(tch::Device::Cpu),
            Self::Auto => Ok(match cuda_devices() {
                Ok(count) if count > 0 => tch::Device::Cuda(0),
                _ => tch::Device::Cpu,
            }),
            Self::Cuda(index) => match cuda_devices().map_err(DeviceError::NotLoaded)? {
                0 => Err(DeviceError::NoGpu),
                count if index >= count => Err(DeviceError::NoSuchGpu { index, count }),
                _ => Ok(tch::Device::Cuda(index)),
            },
        }
    }
}

/// How a resolved device is written (summary.json, logs): `cpu`, `cuda:0`.
#[cfg(feature = "torch")]
pub fn device_name(device: tch::Device) -> String {
    match device {
        tch::Device::Cpu => "cpu".into(),
        tch::Device::Cuda(i) => format!("cuda:{i}"),
        other => format!("{other:?}").to_lowercase(),
    }
}

/// How many CUDA devices libtorch sees, once its CUDA half is loaded; Err:
/// why that library would not load (the loader's message).
#[cfg(feature = "torch")]
pub fn cuda_devices() -> Result<usize, String> {
    static LOADED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    LOADED.get_or_init(load_torch_cuda).clone()?;
    Ok(usize::try_from(tch::Cuda::device_count()).unwrap_or(0))
}

/// Loads libtorch_cuda.so for good (RTLD_GLOBAL: its kernels register
/// themselves with libtorch as it loads, and stay registered). The loader
/// finds it where it finds libtorch_cpu.so: the binary's RUNPATH, or
/// LD_LIBRARY_PATH; its own CUDA libraries by its RPATH, under
/// .libtorch/nvidia/.
#[cfg(feature = "torch")]
fn load_torch_cuda() -> Result<(), String> {
    let name = c"libtorch_cuda.so";
    // SAFETY: dlopen with a NUL-terminated name; the handle is never
    // closed, so nothing it loaded is unmapped under libtorch.
    let handle = unsafe { libc::dlopen(name.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
    if !handle.is_null() {
        return Ok(());
    }
    // SAFETY: dlerror returns NULL or a NUL-terminated string owned by the
    // loader, read before any other dl call on this thread.
    let message = unsafe { libc::dlerror() };
    if message.is_null() {
        return Err("dlopen libtorch_cuda.so failed".into());
    }
    Err(unsafe { std::ffi::CStr::from_ptr(message) }.to_string_lossy().into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_strings_parse_and_print_back() {
        for (text, choice) in
            [("auto", DeviceChoice::Auto), ("cpu", DeviceChoice::Cpu), ("cuda:0", DeviceChoice::Cuda(0)), ("cuda:7", DeviceChoice::Cuda(7))]
        {
            assert_eq!(text.parse::<DeviceChoice>(), Ok(choice));
            assert_eq!(choice.to_string(), text);
        }
        assert_eq!("cuda".parse::<DeviceChoice>(), Ok(DeviceChoice::Cuda(0)));
        for bad in ["gpu", "CPU", "cuda:", "cuda:-1", "cuda:+1", "cuda:01", "cuda:64", "cuda:99999999999999999999", "cuda 1", ""] {
            let err = bad.parse::<DeviceChoice>().unwrap_err();
            assert!(err.to_string().contains("auto, cpu, cuda or cuda:N"), "{bad}: {err}");
        }
    }

    #[cfg(feature = "torch")]
    #[test]
    fn cpu_is_always_there_and_auto_falls_back_to_it_without_a_gpu() {
        assert_eq!(DeviceChoice::Cpu.resolve(), Ok(tch::Device::Cpu));
        let gpus = cuda_devices().unwrap_or(0);
        let auto = DeviceChoice::Auto.resolve().unwrap();
        assert_eq!(auto, if gpus > 0 { tch::Device::Cuda(0) } else { tch::Device::Cpu });
        if gpus == 0 {
            let err = DeviceChoice::Cuda(0).resolve().unwrap_err();
            assert!(matches!(err, DeviceError::NotLoaded(_) | DeviceError::NoGpu), "{err}");
            assert!(err.to_string().starts_with("CUDA is not available"), "{err}");
        } else {
            assert_eq!(DeviceChoice::Cuda(gpus).resolve(), Err(DeviceError::NoSuchGpu { index: gpus, count: gpus }));
        }
    }
}
