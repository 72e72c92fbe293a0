//! What `/proc` says about another process: resident memory and CPU time, and of one thread
//! around each sample: how long it waited for a CPU and where it ran ([`ThreadClock`]).

use std::fs::File;
use std::os::unix::fs::FileExt;

/// Resident set size of process `pid` (bytes), from `/proc/PID/statm`.
pub fn rss_bytes(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/statm")).ok()?;
    let pages: u64 = text.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * page_size()?)
}

/// User plus system CPU time of process `pid` (all its threads) so far (s), from
/// `/proc/PID/stat`.
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: fields after its ')'.
    let rest = &text[text.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // After ')': state is field 3, so utime (14) and stime (15) are at 11 and 12.
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) as f64 / clock_ticks()?)
}

/// The whole machine's CPU time so far (s, summed over CPUs): `(steal, all)`, from the `cpu`
/// line of `/proc/stat`. Steal is time a virtual CPU was ready but the hypervisor ran something
/// else: in a VM, the share of the wall time the guest did not get.
pub fn machine_cpu_seconds() -> Option<(f64, f64)> {
    let text = std::fs::read_to_string("/proc/stat").ok()?;
    let line = text.lines().find(|l| l.starts_with("cpu "))?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal (guest times are inside user).
    let steal = *v.get(7)?;
    let all: u64 = v.iter().take(8).sum();
    let t = clock_ticks()?;
    Some((steal as f64 / t, all as f64 / t))
}

/// One thread's scheduler accounting, read again and again from files kept open (a read of an
/// open procfs file is a few microseconds: cheap enough around every sample).
pub struct ThreadClock {
    schedstat: File,
    stat: File,
    buf: Vec<u8>,
}

/// What [`ThreadClock::read`] saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ThreadTimes {
    /// CPU time the thread has run (ns).
    pub run_ns: u64,
    /// Time it was runnable but waited for a CPU (ns): another task or the hypervisor had it.
    pub wait_ns: u64,
    /// The CPU it last ran on.
    pub cpu: u32,
    /// Its state: `R` running or runnable, `S` sleeping, `D` in an uninterruptible wait, ...
    pub state: u8,
}

impl ThreadClock {
    /// Thread `tid` of process `pid` (`tid == pid`: the main thread). `None` when the thread is
    /// gone or the kernel keeps no scheduler statistics (`CONFIG_SCHEDSTATS`).
    pub fn open(pid: u32, tid: u32) -> Option<Self> {
        let dir = format!("/proc/{pid}/task/{tid}");
        Some(Self {
            schedstat: File::open(format!("{dir}/schedstat")).ok()?,
            stat: File::open(format!("{dir}/stat")).ok()?,
            buf: vec![0; 1024],
        })
    }

    /// The thread's times now.
    pub fn read(&mut self) -> Option<ThreadTimes> {
        let n = self.schedstat.read_at(&mut self.buf, 0).ok()?;
        let text = std::str::from_utf8(&self.buf[..n]).ok()?;
        let mut f = text.split_whitespace().map(|x| x.parse::<u64>().ok());
        let (run_ns, wait_ns) = (f.next()??, f.next()??);
        let n = self.stat.read_at(&mut self.buf, 0).ok()?;
        let text = std::str::from_utf8(&self.buf[..n]).ok()?;
        // After the ')' of the command name: state is field 3, processor field 39.
        let rest = &text[text.rfind(')')? + 1..];
        let mut fields = rest.split_whitespace();
        let state = *fields.next()?.as_bytes().first()?;
        let cpu = fields.nth(35)?.parse().ok()?;
        Some(ThreadTimes {
            run_ns,
            wait_ns,
            cpu,
            state,
        })
    }
}

/// The thread of process `pid` named `name` (its `comm`), if there is one.
pub fn thread_named(pid: u32, name: &str) -> Option<u32> {
    for entry in std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
    {
        let Ok(tid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let comm = std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/comm"));
        if comm.is_ok_and(|c| c.trim_end() == name) {
            return Some(tid);
        }
    }
    None
}

/// The calling thread's id.
pub fn this_thread() -> u32 {
    // SAFETY: gettid has no preconditions.
    (unsafe { libc::gettid() }) as u32
}

fn page_size() -> Option<u64> {
    // SAFETY: sysconf has no preconditions.
    u64::try_from(unsafe { libc::sysconf(libc::_SC_PAGESIZE) }).ok()
}

fn clock_ticks() -> Option<f64> {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    (t > 0).then_some(t as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_has_memory_and_cpu_time() {
        let me = std::process::id();
        assert!(rss_bytes(me).is_some_and(|b| b > 0));
        let mut x = 0u64;
        for i in 0..5_000_000u64 {
            x = x.wrapping_add(i * i);
        }
        std::hint::black_box(x);
        assert!(cpu_seconds(me).is_some_and(|s| s >= 0.0));
        assert!(rss_bytes(u32::MAX).is_none());
        assert!(machine_cpu_seconds().is_some_and(|(steal, all)| steal >= 0.0 && all > 0.0));
    }

    #[test]
    fn a_threads_clock_counts_its_run_time_and_names_its_cpu() {
        let Some(mut clock) = ThreadClock::open(std::process::id(), this_thread()) else {
            // A kernel without scheduler statistics: nothing to read (the benchmark says so).
            assert!(!std::path::Path::new("/proc/self/schedstat").exists());
            return;
        };
        let before = clock.read().expect("schedstat and stat read");
        let mut x = 0u64;
        for i in 0..20_000_000u64 {
            x = x.wrapping_add(i ^ (i >> 3));
        }
        std::hint::black_box(x);
        let after = clock.read().expect("schedstat and stat read again");
        assert!(after.run_ns > before.run_ns, "{before:?} then {after:?}");
        assert!(after.wait_ns >= before.wait_ns);
        // Reading its own statistics, the thread is running.
        assert_eq!(after.state, b'R', "{after:?}");
        // SAFETY: sysconf has no preconditions.
        let cpus = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
        assert!(i64::from(after.cpu) < cpus, "cpu {} of {cpus}", after.cpu);
        assert!(thread_named(std::process::id(), "no-such-thread-name").is_none());
    }
}
