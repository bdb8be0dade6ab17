//! One error type for the library. Every message names what it is about:
//! the file, the tensor, the adapter or the argument.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(
        "no Vulkan adapter found{filter}. pairloc needs a Vulkan driver; on a machine without a GPU \
         install Mesa's software driver lavapipe (Debian/Ubuntu: `sudo apt-get install mesa-vulkan-drivers`)"
    )]
    NoAdapter { filter: String },

    #[error(
        "this browser offers no WebGPU adapter ({reason}); pairloc in a page needs WebGPU: \
         Chrome or Edge 113 or later, Firefox 141 or later, or Chromium started with --enable-unsafe-webgpu"
    )]
    NoWebGpu { reason: String },

    #[error("no Vulkan adapter matches {filter:?}; available: {available}")]
    AdapterNotFound { filter: String, available: String },

    #[error("could not open the GPU device on {adapter}: {reason}")]
    Device { adapter: String, reason: String },

    #[error("GPU error: {0}")]
    Gpu(String),

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("weights {path}: {reason}")]
    WeightsFile { path: PathBuf, reason: String },

    #[error("weights: tensor `{name}`: {reason}")]
    Tensor { name: String, reason: String },

    #[error("image {path}: {reason}")]
    Image { path: PathBuf, reason: String },

    #[error("{path}:{line}: {reason}")]
    Parse { path: PathBuf, line: usize, reason: String },

    /// One frame cannot be localized or described, for a reason of its
    /// own (its size: no camera for it, or too large for the adapter's
    /// textures); the other frames of a batch can, so batch commands skip
    /// it and name its file.
    #[error("{0}")]
    Frame(String),

    #[error("{0}")]
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
    /// A frame's own error ([`Error::Frame`]) as the error of the image
    /// file it came from, which names it; any other error as it is.
    pub fn of_image(self, path: &std::path::Path) -> Self {
        match self {
            Error::Frame(reason) => Error::Image { path: path.to_path_buf(), reason },
            other => other,
        }
    }
    pub(crate) fn parse(path: impl Into<PathBuf>, line: usize, reason: impl Into<String>) -> Self {
        Error::Parse { path: path.into(), line, reason: reason.into() }
    }
    pub(crate) fn tensor(name: &str, reason: impl Into<String>) -> Self {
        Error::Tensor { name: name.to_string(), reason: reason.into() }
    }
}
