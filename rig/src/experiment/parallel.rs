//! Work sharing over a local rayon thread pool, results in input order.

use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// The number of threads to use by default: the machine's available parallelism.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A pool of `threads` threads, at most one per item and at least one.
fn pool(threads: usize, items: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.clamp(1, items.max(1)))
        .build()
        .expect("cannot start the worker threads")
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
    pool(threads, items.len()).install(|| {
        items
            .par_iter()
            .map(|x| {
                let r = f(x);
                tick();
                r
            })
            .collect()
    })
}

/// Applies `f` to the indices `0..n` on up to `threads` threads and hands each result to
/// `sink` in index order, calling `tick` after each index completes. The indices go in
/// chunks of `window`: a chunk runs in parallel, then its results are handed on in order
/// before the next starts, so at most `window` results wait and memory is bounded whatever `n`
/// is. Once `stop` is set or `sink` fails, no new index starts; those running finish (after a
/// failure their results are dropped). Returns how many indices started — always `0..k`, each
/// of which finished — and the sink's first error.
pub fn for_each_ordered_until<R: Send, E: Send>(
    n: usize,
    threads: usize,
    window: usize,
    stop: &AtomicBool,
    tick: impl Fn() + Sync,
    f: impl Fn(usize) -> R + Sync,
    mut sink: impl FnMut(usize, R) -> Result<(), E> + Send,
) -> (usize, Option<E>) {
    let window = window.max(1);
    let pool = pool(threads, n);
    let mut started = 0;
    let mut error = None;
    while started < n && error.is_none() && !stop.load(Ordering::SeqCst) {
        let end = (started + window).min(n);
        // Each task of the chunk takes the next index, so the indices started are always a
        // prefix, whichever tasks the stop flag turns away.
        let next = AtomicUsize::new(started);
        let mut done: Vec<(usize, R)> = pool.install(|| {
            (started..end)
                .into_par_iter()
                .filter_map(|_| {
                    if stop.load(Ordering::SeqCst) {
                        return None;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let r = f(i);
                    tick();
                    Some((i, r))
                })
                .collect()
        });
        done.sort_unstable_by_key(|(i, _)| *i);
        started = next.into_inner();
        debug_assert!(done
            .iter()
            .map(|(i, _)| *i)
            .eq(started - done.len()..started));
        for (i, r) in done {
            if let Err(e) = sink(i, r) {
                error = Some(e);
                break;
            }
        }
    }
    (started, error)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ordered_results_come_in_order_with_a_bounded_wait() {
        use std::sync::atomic::AtomicUsize;
        // Index 0 is slow: the others must not run more than `window` ahead of it.
        let max_ahead = AtomicUsize::new(0);
        let handed = AtomicUsize::new(0);
        let mut seen = Vec::new();
        let (k, err) = for_each_ordered_until(
            200,
            4,
            8,
            &AtomicBool::new(false),
            || {},
            |i| {
                if i == 0 {
                    std::thread::sleep(std::time::Duration::from_millis(50));
                }
                let ahead = i.saturating_sub(handed.load(Ordering::SeqCst));
                max_ahead.fetch_max(ahead, Ordering::SeqCst);
                i * 3
            },
            |i, r| -> Result<(), String> {
                assert_eq!(r, i * 3);
                seen.push(i);
                handed.store(i + 1, Ordering::SeqCst);
                Ok(())
            },
        );
        assert_eq!((k, err), (200, None));
        assert_eq!(seen, (0..200).collect::<Vec<_>>());
        assert!(max_ahead.load(Ordering::SeqCst) < 8, "{max_ahead:?}");
    }

    #[test]
    fn a_sink_error_or_a_stop_ends_the_run_with_a_prefix() {
        let (k, err) = for_each_ordered_until(
            1000,
            2,
            4,
            &AtomicBool::new(false),
            || {},
            |i| i,
            |i, _| if i == 10 { Err(i) } else { Ok(()) },
        );
        assert_eq!(err, Some(10));
        assert!((11..=16).contains(&k), "{k}");
        let stop = AtomicBool::new(false);
        let mut handed = 0;
        let (k, err) = for_each_ordered_until(
            1000,
            1,
            4,
            &stop,
            || {},
            |i| {
                if i == 5 {
                    stop.store(true, Ordering::SeqCst);
                }
                i
            },
            |_, _| -> Result<(), ()> {
                handed += 1;
                Ok(())
            },
        );
        assert_eq!((k, err, handed), (6, None, 6));
    }
}
