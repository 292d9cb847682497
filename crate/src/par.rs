//! Work spread over threads with results in input order: the evaluation's episodes and the
//! dataset's recordings both go through [`map_indexed`], so neither depends on the thread count.

use crate::Result;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Runs `work(state, i)` for every `i` in `0..n` on `threads` workers (natively; one, inline, in
/// wasm), each worker with its own `state` from `make` (a policy, say). Items are handed out one at
/// a time, so uneven items balance; the results come back in index order. `progress` sees the
/// count finished after each item. The first error stops the workers and is returned.
pub fn map_indexed<W, T: Send>(
    n: usize,
    threads: usize,
    make: &(dyn Fn() -> Result<W> + Sync),
    work: &(dyn Fn(&mut W, usize) -> Result<T> + Sync),
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<T>> {
    let slots: Vec<Mutex<Option<T>>> = (0..n).map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let worker = || -> Result<()> {
        let mut state = make()?;
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                return Ok(());
            }
            let r = work(&mut state, i);
            if r.is_err() {
                // Let the other workers run out of items.
                next.store(n, Ordering::Relaxed);
            }
            *slots[i].lock().expect("no worker should panic holding a slot") = Some(r?);
            progress(done.fetch_add(1, Ordering::Relaxed) + 1);
        }
    };
    #[cfg(not(target_arch = "wasm32"))]
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads.clamp(1, n.max(1))).map(|_| s.spawn(worker)).collect();
        handles.into_iter().try_for_each(|h| h.join().map_err(|_| crate::Error::invalid("worker thread", "", "panicked"))?)
    })?;
    #[cfg(target_arch = "wasm32")]
    {
        let _ = threads;
        worker()?;
    }
    Ok(slots.into_iter().map(|m| m.into_inner().expect("no worker should panic holding a slot").expect("every item should have run")).collect())
}

/// The value of a future that never waits: the CPU's side of code written once for the CPU and
/// for the page's WebGPU kernels (the reasoner's search, `reasoner::search::search_on`), polled
/// once.
///
/// # Panics
/// If `f` waits: only futures whose awaits all complete at once may be passed.
pub fn ready<T>(f: impl std::future::Future<Output = T>) -> T {
    let mut f = std::pin::pin!(f);
    match f.as_mut().poll(&mut std::task::Context::from_waker(std::task::Waker::noop())) {
        std::task::Poll::Ready(v) => v,
        std::task::Poll::Pending => panic!("par::ready was given a future that waits"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_order_whatever_the_thread_count() {
        for threads in [1, 2, 5] {
            let out = map_indexed(20, threads, &|| Ok(0usize), &|calls, i| {
                *calls += 1;
                Ok(i * i)
            }, &|_| {})
            .unwrap();
            assert_eq!(out, (0..20).map(|i| i * i).collect::<Vec<_>>());
        }
        let e = map_indexed(5, 2, &|| Ok(()), &|_, i| if i == 3 { Err(crate::Error::invalid("item", i, "bad")) } else { Ok(i) }, &|_| {});
        assert!(e.unwrap_err().to_string().contains("item `3`"));
    }

    #[test]
    fn a_future_that_never_waits_gives_its_value_and_one_that_waits_is_refused() {
        let mut calls = 0;
        let v = super::ready(async {
            calls += 1;
            async { 7 }.await * 6
        });
        assert_eq!((v, calls), (42, 1));
        let refused = std::panic::catch_unwind(|| super::ready(std::future::pending::<u8>()));
        assert!(refused.is_err(), "a pending future must not pass as ready");
    }
}
