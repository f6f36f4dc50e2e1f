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

/// Applies `f` to the indices `0..n` on up to `threads` threads and hands each result to
/// `sink` in index order, as soon as it and every earlier one are done, calling `tick` after
/// each. At most `window` results wait for an earlier one (a thread does not start an index
/// `window` or more past the last one handed on), so memory is bounded whatever `n` is. Once
/// `stop` is set or `sink` fails, no new index starts; those running finish (after a failure
/// their results are dropped). Returns how many indices started — always `0..k`, each of
/// which finished — and the sink's first error.
pub fn for_each_ordered_until<R: Send, E: Send>(
    n: usize,
    threads: usize,
    window: usize,
    stop: &AtomicBool,
    tick: impl Fn() + Sync,
    f: impl Fn(usize) -> R + Sync,
    sink: impl FnMut(usize, R) -> Result<(), E> + Send,
) -> (usize, Option<E>) {
    struct State<R, E, S> {
        next: usize,
        handed: usize,
        waiting: std::collections::BTreeMap<usize, R>,
        sink: S,
        error: Option<E>,
    }
    let window = window.max(1);
    let state = Mutex::new(State {
        next: 0,
        handed: 0,
        waiting: std::collections::BTreeMap::new(),
        sink,
        error: None,
    });
    let done = std::sync::Condvar::new();
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, n.max(1)) {
            scope.spawn(|| loop {
                let i = {
                    let mut s = state.lock().expect("campaign state lock");
                    loop {
                        if stop.load(Ordering::SeqCst) || s.error.is_some() || s.next >= n {
                            return;
                        }
                        if s.next < s.handed + window {
                            s.next += 1;
                            break s.next - 1;
                        }
                        // Woken by every result handed on; one is running, so one will come.
                        s = done.wait(s).expect("campaign state lock");
                    }
                };
                let r = f(i);
                {
                    let mut s = state.lock().expect("campaign state lock");
                    s.waiting.insert(i, r);
                    loop {
                        let k = s.handed;
                        let Some(r) = s.waiting.remove(&k) else { break };
                        if s.error.is_none() {
                            if let Err(e) = (s.sink)(k, r) {
                                s.error = Some(e);
                            }
                        }
                        s.handed += 1;
                    }
                }
                done.notify_all();
                tick();
            });
        }
    });
    let s = state.into_inner().expect("campaign state lock");
    debug_assert!(s.waiting.is_empty() && s.handed == s.next);
    (s.next, s.error)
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
