//! The bounded hand-over between the async intake and the worker thread.
//!
//! The intake never blocks a thread: under `latest` a push into a full queue evicts
//! the oldest frame (returned so that it can be reported as dropped); under `all` the
//! intake awaits room asynchronously. The worker blocks on a condition variable, on
//! its own thread.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard};
use tokio::sync::Notify;

struct State<T> {
    items: VecDeque<T>,
    closed: bool,
}

/// A bounded FIFO of frames; the bound is passed at each push so that the
/// `queue_depth` parameter applies at run time.
pub struct FrameQueue<T> {
    state: Mutex<State<T>>,
    ready: Condvar,
    space: Notify,
}

impl<T> Default for FrameQueue<T> {
    fn default() -> Self {
        FrameQueue { state: Mutex::new(State { items: VecDeque::new(), closed: false }), ready: Condvar::new(), space: Notify::new() }
    }
}

impl<T> FrameQueue<T> {
    fn lock(&self) -> MutexGuard<'_, State<T>> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Frames waiting now.
    pub fn len(&self) -> usize {
        self.lock().items.len()
    }

    /// Whether no frame waits.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Pushes, evicting the oldest frames beyond `depth`; returns the evicted ones.
    pub fn push_latest(&self, item: T, depth: usize) -> Vec<T> {
        let mut s = self.lock();
        let mut evicted = Vec::new();
        while s.items.len() >= depth.max(1) {
            if let Some(old) = s.items.pop_front() {
                evicted.push(old);
            }
        }
        s.items.push_back(item);
        drop(s);
        self.ready.notify_one();
        evicted
    }

    /// Pushes once there is room for it under `depth`, awaiting without blocking a thread.
    pub async fn push_wait(&self, item: T, depth: usize) {
        let mut item = Some(item);
        loop {
            let notified = self.space.notified();
            {
                let mut s = self.lock();
                if s.items.len() < depth.max(1) || s.closed {
                    if let Some(it) = item.take() {
                        s.items.push_back(it);
                    }
                    drop(s);
                    self.ready.notify_one();
                    return;
                }
            }
            notified.await;
        }
    }

    /// Blocks until a frame is available (`Some`) or the queue is closed and empty (`None`).
    pub fn pop_blocking(&self) -> Option<T> {
        let mut s = self.lock();
        loop {
            if let Some(item) = s.items.pop_front() {
                drop(s);
                self.space.notify_waiters();
                return Some(item);
            }
            if s.closed {
                return None;
            }
            s = self.ready.wait(s).unwrap_or_else(|e| e.into_inner());
        }
    }

    /// Stops the worker once the queue is empty, and discards nothing.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
        self.space.notify_waiters();
    }

    /// Removes and returns everything waiting (at shutdown).
    pub fn drain(&self) -> Vec<T> {
        let out = self.lock().items.drain(..).collect();
        self.space.notify_waiters();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn latest_evicts_the_oldest() {
        let q = FrameQueue::default();
        assert!(q.push_latest(1, 2).is_empty());
        assert!(q.push_latest(2, 2).is_empty());
        assert_eq!(q.push_latest(3, 2), vec![1]);
        // A smaller depth set at run time applies at the next push.
        assert_eq!(q.push_latest(4, 1), vec![2, 3]);
        assert_eq!(q.pop_blocking(), Some(4));
        q.close();
        assert_eq!(q.pop_blocking(), None);
    }

    #[test]
    fn all_waits_for_room_and_the_worker_wakes() {
        let q = Arc::new(FrameQueue::default());
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let consumer = {
            let q = q.clone();
            std::thread::spawn(move || {
                let mut got = Vec::new();
                while let Some(x) = q.pop_blocking() {
                    got.push(x);
                }
                got
            })
        };
        rt.block_on(async {
            for i in 0..50 {
                q.push_wait(i, 1).await;
            }
        });
        q.close();
        assert_eq!(consumer.join().unwrap(), (0..50).collect::<Vec<_>>());
    }
}
