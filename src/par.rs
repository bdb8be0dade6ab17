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
