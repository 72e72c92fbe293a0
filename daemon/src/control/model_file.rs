//! Model files: read without blocking on what is not a regular file, bounded in size, checked
//! against what this daemon runs.

use std::path::{Path, PathBuf};

use std::time::Duration;

use tactile_core::dynamics::DynamicsKind;
use tactile_core::dynamics::Method;
use tactile_core::model::Model;

/// A model that passed every check, with its content hash.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// The model.
    pub model: Model,
    /// Its content hash.
    pub hash: [u8; 32],
}

/// Why a model's bytes are not one this daemon can run.
#[derive(Debug, thiserror::Error)]
pub enum UnfitModel {
    /// Not a model file, or one that fails its own checks.
    #[error(transparent)]
    Model(#[from] tactile_core::model::ModelError),
    /// Its dynamics are not the ones the configured inverse dynamics need.
    #[error(
        "the model has {dynamics} dynamics, which the {method} inverse dynamics cannot use (NJ \
         and NG need NL, LL needs LL); train the other variant or change \
         model.inverse_dynamics"
    )]
    Dynamics {
        /// The model's (`NL`, `LL`).
        dynamics: &'static str,
        /// The inverse dynamics in force (`NJ`, `NG`, `LL`).
        method: &'static str,
    },
}

/// Why a model file was not loaded: what, where, what to do.
#[derive(Debug, thiserror::Error)]
pub enum ModelFileError {
    /// The file could not be read.
    #[error("cannot read model file {}: {error}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// A directory, a FIFO, a device...
    #[error(
        "model file {} is {kind}, not a regular file; give the path of a .safetensors file",
        path.display()
    )]
    NotRegular {
        /// The file.
        path: PathBuf,
        /// What it is.
        kind: &'static str,
    },
    /// More than a model can be.
    #[error(
        "model file {} has {len} bytes, more than a model's {MAX_MODEL_BYTES} at most; is it \
         the right file?",
        path.display()
    )]
    TooBig {
        /// The file.
        path: PathBuf,
        /// Its size.
        len: u64,
    },
    /// Another file was there when it was opened than when it was checked.
    #[error("model file {} changed while it was opened (now {now}); try again", path.display())]
    Changed {
        /// The file.
        path: PathBuf,
        /// What is there now.
        now: &'static str,
    },
    /// Read, but not a model this daemon can run.
    #[error("model file {}: {unfit}", path.display())]
    Unfit {
        /// The file.
        path: PathBuf,
        /// Why.
        unfit: UnfitModel,
    },
}

/// Parse and check a model file's bytes against what this daemon runs (`method` override).
pub fn check_model(bytes: &[u8], method: Option<Method>) -> Result<Loaded, UnfitModel> {
    let model = Model::from_safetensors(bytes)?;
    model.validate()?;
    let method = method.unwrap_or(model.meta.inverse_dynamics);
    let fits = matches!(
        (method, model.dynamics.kind()),
        (
            Method::NeuralJacobian | Method::NegativeGradient,
            DynamicsKind::NonLinear
        ) | (Method::LocallyLinear, DynamicsKind::LocallyLinear)
    );
    if !fits {
        return Err(UnfitModel::Dynamics {
            dynamics: model.dynamics.kind().as_str(),
            method: method.as_str(),
        });
    }
    let hash = model.content_hash();
    Ok(Loaded { model, hash })
}

/// Largest model file read (bytes). The shipped models are 16-25 kB; the cap keeps a request
/// naming a huge file from filling the daemon's memory.
pub const MAX_MODEL_BYTES: u64 = 16 << 20;

/// How long a model file may take to be read and checked; past it the request is refused and
/// the control thread goes on (the read is left to finish or hang on a thread of its own).
pub const MODEL_READ_TIMEOUT: Duration = Duration::from_secs(1);

/// What kind of file `t` is, for a refusal.
pub(super) fn file_kind(t: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO (named pipe)"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else {
        "a special file"
    }
}

/// Read and check a model file: a regular file of at most [`MAX_MODEL_BYTES`] (a symbolic link
/// is followed to one). What a control request names is checked before it is opened, and
/// opened so that opening cannot block: a FIFO would block `open` until a writer came, and
/// `/dev/zero` would never end. The file opened must be the one checked (same device and
/// inode), so swapping it for something else in between is refused too. This can still block
/// on a hung file system; [`Control`](super::Control) runs it on a thread of its own, bounded by
/// [`MODEL_READ_TIMEOUT`].
pub fn load_model_file(path: &Path, method: Option<Method>) -> Result<Loaded, ModelFileError> {
    use std::io::Read;
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
    let cannot = |error: std::io::Error| ModelFileError::Read {
        path: path.to_owned(),
        error,
    };
    let too_big = |len: u64| ModelFileError::TooBig {
        path: path.to_owned(),
        len,
    };
    let checked = std::fs::metadata(path).map_err(cannot)?;
    if !checked.is_file() {
        return Err(ModelFileError::NotRegular {
            path: path.to_owned(),
            kind: file_kind(checked.file_type()),
        });
    }
    if checked.len() > MAX_MODEL_BYTES {
        return Err(too_big(checked.len()));
    }
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)
        .map_err(cannot)?;
    let opened = file.metadata().map_err(cannot)?;
    if !opened.is_file() || (opened.dev(), opened.ino()) != (checked.dev(), checked.ino()) {
        return Err(ModelFileError::Changed {
            path: path.to_owned(),
            now: if opened.is_file() {
                "another file"
            } else {
                file_kind(opened.file_type())
            },
        });
    }
    let mut bytes = Vec::with_capacity(opened.len().min(MAX_MODEL_BYTES) as usize);
    // `take`: the file may grow between the check and the read.
    file.take(MAX_MODEL_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(cannot)?;
    if bytes.len() as u64 > MAX_MODEL_BYTES {
        return Err(too_big(bytes.len() as u64));
    }
    check_model(&bytes, method).map_err(|unfit| ModelFileError::Unfit {
        path: path.to_owned(),
        unfit,
    })
}
