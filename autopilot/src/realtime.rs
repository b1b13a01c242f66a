//! Real-time scheduling for the control loop: `SCHED_FIFO` at a chosen priority and locked
//! memory, as PX4 runs its control tasks on Linux (`px4_task_spawn_cmd` with `SCHED_FIFO` and
//! per-task priorities, PX4-Autopilot `platforms/posix/src/px4/common/tasks.cpp`).
//!
//! Under the default time-sharing scheduler a loop woken every 4 ms (250 Hz) can be made to
//! wait behind other runnable tasks: on a 2-core machine running the simulator beside it,
//! roughly one tick in a thousand finished after its slot. A `SCHED_FIFO` thread preempts
//! every time-sharing task as soon as its timer fires. Threads spawned afterwards (the link
//! reader) inherit the policy, so call [`enter`] before starting them.
//!
//! Needs `CAP_SYS_NICE` (or root, or an `RLIMIT_RTPRIO` of at least the priority); without
//! it the request is refused and the caller goes on at normal priority, saying so.

/// What [`enter`] achieved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Realtime {
    /// The `SCHED_FIFO` priority now in force.
    pub priority: i32,
    /// Whether all current and future pages are locked in memory (no page-fault stalls);
    /// `Err` says why not (e.g. a low `RLIMIT_MEMLOCK`). Not locking is not fatal.
    pub memory_locked: Result<(), String>,
}

/// Valid `SCHED_FIFO` priorities on Linux (sched(7)).
pub const PRIORITY_RANGE: std::ops::RangeInclusive<i32> = 1..=99;

/// Switches the calling thread to `SCHED_FIFO` at `priority` and locks memory. `Err` says
/// why the scheduler refused (the thread's policy is then unchanged).
#[cfg(target_os = "linux")]
pub fn enter(priority: i32) -> Result<Realtime, String> {
    if !PRIORITY_RANGE.contains(&priority) {
        return Err(format!(
            "priority {priority} is outside SCHED_FIFO's {}..={}",
            PRIORITY_RANGE.start(),
            PRIORITY_RANGE.end()
        ));
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pid 0 is the calling thread; `param` is a valid, initialised sched_param that
    // outlives the call.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        let e = std::io::Error::last_os_error();
        let hint = if e.raw_os_error() == Some(libc::EPERM) {
            " (needs CAP_SYS_NICE, root, or `ulimit -r` at least the priority)"
        } else {
            ""
        };
        return Err(format!("SCHED_FIFO {priority} refused: {e}{hint}"));
    }
    // SAFETY: mlockall takes flags only and has no memory-safety preconditions.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    let memory_locked = if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "mlockall: {} (pages may fault in)",
            std::io::Error::last_os_error()
        ))
    };
    Ok(Realtime {
        priority,
        memory_locked,
    })
}

/// Not Linux: real-time scheduling is not offered.
#[cfg(not(target_os = "linux"))]
pub fn enter(priority: i32) -> Result<Realtime, String> {
    Err(format!(
        "SCHED_FIFO {priority}: real-time scheduling is only implemented on Linux"
    ))
}

/// The calling thread's scheduling policy, as `sched_getscheduler` reports it.
#[cfg(target_os = "linux")]
pub fn current_policy_is_fifo() -> bool {
    // SAFETY: no preconditions; pid 0 is the calling thread.
    unsafe { libc::sched_getscheduler(0) == libc::SCHED_FIFO }
}

/// Puts the calling thread back under the default time-sharing scheduler (`SCHED_OTHER`,
/// sched(7)): for work that must not compete with the control loop, such as loading a policy
/// for a hot swap, in a thread that inherited `SCHED_FIFO` from it. Does nothing otherwise.
#[cfg(target_os = "linux")]
pub fn leave() {
    if !current_policy_is_fifo() {
        return;
    }
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; `param` is valid for the call. Lowering one's own
    // priority needs no privilege; a failure leaves the thread as it was.
    let _ = unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
}

/// Not Linux: nothing to leave.
#[cfg(not(target_os = "linux"))]
pub fn leave() {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_priority_is_refused_with_the_range() {
        let e = enter(0).unwrap_err();
        assert!(e.contains("1..=99"), "{e}");
        let e = enter(100).unwrap_err();
        assert!(e.contains("outside"), "{e}");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn enter_switches_a_thread_or_says_why_not() {
        // In a thread of its own so the test runner's threads keep their policy.
        std::thread::spawn(|| match enter(5) {
            Ok(rt) => {
                assert_eq!(rt.priority, 5);
                assert!(current_policy_is_fifo());
                // Threads spawned now inherit SCHED_FIFO.
                assert!(std::thread::spawn(current_policy_is_fifo).join().unwrap());
            }
            Err(e) => {
                assert!(e.contains("SCHED_FIFO 5 refused"), "{e}");
                assert!(!current_policy_is_fifo());
            }
        })
        .join()
        .unwrap();
    }
}
