//! What the operating system may grant a real-time loop: locked memory, SCHED_FIFO, a CPU of its
//! own. Each returns why not when it is refused, and the daemon warns and runs anyway.

/// What the operating system refused, why, and what to change.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {error}{hint}")]
pub struct Refused {
    /// What was asked (`mlockall`, `SCHED_FIFO priority 80`, ...).
    pub what: String,
    /// The system's answer.
    pub error: std::io::Error,
    /// What to change (empty when there is nothing to say).
    pub hint: &'static str,
}

impl Refused {
    fn last(what: String, hint: &'static str) -> Self {
        Self {
            what,
            error: std::io::Error::last_os_error(),
            hint,
        }
    }
}

/// `mlockall(MCL_CURRENT)`: keep what is mapped now (code, heap, the shared memory of the ports)
/// in RAM. Not `MCL_FUTURE`: connecting to a restarted peer maps new shared memory, which a small
/// `RLIMIT_MEMLOCK` would then refuse.
pub fn lock_memory() -> Result<(), Refused> {
    // SAFETY: mlockall takes flags only.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT) };
    if rc == 0 {
        Ok(())
    } else {
        Err(Refused::last(
            "mlockall".into(),
            " (raise LimitMEMLOCK in the unit, or run with CAP_IPC_LOCK)",
        ))
    }
}

/// SCHED_FIFO at `priority` for the calling thread.
pub fn sched_fifo(priority: u8) -> Result<(), Refused> {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(Refused::last(
            format!("SCHED_FIFO priority {priority}"),
            " (set LimitRTPRIO in the unit, or CAP_SYS_NICE)",
        ))
    }
}

/// Pin the calling thread to `cpu`.
pub fn pin_to_cpu(cpu: u16) -> Result<(), Refused> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it for cpu < 1024.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(usize::from(cpu), &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(Refused::last(format!("pinning to CPU {cpu}"), ""))
    }
}

/// The resident set size of this process (bytes), from `/proc/self/statm`.
pub fn rss_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = text.split_whitespace().nth(1)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    Some(pages * u64::try_from(page).ok()?)
}
