//! Writes a state file (a worker's checkpoint, a source's position) on a
//! thread of its own.
//!
//! Why: such a file is written atomically and synced (a temporary file,
//! `fsync`, a rename), which on a busy disk took 0.4-100 ms (6 ms on
//! average, measured at full speed: 600 checkpoints in a 4 s replay held
//! the worker's event loop, and the whole pipeline behind it, about 40 % of
//! the time). The caller hands the state over and goes on.
//!
//! At most one state is written at a time and none waits behind it:
//! handing one over while the previous is still being written waits for
//! that write first. So the file is at most one state older than the
//! newest handed over (never an unbounded backlog: a restarted worker must
//! not ask for samples older than acquisition keeps, a restarted source
//! must not resend more than a worker recognises as resent).
//! [`SaveThread::wait_idle`] waits until everything handed over is written;
//! [`SaveThread::finish`] (and dropping) also stops the thread.

use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

struct Slot<T> {
    /// The state to write next.
    next: Option<T>,
    /// A write is in progress.
    busy: bool,
    /// No more states: write what is there and stop.
    closed: bool,
}

type Shared<T> = Arc<(Mutex<Slot<T>>, Condvar)>;

/// A state file's writer thread.
pub struct SaveThread<T: Send + 'static> {
    shared: Shared<T>,
    thread: Option<JoinHandle<()>>,
}

impl<T: Send + 'static> std::fmt::Debug for SaveThread<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SaveThread").finish_non_exhaustive()
    }
}

impl<T: Send + 'static> SaveThread<T> {
    /// Starts the thread `name`, which writes each state handed over with
    /// `save` (which reports its own failures).
    pub fn start(name: &str, save: impl Fn(&T) + Send + 'static) -> std::io::Result<Self> {
        let shared: Shared<T> = Arc::new((
            Mutex::new(Slot {
                next: None,
                busy: false,
                closed: false,
            }),
            Condvar::new(),
        ));
        let s = shared.clone();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || write_loop(&s, save))?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// Hands `state` over to be written, after the write in progress (if
    /// any) has finished.
    pub fn submit(&self, state: T) {
        if let Some(mut slot) = self.idle_slot() {
            slot.next = Some(state);
            self.shared.1.notify_all();
        }
    }

    /// Waits until everything handed over is written.
    pub fn wait_idle(&self) {
        let _ = self.idle_slot();
    }

    /// The slot, locked, once nothing is being written or waits to be
    /// (`None`: the writer thread panicked holding the lock).
    fn idle_slot(&self) -> Option<std::sync::MutexGuard<'_, Slot<T>>> {
        let (lock, cv) = &*self.shared;
        let mut slot = lock.lock().ok()?;
        while slot.busy || slot.next.is_some() {
            slot = cv.wait(slot).ok()?;
        }
        Some(slot)
    }

    /// Waits until everything handed over is written, and stops the
    /// thread.
    pub fn finish(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        {
            let (lock, cv) = &*self.shared;
            if let Ok(mut slot) = lock.lock() {
                slot.closed = true;
                cv.notify_all();
            }
        }
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::error!("a state file's writer thread panicked");
            }
        }
    }
}

impl<T: Send + 'static> Drop for SaveThread<T> {
    fn drop(&mut self) {
        self.stop();
    }
}

fn write_loop<T>(shared: &(Mutex<Slot<T>>, Condvar), save: impl Fn(&T)) {
    let (lock, cv) = shared;
    loop {
        let state = {
            let Ok(mut slot) = lock.lock() else {
                return;
            };
            while slot.next.is_none() && !slot.closed {
                slot = match cv.wait(slot) {
                    Ok(s) => s,
                    Err(_) => return,
                };
            }
            match slot.next.take() {
                Some(s) => {
                    slot.busy = true;
                    s
                }
                None => return,
            }
        };
        save(&state);
        let Ok(mut slot) = lock.lock() else {
            return;
        };
        slot.busy = false;
        cv.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    #[test]
    fn everything_handed_over_is_written_in_order_before_finish_returns() {
        let written = Arc::new(Mutex::new(Vec::new()));
        let w = written.clone();
        let t = SaveThread::start("test-save", move |v: &u64| {
            std::thread::sleep(std::time::Duration::from_micros(200));
            if let Ok(mut g) = w.lock() {
                g.push(*v);
            }
        })
        .expect("start");
        for v in 0..50u64 {
            t.submit(v);
        }
        t.wait_idle();
        assert_eq!(written.lock().expect("lock").last(), Some(&49));
        t.submit(50);
        t.finish();
        let got = written.lock().expect("lock").clone();
        // One at a time, none skipped, in order.
        assert_eq!(got, (0..=50).collect::<Vec<u64>>());
        // Dropped without finish: written all the same.
        let n = Arc::new(AtomicU64::new(0));
        let m = n.clone();
        let t = SaveThread::start("test-save", move |v: &u64| m.store(*v, Ordering::SeqCst))
            .expect("start");
        t.submit(7);
        drop(t);
        assert_eq!(n.load(Ordering::SeqCst), 7);
    }
}
