//! A small work-sharing map over scoped threads, in input order.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

/// The number of threads to use by default: the machine's available parallelism.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Applies `f` to every item on up to `threads` threads; results come back in input order.
pub fn map<T: Sync, R: Send>(items: &[T], threads: usize, f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    map_with_progress(items, threads, f, || {})
}

/// Like [`map`], calling `tick` after each item completes.
pub fn map_with_progress<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(&T) -> R + Sync,
    tick: impl Fn() + Sync,
) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, items.len().max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= items.len() {
                    break;
                }
                let r = f(&items[i]);
                results.lock().expect("results lock")[i] = Some(r);
                tick();
            });
        }
    });
    results
        .into_inner()
        .expect("results lock")
        .into_iter()
        .map(|r| r.expect("every item was processed"))
        .collect()
}

/// Applies `f` to the indices `0..n` on up to `threads` threads, calling `tick` after each;
/// once `stop` is set, no new index starts (those already running finish). Slot `i` of the
/// result is `None` for an index that never started.
pub fn map_indexed_until<R: Send>(
    n: usize,
    threads: usize,
    stop: &AtomicBool,
    tick: impl Fn() + Sync,
    f: impl Fn(usize) -> R + Sync,
) -> Vec<Option<R>> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, n.max(1)) {
            scope.spawn(|| loop {
                if stop.load(Ordering::SeqCst) {
                    break;
                }
                let i = next.fetch_add(1, Ordering::SeqCst);
                if i >= n {
                    break;
                }
                let r = f(i);
                results.lock().expect("results lock")[i] = Some(r);
                tick();
            });
        }
    });
    results.into_inner().expect("results lock")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_leaves_the_rest_unstarted() {
        let stop = AtomicBool::new(false);
        let out = map_indexed_until(
            100,
            1,
            &stop,
            || {},
            |i| {
                if i == 9 {
                    stop.store(true, Ordering::SeqCst);
                }
                i * 2
            },
        );
        assert_eq!(out.iter().filter(|r| r.is_some()).count(), 10);
        assert_eq!(out[9], Some(18));
        assert!(out[10..].iter().all(Option::is_none));
        let all = map_indexed_until(7, 3, &AtomicBool::new(false), || {}, |i| i);
        assert!(all.iter().enumerate().all(|(i, r)| *r == Some(i)));
    }
}
