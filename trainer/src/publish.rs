//! `tactile-train publish`: send a model file to a running daemon and report its verdict.
//!
//! 1. The file is checked here first ([`check_model_file`]): it must parse as a model, pass
//!    [`Model::validate`] and fit a [`ModelUpdate`] ([`MODEL_CAPACITY`] bytes). A bad file is an
//!    error naming the file and what is wrong, and nothing is sent.
//! 2. The daemon's control service is asked for its statistics once, before anything is sent:
//!    the model hash it runs and how many model updates it has refused so far.
//! 3. The file goes out as one [`ModelUpdate`] (with the SHA-256 of its bytes) on
//!    [`ServiceNames::model_update`]. iceoryx2 delivers a sample only to the subscribers the
//!    publisher is connected to, and reports how many received it; an update that reached no
//!    subscriber is sent again (nobody has it, so repeating is safe) until one does.
//! 4. The control service is asked again until the daemon reports the published model's
//!    content hash ([`Verdict::Accepted`]) or its count of refused updates grows
//!    ([`Verdict::Refused`]). The daemon has no per-update answer: it applies or refuses an
//!    update on its control thread and logs why; its answers to every control request carry the
//!    hash of the model in use, and the refused count is in the text of its `Stats` answer.
//!
//! Everything shares one deadline, `--timeout`: with no daemon on the prefix, or one that does
//! not decide in time, the result is [`Verdict::NoVerdict`] when it passes, never later.
//!
//! Exit codes of [`run`]: 0 accepted, [`EXIT_REFUSED`] (1) refused by the daemon (and any error:
//! a bad file, a bad timeout, iceoryx2 failing), [`EXIT_NO_VERDICT`] (2) no daemon answered or
//! gave a verdict in time.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use iceoryx2::node::NodeWaitFailure;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use sha2::{Digest, Sha256};
use tactile_config::TrainerConfig;
use tactile_core::model::Model;
use tactile_ipc::{
    ControlKind, ControlRequest, ControlResponse, MODEL_CAPACITY, ModelUpdate, ServiceNames,
};

/// Exit code when the daemon refused the model (the old one keeps running); errors before
/// anything was sent (a bad file or timeout) exit with it too.
pub const EXIT_REFUSED: u8 = 1;
/// Exit code when no daemon answered on the prefix, or none gave a verdict, within the timeout.
pub const EXIT_NO_VERDICT: u8 = 2;

/// How often the daemon is asked for its state (and a missing service looked for again).
const POLL: Duration = Duration::from_millis(10);
/// When the daemon already runs a model with the published content hash, its hash says
/// nothing: the update counts as applied once this many answers after its delivery show no
/// refusal. The daemon takes updates after serving requests in the same turn of its loop, so
/// the second answer after delivery already reflects it; one more is margin.
const ANSWERS_WHEN_ALREADY_RUNNING: u32 = 3;

/// A model file that passed the local checks, ready to send.
#[derive(Debug, Clone)]
pub struct CheckedModel {
    /// The file it came from.
    pub path: PathBuf,
    /// The file's bytes (at most [`MODEL_CAPACITY`]).
    pub bytes: Vec<u8>,
    /// SHA-256 of `bytes` (what [`ModelUpdate::sha256`] carries).
    pub sha256: [u8; 32],
    /// The model's content hash ([`Model::content_hash`]): what the daemon reports once it runs
    /// the model.
    pub content_hash: [u8; 32],
}

/// Read `path` and check it as the daemon will: it parses as a model file, passes
/// [`Model::validate`] and fits a [`ModelUpdate`]. The error names the file and what is wrong.
///
/// The daemon checks one thing more: that the model's dynamics fit the inverse dynamics it is
/// configured to use (`model.inverse_dynamics` in its configuration), which only it knows.
pub fn check_model_file(path: &Path) -> anyhow::Result<CheckedModel> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("cannot read model file {}", path.display()))?;
    let model = Model::from_safetensors(&bytes).with_context(|| {
        format!(
            "model file {} is not a valid model; nothing was sent",
            path.display()
        )
    })?;
    model.validate().with_context(|| {
        format!(
            "model file {} holds a model the daemon would refuse; nothing was sent",
            path.display()
        )
    })?;
    if bytes.len() > MODEL_CAPACITY {
        bail!(
            "model file {} is {} bytes; a model update carries at most {MODEL_CAPACITY} bytes \
             (tactile_ipc::MODEL_CAPACITY); nothing was sent (a larger model needs \
             `tactilectl model load PATH` on the daemon's machine)",
            path.display(),
            bytes.len()
        );
    }
    let sha256: [u8; 32] = Sha256::digest(&bytes).into();
    Ok(CheckedModel {
        path: path.to_owned(),
        bytes,
        sha256,
        content_hash: model.content_hash(),
    })
}

/// Why no verdict came within the timeout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoVerdict {
    /// The daemon's control service does not exist: no daemon runs on the prefix.
    NoService,
    /// The control service exists, but no answer came (no server attached, or it did not reply).
    NoAnswer,
    /// The daemon answers, but nothing subscribes to model updates, so the update reached
    /// nobody.
    NotDelivered,
    /// The daemon received the update but reported neither the model nor a refusal in time.
    Undecided,
}

/// The outcome of [`publish`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// The daemon runs the published model.
    Accepted,
    /// The daemon refused the update; its old model keeps running and its log says why.
    Refused {
        /// The daemon's count of refused model updates before the update.
        before: u64,
        /// The count after.
        after: u64,
    },
    /// No verdict within the timeout.
    NoVerdict(NoVerdict),
}

/// What the daemon said about itself in one control answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Observation {
    /// Content hash of the model in use (zero: none).
    model_hash: [u8; 32],
    /// Model updates refused since it started, when its answer says so.
    refused_updates: Option<u64>,
}

/// The number of refused model updates in the text of the daemon's `Stats` answer
/// (`"…, N model updates refused"`), if it is there.
fn refused_updates(message: &str) -> Option<u64> {
    let head = message[..message.find("model updates refused")?].trim_end();
    head.rsplit(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

type ControlPort =
    iceoryx2::port::client::Client<ipc::Service, ControlRequest, (), ControlResponse, ()>;
type UpdatePort = iceoryx2::port::publisher::Publisher<ipc::Service, ModelUpdate, ()>;

/// Sleep for `period`; an error when Ctrl-C or SIGTERM arrived.
fn pause(node: &Node<ipc::Service>, period: Duration) -> anyhow::Result<()> {
    match node.wait(period) {
        Err(NodeWaitFailure::Interrupt | NodeWaitFailure::TerminationRequest) => {
            bail!("interrupted before the daemon's verdict; the update may or may not be applied")
        }
        Ok(()) => Ok(()),
    }
}

/// The time left until `deadline`, at most `cap`.
fn until(deadline: Instant, cap: Duration) -> Duration {
    deadline.saturating_duration_since(Instant::now()).min(cap)
}

/// Open the control service (never create it: only the daemon does), looking again until
/// `deadline` while it does not exist (the daemon may be starting). `None`: it never appeared.
fn connect(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    deadline: Instant,
) -> anyhow::Result<Option<ControlPort>> {
    use tactile_ipc::services::{self, Access, Control};
    loop {
        match services::client::<Control>(node, names, Access::Open) {
            Ok(port) => return Ok(Some(port)),
            Err(tactile_ipc::IpcError::Missing { .. }) => {
                if Instant::now() >= deadline {
                    return Ok(None);
                }
                pause(node, until(deadline, POLL * 5))?;
            }
            Err(e) => bail!("{e}"),
        }
    }
}

/// Ask the daemon for its statistics; `None` when no answer came before `deadline`.
///
/// A request no server received was not served, so it is sent again (as `tactilectl` does)
/// until one does; a received one is sent once.
fn ask(
    node: &Node<ipc::Service>,
    port: &ControlPort,
    request_id: u64,
    deadline: Instant,
) -> anyhow::Result<Option<Observation>> {
    let req = ControlRequest::new(request_id, ControlKind::Stats);
    let send = || {
        port.send_copy(req)
            .map_err(|e| anyhow::anyhow!("sending a control request: {e:?}"))
    };
    let mut pending = send()?;
    while pending.number_of_server_connections() == 0 {
        if Instant::now() >= deadline {
            return Ok(None);
        }
        pause(node, until(deadline, POLL * 2))?;
        pending = send()?;
    }
    loop {
        if let Some(resp) = pending
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving a control response: {e:?}"))?
        {
            return Ok(Some(Observation {
                model_hash: resp.model_hash,
                refused_updates: resp.message.as_str().ok().and_then(refused_updates),
            }));
        }
        if Instant::now() >= deadline || !pending.is_connected() {
            return Ok(None);
        }
        pause(node, until(deadline, Duration::from_millis(1)))?;
    }
}

/// Send `model` as one [`ModelUpdate`], again while it reaches no subscriber, until `deadline`.
/// Returns whether a subscriber received it.
///
/// The 64 KiB message is written in place in the loaned shared-memory sample, never built on
/// the stack.
fn send_update(
    node: &Node<ipc::Service>,
    publisher: &UpdatePort,
    model: &CheckedModel,
    deadline: Instant,
    next_seq: &mut u64,
) -> anyhow::Result<bool> {
    let len = u32::try_from(model.bytes.len())
        .ok()
        .filter(|n| *n as usize <= MODEL_CAPACITY)
        .context("model larger than a model update")?;
    loop {
        publisher
            .update_connections()
            .map_err(|e| anyhow::anyhow!("model update connections: {e:?}"))?;
        let mut sample = publisher
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("loaning a model update sample: {e:?}"))?;
        // SAFETY: every field of `ModelUpdate` is an integer or an array of integers, so the
        // all-zero bit pattern is a valid value; `write_bytes` initialises the whole payload in
        // place (one element of the type's size) before `assume_init`.
        let mut sample = unsafe {
            sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
            sample.assume_init()
        };
        let u = sample.payload_mut();
        // One publisher's updates count up from 1 (a retry is a new update): the daemon refuses
        // a repeat of a sequence number from the same publisher.
        *next_seq += 1;
        u.seq = *next_seq;
        u.timestamp_ns = tactile_ipc::clock::monotonic_ns();
        u.len = len;
        u.sha256 = model.sha256;
        u.bytes[..model.bytes.len()].copy_from_slice(&model.bytes);
        let delivered = sample
            .send()
            .map_err(|e| anyhow::anyhow!("sending the model update: {e:?}"))?;
        if delivered > 0 {
            tracing::debug!(delivered, "model update delivered");
            return Ok(true);
        }
        if Instant::now() >= deadline {
            return Ok(false);
        }
        pause(node, until(deadline, POLL * 2))?;
    }
}

/// Publish `model` to the daemon serving `names` and wait up to `timeout` for its verdict.
///
/// Errors are failures of iceoryx2 (or an interrupt); a missing or silent daemon is
/// [`Verdict::NoVerdict`].
pub fn publish(
    names: &ServiceNames,
    model: &CheckedModel,
    timeout: Duration,
) -> anyhow::Result<Verdict> {
    let deadline = Instant::now() + timeout;
    let node = tactile_ipc::services::node_with(SignalHandlingMode::HandleTerminationRequests)?;
    let Some(control) = connect(&node, names, deadline)? else {
        return Ok(Verdict::NoVerdict(NoVerdict::NoService));
    };
    // Distinct ids per process and request, so the daemon's log tells requests apart.
    let mut request_id = (u64::from(std::process::id()) << 32) + 1;
    let mut next_id = || {
        request_id += 1;
        request_id
    };
    let Some(before) = ask(&node, &control, next_id(), deadline)? else {
        return Ok(Verdict::NoVerdict(NoVerdict::NoAnswer));
    };
    if before.refused_updates.is_none() {
        tracing::warn!(
            "the daemon's stats answer has no count of refused model updates; a refusal will \
             show only as no verdict"
        );
    }

    // Too many publishers, or ones of killed processes (tactiled removes those when it starts):
    // the error says which service and port.
    let publisher = tactile_ipc::services::publisher::<ModelUpdate>(
        &node,
        names,
        tactile_ipc::services::Access::OpenOrCreate,
    )?;
    if !send_update(&node, &publisher, model, deadline, &mut 0)? {
        return Ok(Verdict::NoVerdict(NoVerdict::NotDelivered));
    }

    let already_running = before.model_hash == model.content_hash;
    let mut answers = 0u32;
    loop {
        pause(&node, until(deadline, POLL))?;
        let Some(now) = ask(&node, &control, next_id(), deadline)? else {
            return Ok(Verdict::NoVerdict(NoVerdict::Undecided));
        };
        answers += 1;
        let ours = now.model_hash == model.content_hash;
        if ours && !already_running {
            return Ok(Verdict::Accepted);
        }
        if let (Some(b), Some(a)) = (before.refused_updates, now.refused_updates)
            && a > b
        {
            return Ok(Verdict::Refused {
                before: b,
                after: a,
            });
        }
        if ours && answers >= ANSWERS_WHEN_ALREADY_RUNNING {
            return Ok(Verdict::Accepted);
        }
        if Instant::now() >= deadline {
            return Ok(Verdict::NoVerdict(NoVerdict::Undecided));
        }
    }
}

/// Publish `model` to the daemon of `cfg.ipc.prefix` and wait up to `timeout_s` for its verdict.
///
/// Prints `accepted: model <hash> is running` and returns exit code 0 when the daemon runs it;
/// prints the refusal on stderr and returns [`EXIT_REFUSED`] when it refused it; prints who did
/// not answer and how to check on stderr and returns [`EXIT_NO_VERDICT`] when the timeout
/// passed without a verdict. A bad file or timeout is an error, and nothing is sent.
pub fn run(cfg: &TrainerConfig, model: &Path, timeout_s: f64) -> anyhow::Result<ExitCode> {
    // iceoryx2 notes on stderr that it runs with its default configuration; only its errors
    // belong in a command's output (IOX2_LOG_LEVEL=info shows the rest).
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    if !(timeout_s.is_finite() && timeout_s > 0.0) {
        bail!("--timeout {timeout_s}: give a positive number of seconds");
    }
    let timeout = Duration::try_from_secs_f64(timeout_s)
        .map_err(|_| anyhow::anyhow!("--timeout {timeout_s}: too large"))?;
    let checked = check_model_file(model)?;
    let names = ServiceNames::new(&cfg.ipc.prefix)?;
    let prefix = names.prefix();
    let hash = hex::encode(checked.content_hash);
    // `1` or `2.5`, as given.
    let secs = timeout_s;
    let check = format!("check with `tactilectl --prefix {prefix} status`");
    match publish(&names, &checked, timeout)? {
        Verdict::Accepted => {
            println!("accepted: model {hash} is running");
            Ok(ExitCode::SUCCESS)
        }
        Verdict::Refused { before, after } => {
            eprintln!(
                "tactile-train: refused: tactiled on prefix \"{prefix}\" refused model {hash} \
                 from {} (its refused-update count went from {before} to {after}) and keeps \
                 its old model; the reason is in the daemon's log (`journalctl -u tactiled`, or \
                 its stderr: \"model update refused\")",
                model.display()
            );
            Ok(ExitCode::from(EXIT_REFUSED))
        }
        Verdict::NoVerdict(why) => {
            let text = match why {
                NoVerdict::NoService => format!(
                    "no tactiled answered on prefix \"{prefix}\" within {secs} s (no service \
                     {}): nothing was sent; is tactiled running with the same [ipc] prefix? {check}",
                    names.control()
                ),
                NoVerdict::NoAnswer => format!(
                    "no tactiled answered on prefix \"{prefix}\" within {secs} s (service {} \
                     exists but nobody answered; tactiled may be starting, stuck, or killed \
                     without clean-up): nothing was sent; {check}",
                    names.control()
                ),
                NoVerdict::NotDelivered => format!(
                    "tactiled on prefix \"{prefix}\" answers, but nothing subscribed to {} within \
                     {secs} s, so the model reached nobody; {check}",
                    names.model_update()
                ),
                NoVerdict::Undecided => format!(
                    "tactiled on prefix \"{prefix}\" received model {hash} but gave no verdict \
                     within {secs} s (it neither runs it nor counted a refusal); see its log, and \
                     `tactilectl --prefix {prefix} model info` for the model it runs"
                ),
            };
            eprintln!("tactile-train: {text}");
            Ok(ExitCode::from(EXIT_NO_VERDICT))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_refused_count_is_read_from_the_stats_message() {
        let msg = "120 cycles, 0 deadline misses, 3 samples refused, 7 model updates refused";
        assert_eq!(refused_updates(msg), Some(7));
        assert_eq!(refused_updates("0 model updates refused"), Some(0));
        assert_eq!(
            refused_updates("1 cycles, 12345678901 model updates refused"),
            Some(12_345_678_901)
        );
        assert_eq!(refused_updates("model updates refused"), None);
        assert_eq!(refused_updates("x model updates refused"), None);
        assert_eq!(refused_updates("no model loaded"), None);
        assert_eq!(refused_updates(""), None);
    }

    #[test]
    fn bad_files_are_refused_locally_and_named() {
        let dir = std::env::temp_dir().join(format!("publish-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let junk = dir.join("junk.safetensors");
        std::fs::write(&junk, b"not a model").expect("write");
        let e = format!("{:#}", check_model_file(&junk).expect_err("junk"));
        assert!(
            e.contains("junk.safetensors") && e.contains("nothing was sent"),
            "{e}"
        );
        let missing = dir.join("missing.safetensors");
        let e = format!("{:#}", check_model_file(&missing).expect_err("missing"));
        assert!(e.contains("missing.safetensors"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
