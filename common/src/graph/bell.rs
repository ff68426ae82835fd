//! Doorbells and waiting: a sender rings, a receiver blocks on its
//! inboxes in a [`Waiter`] and uses no CPU until a message arrives.

use super::*;

/// The event ids the graph's doorbells carry.
pub(super) const SENT: EventId = EventId::new(0);
pub(super) const ATTACHED: EventId = EventId::new(1);

/// The longest a [`Waiter`] blocks without a ring.
pub const TICK: Duration = Duration::from_secs(1);

/// How long [`Waiter::wait_for`] polls, yielding the CPU between polls,
/// before it sleeps, in a process that may run on more than one CPU: an
/// answer from another CPU within this time is taken without a wake-up
/// (the kernel's wake-up of a sleeping process across CPUs is most of an
/// event-driven round trip on a virtual machine; `launch ipc-bench`
/// measures both, docs/graph.md has the figures). A process pinned to
/// one CPU sleeps at once: the partner it waits for shares that CPU (the
/// graph's simulator and actors on a 2-CPU machine), and polling only
/// delayed it. A process without messages for this long sleeps, so an
/// idle graph still uses no CPU.
pub const SPIN: Duration = Duration::from_micros(100);

/// What an [`Inbox`] heard since it was last drained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rang {
    /// A message was sent.
    pub sent: bool,
    /// A sender attached (its notifier was created).
    pub attached: bool,
}

/// The sending side of a doorbell: rung after each message.
pub struct Bell {
    pub(super) notifier: Notifier<ipc::Service>,
    pub(super) _service: EventService<ipc::Service>,
}

impl std::fmt::Debug for Bell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bell").finish_non_exhaustive()
    }
}

impl Bell {
    /// Wakes every receiver waiting on this doorbell. A receiver that
    /// has not drained its inbox for long is already awake to come, so a
    /// full buffer is no loss, and a receiver gone is none either.
    pub fn ring(&self) {
        let _ = self.notifier.notify_with_custom_event_id(SENT);
    }
}

/// The receiving side of a doorbell.
pub struct Inbox {
    pub(super) listener: Listener<ipc::Service>,
    pub(super) _service: EventService<ipc::Service>,
}

impl std::fmt::Debug for Inbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Inbox").finish_non_exhaustive()
    }
}

impl Inbox {
    /// What was heard since the last drain; does not block. Drain an inbox
    /// before the messages it announces, so a message sent after the drain
    /// rings again.
    pub fn drain(&self) -> Rang {
        let mut rang = Rang::default();
        let _ = self.listener.try_wait(|e| {
            if e.id == SENT {
                rang.sent = true;
            } else if e.id == ATTACHED {
                rang.attached = true;
            }
        });
        rang
    }
}

/// Blocks a process on its inboxes (an iceoryx2 `WaitSet`).
pub struct Waiter {
    waitset: WaitSet<ipc::Service>,
    /// [`SPIN`], or nothing on a single CPU.
    spin: Duration,
}

impl std::fmt::Debug for Waiter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Waiter").finish_non_exhaustive()
    }
}

/// An inbox attached to a [`Waiter`]; detached when dropped.
pub type Attached<'w, 'i> = WaitSetGuard<'w, 'i, ipc::Service>;

impl Waiter {
    pub fn new() -> Result<Self, GraphError> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(ipc("waitset"))?;
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        Ok(Self {
            waitset,
            spin: if cpus > 1 { SPIN } else { Duration::ZERO },
        })
    }

    /// Wakes [`Waiter::wait`] when `inbox` is rung, while the guard lives.
    pub fn attach<'w, 'i>(&'w self, inbox: &'i Inbox) -> Result<Attached<'w, 'i>, GraphError> {
        self.waitset
            .attach_notification(&inbox.listener)
            .map_err(ipc("waitset attach"))
    }

    /// [`Waiter::wait`], but first polls `ready` (a subscriber has
    /// samples, say) for up to [`SPIN`], yielding the CPU between polls,
    /// where this process may run on more than one CPU.
    pub fn wait_for(
        &self,
        mut ready: impl FnMut() -> bool,
        timeout: Duration,
    ) -> Result<bool, GraphError> {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < self.spin {
            if ready() {
                return Ok(true);
            }
            std::thread::yield_now();
        }
        self.wait(timeout)
    }

    /// Blocks until an attached inbox is rung or `timeout` passes (drain
    /// the inboxes afterwards); false when the process was asked to stop
    /// (SIGINT or SIGTERM).
    pub fn wait(&self, timeout: Duration) -> Result<bool, GraphError> {
        match self
            .waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
        {
            Ok(WaitSetRunResult::TerminationRequest) => Ok(false),
            // Any signal cuts the wait short (SIGCONT after a stop, say);
            // asked again without waiting, the waitset says whether it
            // was SIGINT or SIGTERM (it checks those first).
            Ok(WaitSetRunResult::Interrupt) => Ok(!matches!(
                self.waitset.wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::ZERO
                ),
                Ok(WaitSetRunResult::TerminationRequest)
            )),
            Ok(_) => Ok(true),
            Err(e) => Err(ipc("waitset wait")(e)),
        }
    }
}
