//! Real-time set-up of the control loop's thread: its memory locked (no
//! page fault mid-trial) and SCHED_FIFO above every ordinary thread.

/// The priority the loop asks for (1–99; kernel threads of interrupt
/// handlers run at 50).
pub const LOOP_PRIORITY: u8 = 80;

/// What the kernel granted the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RealtimeGrant {
    pub sched_fifo: bool,
    pub memory_locked: bool,
}

/// Locks the process's memory and gives the calling thread SCHED_FIFO.
/// Both need privileges (CAP_IPC_LOCK, CAP_SYS_NICE or an rtprio limit);
/// without them the loop still runs, on ordinary scheduling: what was
/// granted, and a warning that says what was refused.
pub fn prepare_realtime() -> (RealtimeGrant, Option<String>) {
    let mut refused = Vec::new();
    let mut grant = RealtimeGrant::default();
    match rustix::mm::mlockall(
        rustix::mm::MlockAllFlags::CURRENT | rustix::mm::MlockAllFlags::FUTURE,
    ) {
        Ok(()) => grant.memory_locked = true,
        Err(err) => refused.push(format!("mlockall: {err}")),
    }
    match set_fifo() {
        Ok(()) => grant.sched_fifo = true,
        Err(err) => refused.push(format!("SCHED_FIFO priority {LOOP_PRIORITY}: {err}")),
    }
    let warning = (!refused.is_empty()).then(|| {
        format!(
            "the control loop runs without real-time guarantees ({}); run as root, or grant CAP_SYS_NICE and CAP_IPC_LOCK (or `ulimit -r 99 -l unlimited`), for a robot",
            refused.join("; ")
        )
    });
    (grant, warning)
}

#[cfg(unix)]
fn set_fifo() -> Result<(), String> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let value = ThreadPriorityValue::try_from(LOOP_PRIORITY).map_err(|err| err.to_string())?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|err| format!("{err:?}"))
}

#[cfg(not(unix))]
fn set_fifo() -> Result<(), String> {
    Err("not a Unix system".to_owned())
}
