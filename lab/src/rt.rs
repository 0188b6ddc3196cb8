//! What the operating system grants the real-time loop: SCHED_FIFO for the shard threads,
//! locked memory for the process, and CPU affinity. Each is asked for once at start and
//! falls back to normal scheduling with **one** warning (as ros2_control does), and what
//! was granted is kept in an [`RtStatus`] for `/healthz` and `/metrics`.
//!
//! - **SCHED_FIFO** ([`set_fifo`]): a shard sleeps to `spin_margin` before each deadline,
//!   so it never holds a core; the kernel's RT throttling (`sched_rt_runtime_us`) is the
//!   backstop. Needs CAP_SYS_NICE or an `RLIMIT_RTPRIO`.
//! - **mlockall** ([`lock_memory`]): `MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT`, so a page
//!   once touched is never paged out and never faults again inside a period (the loop's
//!   memory is touched before its first period). Untouched reservations, such as thread
//!   stacks and malloc arenas, are not committed: idle RSS 18.5 MB instead of 50.4 MB,
//!   and 94 MB instead of 149 MB with 300 sessions recording (`tests/probes/recorder.py`).
//!   Only when it cannot make later allocations fail: with CAP_IPC_LOCK, or an unlimited
//!   `RLIMIT_MEMLOCK`. Under a finite limit (8 MiB is the usual default for a user)
//!   `MCL_FUTURE` would turn the first allocation past the limit into an out-of-memory
//!   abort, so the server does not ask.
//! - **Affinity** ([`pin_current_thread`]): the shard threads may be pinned to a set of
//!   CPUs and everything else (the async runtime, the recorder, zenoh) kept off them
//!   ([`keep_off`]). By default the server does so where SCHED_FIFO is granted on two or
//!   more CPUs ([`auto_shard_cpus`]: the first CPU of two). Throughput work, design
//!   studies and batch runs, still uses every CPU of the process ([`process_cpus`],
//!   [`widen_current_thread`]): the shard preempts it on its own CPU.
//!
//! The syscalls go through `rustix`'s safe wrappers: the workspace forbids `unsafe`.

use pendulab_protocol::health::{RtPolicy, RtStatus};

/// What the server asks for.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtOptions {
    /// SCHED_FIFO priority of the shard threads (1..=99); 0 keeps the normal scheduler.
    pub priority: u8,
    /// Whether to lock the process's memory (`mlockall`) where that is safe.
    pub lock_memory: bool,
    /// CPUs the shard threads are pinned to; empty: not pinned.
    pub shard_cpus: Vec<usize>,
}

/// CAP_IPC_LOCK's bit in the capability sets (linux/capability.h).
const CAP_IPC_LOCK: u32 = 14;

/// Whether the process holds `cap` in its effective set (from `/proc/self/status`).
fn has_capability(cap: u32) -> bool {
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else {
        return false;
    };
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
        .is_some_and(|bits| bits & (1 << cap) != 0)
}

/// Locks the process's pages now and in future, where that cannot make an allocation
/// fail later; `Err` says why not.
#[cfg(target_os = "linux")]
pub fn lock_memory() -> Result<(), String> {
    use rustix::mm::{mlockall, MlockAllFlags};
    use rustix::process::{getrlimit, Resource};
    if !has_capability(CAP_IPC_LOCK) {
        if let Some(limit) = getrlimit(Resource::Memlock).current {
            return Err(format!(
                "no CAP_IPC_LOCK and RLIMIT_MEMLOCK is {} KiB: locking future pages would make \
                 allocations past it fail",
                limit / 1024
            ));
        }
    }
    // ONFAULT: a page is locked once touched, never before. Without it every new mapping
    // is committed whole at once — each thread's 2 MiB stack, each malloc arena's heap —
    // and a locked page can never be given back (madvise DONTNEED refuses locked pages),
    // so RSS only ever grows to the high-water mark of every mapping. Kernels before 4.4
    // lack the flag (EINVAL): lock as before there.
    let flags = MlockAllFlags::CURRENT | MlockAllFlags::FUTURE;
    mlockall(flags | MlockAllFlags::ONFAULT)
        .or_else(|_| mlockall(flags))
        .map_err(|e| format!("mlockall: {e}"))
}

#[cfg(not(target_os = "linux"))]
pub fn lock_memory() -> Result<(), String> {
    Err("mlockall is only used on Linux".into())
}

/// Puts the calling thread under SCHED_FIFO at `priority` (1..=99).
#[cfg(unix)]
pub fn set_fifo(priority: u8) -> Result<(), String> {
    use thread_priority::{
        set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy,
        ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    let value = ThreadPriorityValue::try_from(priority)?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(1) => {
            "EPERM: needs CAP_SYS_NICE or an RLIMIT_RTPRIO (e.g. `setcap cap_sys_nice+ep` on \
             the binary, or LimitRTPRIO= in its systemd unit)"
                .to_string()
        }
        e => format!("{e:?}"),
    })
}

#[cfg(not(unix))]
pub fn set_fifo(_priority: u8) -> Result<(), String> {
    Err("real-time priority is only supported on unix".into())
}

/// Whether a thread of this process would be granted SCHED_FIFO at `priority`: asked in a
/// throwaway thread, so the caller's own scheduling is left as it is.
pub fn fifo_allowed(priority: u8) -> bool {
    std::thread::Builder::new()
        .name("pendulab-rt-probe".into())
        .spawn(move || set_fifo(priority).is_ok())
        .ok()
        .and_then(|t| t.join().ok())
        .unwrap_or(false)
}

/// CPU numbers separated by commas (`0` or `0, 2`), as `--rt-cpus` and the bench's
/// `--client-cpus` take them; `None` unless every item is a number.
pub fn parse_cpus(list: &str) -> Option<Vec<usize>> {
    list.split(',')
        .map(|c| c.trim().parse::<usize>().ok())
        .collect()
}

/// The CPUs this thread may run on now.
#[cfg(target_os = "linux")]
pub fn current_cpus() -> Vec<usize> {
    match rustix::thread::sched_getaffinity(None) {
        Ok(set) => (0..rustix::thread::CpuSet::MAX_CPU)
            .filter(|&c| set.is_set(c))
            .collect(),
        Err(_) => Vec::new(),
    }
}

#[cfg(not(target_os = "linux"))]
pub fn current_cpus() -> Vec<usize> {
    Vec::new()
}

/// Pins the calling thread (and the threads it spawns after) to `cpus`.
#[cfg(target_os = "linux")]
pub fn pin_current_thread(cpus: &[usize]) -> Result<(), String> {
    let mut set = rustix::thread::CpuSet::new();
    for &c in cpus {
        if c >= rustix::thread::CpuSet::MAX_CPU {
            return Err(format!("CPU {c} is out of range"));
        }
        set.set(c);
    }
    rustix::thread::sched_setaffinity(None, &set).map_err(|e| format!("sched_setaffinity: {e}"))
}

#[cfg(not(target_os = "linux"))]
pub fn pin_current_thread(_cpus: &[usize]) -> Result<(), String> {
    Err("CPU affinity is only used on Linux".into())
}

/// The CPUs the process was started with, read before [`keep_off`] narrowed them.
static PROCESS_CPUS: std::sync::OnceLock<Vec<usize>> = std::sync::OnceLock::new();

/// Every CPU the process may use, the shards' included: where throughput work (design
/// studies, batch runs) may go. The calling thread's CPUs when [`keep_off`] never ran.
pub fn process_cpus() -> Vec<usize> {
    PROCESS_CPUS.get().cloned().unwrap_or_else(current_cpus)
}

/// A thread let onto every CPU of the process for a while; dropping it puts the thread
/// back on the CPUs it had.
#[derive(Debug)]
pub struct Widened(Option<Vec<usize>>);

/// Lets the calling thread (a blocking-pool thread running a batch run) onto the shards'
/// CPUs too: a SCHED_FIFO shard preempts it there at once, and a batch run on a 2-core
/// host keeps both cores, as it did before the shards were pinned.
pub fn widen_current_thread() -> Widened {
    let now = current_cpus();
    let all = process_cpus();
    if all.is_empty() || now == all || pin_current_thread(&all).is_err() {
        return Widened(None);
    }
    Widened(Some(now))
}

impl Drop for Widened {
    fn drop(&mut self) {
        if let Some(cpus) = self.0.take() {
            let _ = pin_current_thread(&cpus);
        }
    }
}

/// Keeps the calling thread, and every thread it starts from now on, off `shard_cpus`
/// (the async runtime, the recorder and zenoh are started after this in `main`). Nothing
/// is changed when that would leave no CPU. Returns the CPUs left to it.
pub fn keep_off(shard_cpus: &[usize]) -> Result<Vec<usize>, String> {
    let _ = PROCESS_CPUS.get_or_init(current_cpus);
    if shard_cpus.is_empty() {
        return Ok(current_cpus());
    }
    let rest: Vec<usize> = current_cpus()
        .into_iter()
        .filter(|c| !shard_cpus.contains(c))
        .collect();
    if rest.is_empty() {
        return Err(format!(
            "the shard CPUs {shard_cpus:?} are every CPU this process may use"
        ));
    }
    pin_current_thread(&rest)?;
    Ok(rest)
}

/// The CPUs the shard threads are pinned to when nothing is said (`--rt-cpus auto`): the
/// first `shards` of the CPUs this process may use, at most half of them, so the rest of
/// the server keeps at least as many; none on a single CPU.
///
/// Why pin: a VM's host may steal a vCPU whenever both are busy, and a stolen vCPU stalls
/// its SCHED_FIFO shard too; a shard alone on its CPU, with the runtime, the recorder and
/// zenoh on the others, keeps the guest from filling every CPU under client load (the
/// bench's fan-out scenario measures it; docs/performance.md has the figures). The first
/// CPU, not the last: the second is the one a VM's block device usually interrupts.
pub fn auto_shard_cpus(allowed: &[usize], shards: usize) -> Vec<usize> {
    if allowed.len() < 2 {
        return Vec::new();
    }
    let n = shards.clamp(1, allowed.len() / 2);
    allowed[..n].to_vec()
}

/// What each shard thread got at start.
#[derive(Debug, Clone, Default)]
pub struct ShardGrant {
    /// SCHED_FIFO was granted.
    pub fifo: bool,
    /// Why not, when it was asked for.
    pub fifo_error: Option<String>,
    /// Pinning failed (when asked for).
    pub pin_error: Option<String>,
}

/// Runs in each shard thread at its start: pinning first (so FIFO applies on its CPUs).
pub fn apply_to_shard(opts: &RtOptions) -> ShardGrant {
    let mut g = ShardGrant::default();
    if !opts.shard_cpus.is_empty() {
        g.pin_error = pin_current_thread(&opts.shard_cpus).err();
    }
    if opts.priority > 0 {
        match set_fifo(opts.priority) {
            Ok(()) => g.fifo = true,
            Err(e) => g.fifo_error = Some(e),
        }
    }
    g
}

/// Folds what the shards and the process got into one status, and logs one line: INFO
/// when everything asked for was granted, one WARN naming what was not and why.
pub fn summarize(
    opts: &RtOptions,
    grants: &[ShardGrant],
    mlock: Option<Result<(), String>>,
) -> RtStatus {
    let fifo = !grants.is_empty() && grants.iter().all(|g| g.fifo);
    let mut problems = Vec::new();
    if opts.priority > 0 && !fifo {
        let why = grants
            .iter()
            .find_map(|g| g.fifo_error.clone())
            .unwrap_or_else(|| "no shard started".into());
        problems.push(format!("SCHED_FIFO {} refused ({why})", opts.priority));
    }
    if let Some(e) = grants.iter().find_map(|g| g.pin_error.clone()) {
        problems.push(format!(
            "pinning the shards to CPUs {:?} failed ({e})",
            opts.shard_cpus
        ));
    }
    let mlockall = match &mlock {
        Some(Ok(())) => true,
        Some(Err(e)) => {
            problems.push(format!("memory not locked ({e})"));
            false
        }
        None => false,
    };
    let pinned = !opts.shard_cpus.is_empty() && grants.iter().all(|g| g.pin_error.is_none());
    let status = RtStatus {
        policy: if fifo {
            RtPolicy::Fifo
        } else {
            RtPolicy::Other
        },
        priority: if fifo { opts.priority } else { 0 },
        requested_priority: opts.priority,
        shards: grants.len(),
        mlockall,
        shard_cpus: if pinned {
            opts.shard_cpus.clone()
        } else {
            Vec::new()
        },
        warning: (!problems.is_empty()).then(|| problems.join("; ")),
    };
    match &status.warning {
        Some(w) => tracing::warn!(
            "real-time: {w}; the shards run under normal scheduling where refused, and \
             deadline misses will be more frequent under load (see /healthz → rt)"
        ),
        None => tracing::info!(
            policy = status.policy.as_str(),
            priority = status.priority,
            mlockall = status.mlockall,
            shards = status.shards,
            shard_cpus = ?status.shard_cpus,
            "real-time"
        ),
    }
    status
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_pins_the_shards_to_at_most_half_of_the_cpus_and_never_the_only_one() {
        assert_eq!(auto_shard_cpus(&[], 1), Vec::<usize>::new());
        assert_eq!(auto_shard_cpus(&[3], 1), Vec::<usize>::new());
        assert_eq!(auto_shard_cpus(&[0, 1], 1), vec![0]);
        // A process under taskset keeps to its own CPUs.
        assert_eq!(auto_shard_cpus(&[2, 5], 1), vec![2]);
        assert_eq!(auto_shard_cpus(&[0, 1, 2], 1), vec![0]);
        assert_eq!(auto_shard_cpus(&[0, 1, 2, 3], 2), vec![0, 1]);
        // More shards than half the CPUs share that half; the rest keeps the other.
        assert_eq!(auto_shard_cpus(&[0, 1, 2, 3], 4), vec![0, 1]);
        assert_eq!(auto_shard_cpus(&[0, 1], 2), vec![0]);
    }

    #[test]
    fn one_status_names_what_was_refused() {
        let opts = RtOptions {
            priority: 50,
            lock_memory: true,
            shard_cpus: vec![],
        };
        let refused = ShardGrant {
            fifo: false,
            fifo_error: Some("EPERM".into()),
            pin_error: None,
        };
        let s = summarize(
            &opts,
            &[refused.clone(), refused],
            Some(Err("limit".into())),
        );
        assert_eq!(s.policy, RtPolicy::Other);
        assert_eq!(s.priority, 0);
        assert_eq!(s.requested_priority, 50);
        assert!(!s.mlockall);
        let w = s.warning.unwrap_or_default();
        assert!(
            w.contains("SCHED_FIFO 50 refused (EPERM)") && w.contains("limit"),
            "{w}"
        );
        let granted = ShardGrant {
            fifo: true,
            ..ShardGrant::default()
        };
        let s = summarize(&opts, &[granted], Some(Ok(())));
        assert_eq!(
            (s.policy, s.priority, s.mlockall),
            (RtPolicy::Fifo, 50, true)
        );
        assert!(s.warning.is_none());
        let off = summarize(&RtOptions::default(), &[ShardGrant::default()], None);
        assert_eq!((off.policy, off.warning), (RtPolicy::Other, None));
    }

    #[test]
    fn this_thread_has_cpus() {
        if cfg!(target_os = "linux") {
            assert!(!current_cpus().is_empty());
        }
    }
}
