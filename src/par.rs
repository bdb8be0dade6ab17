//! Independent jobs on scoped threads, one thread each, results in order;
//! in a browser (wasm32, no threads) one after another. Start-up work
//! (weight folding, layouts, uploads) goes through it.

/// `f` over `items`, in parallel where the platform has threads. A job's
/// panic is re-raised on the caller.
#[cfg(not(target_arch = "wasm32"))]
pub fn map<T: Send, R: Send>(items: impl IntoIterator<Item = T>, f: impl Fn(T) -> R + Sync) -> Vec<R> {
    std::thread::scope(|scope| {
        let f = &f;
        let handles: Vec<_> = items.into_iter().map(|item| scope.spawn(move || f(item))).collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic))).collect()
    })
}

/// `f` over `items`, one after another (the page's one thread; the GPU
/// objects a job touches are not `Send` there).
#[cfg(target_arch = "wasm32")]
pub fn map<T, R>(items: impl IntoIterator<Item = T>, f: impl Fn(T) -> R) -> Vec<R> {
    items.into_iter().map(f).collect()
}

/// `job` over `items` on up to `workers` threads, results in item order;
/// thread `w` first makes its own state with `init(w)` (an extractor: its
/// device buffers are per thread), then pulls the next item whenever it
/// is done, so a slow item holds up no other. A thread after the first
/// whose `init` fails leaves its share to the others (fewer at once, the
/// same results); the first's failure is the run's. `progress(done, all)`
/// runs on the caller's thread as items finish. When an item fails no
/// later item starts, the ones already started finish, and the error
/// returned is the first failing item's: what one after another would give.
#[cfg(not(target_arch = "wasm32"))]
pub fn ordered_pool<T: Sync, S, R: Send, E: Send>(
    items: &[T],
    workers: usize,
    init: impl Fn(usize) -> Result<S, E> + Sync,
    job: impl Fn(&mut S, &T) -> Result<R, E> + Sync,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<R>, E> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    // Items from here on do not start: the lowest failed index so far.
    let stop_at = AtomicUsize::new(items.len());
    let (sender, receiver) = std::sync::mpsc::channel::<(usize, Result<R, E>)>();
    let mut slots: Vec<Option<R>> = std::iter::repeat_with(|| None).take(items.len()).collect();
    let mut failed: Option<(usize, E)> = None;
    std::thread::scope(|scope| {
        for worker in 0..workers.clamp(1, items.len().max(1)) {
            let (sender, next, stop_at, init, job) = (sender.clone(), &next, &stop_at, &init, &job);
            scope.spawn(move || {
                let mut state = match init(worker) {
                    Ok(state) => state,
                    Err(e) if worker == 0 => {
                        // Reported as the first item's failure: nothing starts.
                        stop_at.store(0, Ordering::Relaxed);
                        let _ = sender.send((0, Err(e)));
                        return;
                    }
                    Err(_) => return,
                };
                loop {
                    // Items are taken in order: all before `i` have started.
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= items.len() || i >= stop_at.load(Ordering::Relaxed) {
                        break;
                    }
                    let result = job(&mut state, &items[i]);
                    if result.is_err() {
                        stop_at.fetch_min(i, Ordering::Relaxed);
                    }
                    if sender.send((i, result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(sender);
        for (done, (i, result)) in receiver.into_iter().enumerate() {
            match result {
                Ok(r) => slots[i] = Some(r),
                Err(e) if failed.as_ref().is_none_or(|(at, _)| i < *at) => failed = Some((i, e)),
                Err(_) => {}
            }
            progress(done + 1, items.len());
        }
    });
    match failed {
        Some((_, e)) => Err(e),
        None => Ok(slots.into_iter().map(|r| r.expect("no item failed, so every item ran")).collect()),
    }
}

/// [`ordered_pool`] in a browser (no threads): one after another.
#[cfg(target_arch = "wasm32")]
pub fn ordered_pool<T, S, R, E>(items: &[T], _workers: usize, init: impl Fn(usize) -> Result<S, E>, job: impl Fn(&mut S, &T) -> Result<R, E>, progress: &mut dyn FnMut(usize, usize)) -> Result<Vec<R>, E> {
    if items.is_empty() {
        return Ok(Vec::new());
    }
    let mut state = init(0)?;
    let mut out = Vec::with_capacity(items.len());
    for (done, item) in items.iter().enumerate() {
        out.push(job(&mut state, item)?);
        progress(done + 1, items.len());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn ordered_pool_keeps_order_and_reports_the_first_failure() {
        let items: Vec<u32> = (0..200).collect();
        let mut seen = Vec::new();
        let squares = ordered_pool(&items, 3, |_| Ok(()), |_, &x| Ok::<_, String>(x * x), &mut |done, all| seen.push((done, all)));
        assert_eq!(squares.unwrap(), items.iter().map(|x| x * x).collect::<Vec<_>>());
        assert_eq!(seen, (1..=200).map(|d| (d, 200)).collect::<Vec<_>>());
        // Two items fail; whichever thread gets there first, the earlier one's error is returned.
        for workers in [1, 2, 4] {
            let failed = ordered_pool(&items, workers, |_| Ok(()), |_, &x| if x == 7 || x == 150 { Err(format!("item {x}")) } else { Ok(x) }, &mut |_, _| {});
            assert_eq!(failed, Err("item 7".to_string()), "{workers} workers");
        }
        let started = AtomicUsize::new(0);
        let one = ordered_pool(&items, 1, |_| Ok(()), |_, &x| if started.fetch_add(1, Ordering::Relaxed) == 3 { Err(x) } else { Ok(x) }, &mut |_, _| {});
        assert_eq!((one, started.into_inner()), (Err(3), 4), "one worker starts nothing after the failure");
        assert_eq!(ordered_pool(&[] as &[u32], 2, |_| Ok(()), |_, &x| Ok::<_, ()>(x), &mut |_, _| {}), Ok(vec![]));
    }

    #[test]
    fn ordered_pool_makes_one_state_per_thread() {
        let made = AtomicUsize::new(0);
        let items: Vec<u32> = (0..50).collect();
        let out = ordered_pool(&items, 2, |w| Ok::<_, ()>(w + 10 * made.fetch_add(1, Ordering::Relaxed)), |state, &x| Ok((*state, x)), &mut |_, _| {});
        let out = out.unwrap();
        assert_eq!(out.iter().map(|&(_, x)| x).collect::<Vec<_>>(), items);
        // Each thread's state once, from its own index: 0 or 1, plus 10 for the second made.
        assert!(out.iter().all(|&(s, _)| [0, 1, 10, 11].contains(&s)));
        assert!((1..=2).contains(&made.into_inner()));
        // A second worker that cannot start leaves the items to the first; the first's failure is the run's.
        assert_eq!(ordered_pool(&items, 2, |w| if w == 1 { Err("no device") } else { Ok(()) }, |_, &x| Ok(x), &mut |_, _| {}), Ok(items.clone()));
        for workers in [1, 2] {
            assert_eq!(ordered_pool(&items, workers, |w| if w == 0 { Err("no device") } else { Ok(()) }, |_, &x| Ok(x), &mut |_, _| {}), Err("no device"));
        }
    }
}
