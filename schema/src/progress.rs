//! Progress of a long run: the one interface every library reports through.
//!
//! Libraries never print. A run that takes time (convert, merge, annotate, frames, synth, the
//! pointer's and the policy's training, view) takes a `&dyn Progress` (or an
//! `Arc<dyn Progress>` where it is kept in options) and tells it how much work there is and
//! when a piece is done; the command line draws a bar from it, a test can count. Every method
//! has an empty default, and `()` is the observer that ignores everything.

/// Observer of a run's progress. The unit of work is the run's own (episodes, inputs,
/// training steps) and is documented where the run takes its observer.
pub trait Progress: Send + Sync {
    /// The run has `total` units of work, of which `done` are finished already (a resumed
    /// run). Called once, before the first [`advance`](Progress::advance); a run whose total
    /// its caller knows up front may skip it.
    fn start(&self, _total: u64, _done: u64) {}
    /// `n` more units are finished.
    fn advance(&self, _n: u64) {}
    /// A short status line for the current state (the last loss, the input just finished).
    fn message(&self, _text: &str) {}
}

/// Reports nothing.
impl Progress for () {}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    #[derive(Default)]
    struct Count(AtomicU64);

    impl Progress for Count {
        fn advance(&self, n: u64) {
            self.0.fetch_add(n, Ordering::Relaxed);
        }
    }

    fn work(progress: &dyn Progress) {
        progress.start(3, 0);
        for _ in 0..3 {
            progress.advance(1);
        }
        progress.message("done");
    }

    #[test]
    fn observers_see_the_units_and_unit_ignores_them() {
        let count = Count::default();
        work(&count);
        assert_eq!(count.0.load(Ordering::Relaxed), 3);
        work(&());
    }
}
