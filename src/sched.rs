//! Scheduling priority of the threads a cell's latency depends on.
//!
//! Every durable write waits for two threads, the writer and the WAL's
//! sync thread (see [`crate::db::writer`]), and a control loop's requests
//! are served by the control listener's thread (`--control-listen`). On a
//! machine whose cores are busy (other clients' requests, other programs),
//! each hand-over to one of them waits for that thread's turn on a core.
//! `--critical-nice N` gives these threads the nice value `N` (Linux
//! counts it per thread): a negative one lets the scheduler run them ahead
//! of the request handlers and of other programs. Lowering a nice value
//! needs `CAP_SYS_NICE` (e.g. root with `docker run --cap-add SYS_NICE`);
//! [`check`] finds out at startup, so a setting that cannot take effect
//! stops the server instead of being ignored.
//!
//! A nice value only weighs a thread's share of the cores: under the
//! kernel's fair scheduler a woken critical thread may still wait for the
//! slice of a handler or another program to end. `--critical-realtime P`
//! puts the control listener's threads (its own and its CPU threads) in
//! the real-time class (`SCHED_FIFO` at priority P, 1 to 99, with
//! `SCHED_RESET_ON_FORK`, so a thread one of them starts, a database
//! connection's say, is an ordinary thread again): one that wakes takes a
//! core at once from any ordinary thread, as a robot's control software is
//! scheduled, and an estimate on the control listener runs to its end
//! ahead of the other clients' requests on its core. It needs the same
//! privilege (`CAP_SYS_NICE`, and a real-time budget: the kernel's
//! `sched_rt_runtime_us`, or a container's); the kernel's throttling of
//! the real-time class (by default 950 ms in every second) keeps the rest
//! of the machine running even if one of them were to spin.
//!
//! The writer and the sync thread are left to `--critical-nice`: with them
//! in the real-time class too (likely because the writer then runs each
//! group as soon as its first job arrives, in smaller groups: the server
//! wrote 35–37 kB per upload instead of 28, the group sizes themselves
//! were not counted), fresh uploads at 64 clients fell
//! from 5,786–5,905 /s to 3,968–4,532 /s, at 316–342 µs of server CPU per
//! upload instead of 240–247 µs (load bench, 25 Dec, two alternating
//! pairs of runs; 8–10% of the CPU stolen by the hypervisor in the
//! real-time runs' upload phases against 3%, so part of it may be the
//! machine).

use std::sync::OnceLock;

/// The nice value for the critical threads, set once by `serve`.
static CRITICAL_NICE: OnceLock<i32> = OnceLock::new();
/// The real-time priority for the control listener's threads, set once by
/// `serve`.
static CRITICAL_REALTIME: OnceLock<i32> = OnceLock::new();

/// Why a nice value could not be set.
#[derive(Debug, thiserror::Error)]
pub enum NiceError {
    /// The OS refused it (typically `EPERM`/`EACCES` without
    /// `CAP_SYS_NICE`).
    #[error("setpriority({nice}) failed: {source}")]
    Refused { nice: i32, source: std::io::Error },
    /// The OS refused the real-time class (typically `EPERM` without
    /// `CAP_SYS_NICE` or without a real-time budget).
    #[error("sched_setscheduler(SCHED_FIFO, {priority}) failed: {source}")]
    RealtimeRefused {
        priority: i32,
        source: std::io::Error,
    },
    /// Not a Linux build: threads have no nice value of their own.
    #[error("per-thread scheduling is only supported on Linux")]
    Unsupported,
}

/// Puts the calling thread in the real-time class: `SCHED_FIFO` at
/// `priority` (1 to 99), with `SCHED_RESET_ON_FORK` (threads it starts
/// are ordinary ones).
#[cfg(target_os = "linux")]
pub fn set_current_thread_realtime(priority: i32) -> Result<(), NiceError> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid `sched_param`; pid 0 is the calling
    // thread, the only one changed.
    let rc = unsafe {
        libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(NiceError::RealtimeRefused {
            priority,
            source: std::io::Error::last_os_error(),
        })
    }
}

/// Puts the calling thread in the real-time class.
#[cfg(not(target_os = "linux"))]
pub fn set_current_thread_realtime(_priority: i32) -> Result<(), NiceError> {
    Err(NiceError::Unsupported)
}

/// Whether the real-time class at `priority` can be given to a thread of
/// this process (tried on a thread made for it, as [`check`]).
pub fn check_realtime(priority: i32) -> Result<(), NiceError> {
    on_a_thread_of_its_own(move || set_current_thread_realtime(priority))
}

/// Runs `set` on a thread made for it, which then ends, so no other
/// thread is touched.
fn on_a_thread_of_its_own(
    set: impl FnOnce() -> Result<(), NiceError> + Send + 'static,
) -> Result<(), NiceError> {
    std::thread::spawn(set)
        .join()
        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
}

/// Records the real-time `priority` for the control listener's threads
/// started from now on (once per process; a second call is ignored).
pub fn set_critical_realtime(priority: i32) {
    let _ = CRITICAL_REALTIME.set(priority);
}

/// Sets the calling thread's nice value.
#[cfg(target_os = "linux")]
pub fn set_current_thread_nice(nice: i32) -> Result<(), NiceError> {
    // SAFETY: `gettid` has no preconditions; `setpriority` on our own
    // thread id only changes that thread's nice value.
    let rc = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS as _, tid, nice)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(NiceError::Refused {
            nice,
            source: std::io::Error::last_os_error(),
        })
    }
}

/// Sets the calling thread's nice value.
#[cfg(not(target_os = "linux"))]
pub fn set_current_thread_nice(_nice: i32) -> Result<(), NiceError> {
    Err(NiceError::Unsupported)
}

/// Whether `nice` can be given to a thread of this process: tried on a
/// thread made for it, which then ends, so no other thread is touched.
pub fn check(nice: i32) -> Result<(), NiceError> {
    on_a_thread_of_its_own(move || set_current_thread_nice(nice))
}

/// Records `nice` for the critical threads started from now on (once per
/// process; a second call is ignored).
pub fn set_critical_nice(nice: i32) {
    let _ = CRITICAL_NICE.set(nice);
}

fn warn_kept(e: NiceError) {
    let thread = std::thread::current();
    tracing::warn!(thread = thread.name().unwrap_or("?"), error = %e,
        "the critical thread keeps its scheduling");
}

/// Called by each critical thread when it starts: takes the nice value
/// recorded by [`set_critical_nice`], if any. [`check`] ran first, so a
/// refusal here is unexpected; it is logged, and the thread runs on.
pub fn enter_critical_thread() {
    if let Some(&nice) = CRITICAL_NICE.get() {
        if let Err(e) = set_current_thread_nice(nice) {
            warn_kept(e);
        }
    }
}

/// Called by the control listener's threads (its own and its CPU
/// threads) when they start: [`enter_critical_thread`], then the real-time
/// priority recorded by [`set_critical_realtime`], if any ([`check_realtime`]
/// ran first; a refusal here is logged, and the thread runs on).
pub fn enter_control_thread() {
    enter_critical_thread();
    if let Some(&priority) = CRITICAL_REALTIME.get() {
        if let Err(e) = set_current_thread_realtime(priority) {
            warn_kept(e);
        }
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    /// The calling thread's nice value.
    fn current_thread_nice() -> std::io::Result<i32> {
        // SAFETY: as above; `getpriority` may return -1 legitimately, so errno
        // is cleared first and read after.
        unsafe {
            let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
            *libc::__errno_location() = 0;
            let n = libc::getpriority(libc::PRIO_PROCESS as _, tid);
            let err = std::io::Error::last_os_error();
            if n == -1 && err.raw_os_error() != Some(0) {
                return Err(err);
            }
            Ok(n)
        }
    }

    #[test]
    fn a_thread_raises_its_nice_value_without_touching_the_others() {
        let before = current_thread_nice().unwrap();
        // Raising a nice value (lowering the priority) needs no privilege.
        let target = (before + 3).min(19);
        let seen = std::thread::spawn(move || {
            set_current_thread_nice(target).unwrap();
            current_thread_nice().unwrap()
        })
        .join()
        .unwrap();
        assert_eq!(seen, target);
        assert_eq!(current_thread_nice().unwrap(), before);
        assert!(check(target).is_ok());
    }
}
