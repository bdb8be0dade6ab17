//! Readbacks that await the device instead of blocking on it. A browser
//! runs WebGPU's callbacks on the page's one thread, between tasks: a
//! blocking wait there would never see its buffer mapped. So the readback
//! is a future (a one-shot channel that `map_async`'s callback fills), and
//! the blocking API is this future driven by [`block_on`] where blocking is
//! allowed (native), an error where it is not (wasm32).

use crate::error::{Error, Result};
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};

/// Readbacks awaited so far by every device of the process: each is a
/// host round trip (a submission's results mapped before the host goes
/// on), which a frame recorded in fewer submissions would save.
static READBACKS: AtomicU64 = AtomicU64::new(0);

/// [`READBACKS`]' count so far (benchmarks take the difference over a
/// frame).
pub fn readbacks() -> u64 {
    READBACKS.load(Ordering::Relaxed)
}

/// Runs `future` to completion on the calling thread (native builds). In a
/// browser (wasm32) blocking would stall the page and every WebGPU callback
/// with it, so the blocking calls are an error there naming the async ones.
pub fn block_on<T>(future: impl Future<Output = Result<T>>) -> Result<T> {
    #[cfg(not(target_arch = "wasm32"))]
    {
        pollster::block_on(future)
    }
    #[cfg(target_arch = "wasm32")]
    {
        drop(future);
        Err(Error::Gpu("a blocking GPU call in a browser: use the async API (Gpu::open, Engine::embed_nchw_async, Localizer::localize_async)".into()))
    }
}

struct Slot<T> {
    value: Option<T>,
    /// The sender went away without a value (a lost device drops callbacks).
    closed: bool,
    waker: Option<Waker>,
}

/// The sending half: [`Sender::send`] once, or drop it to close the channel.
pub struct Sender<T>(Arc<Mutex<Slot<T>>>);

/// The receiving half: resolves to the value, or `None` if the sender was
/// dropped without one.
pub struct Receiver<T>(Arc<Mutex<Slot<T>>>);

/// A one-shot channel for a callback's result.
pub fn oneshot<T>() -> (Sender<T>, Receiver<T>) {
    let slot = Arc::new(Mutex::new(Slot { value: None, closed: false, waker: None }));
    (Sender(slot.clone()), Receiver(slot))
}

impl<T> Sender<T> {
    /// Fills the slot; dropping `self` right after wakes the receiver.
    pub fn send(self, value: T) {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).value = Some(value);
    }
}

// The one wake-up, whether a value was sent or not: the receiver takes a
// value before it looks at `closed`.
impl<T> Drop for Sender<T> {
    fn drop(&mut self) {
        let waker = {
            let mut slot = self.0.lock().unwrap_or_else(|p| p.into_inner());
            slot.closed = true;
            slot.waker.take()
        };
        if let Some(w) = waker {
            w.wake();
        }
    }
}

impl<T> Future for Receiver<T> {
    type Output = Option<T>;

    fn poll(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<T>> {
        let mut slot = self.0.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(v) = slot.value.take() {
            return Poll::Ready(Some(v));
        }
        if slot.closed {
            return Poll::Ready(None);
        }
        slot.waker = Some(cx.waker().clone());
        Poll::Pending
    }
}

impl super::Gpu {
    /// Maps a readback buffer (already copied into and submitted) and
    /// returns its first `len` floats, awaiting the device: on native the
    /// wait is a device poll, in a browser the page's event loop.
    pub async fn read_f32_async(&self, buffer: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
        READBACKS.fetch_add(1, Ordering::Relaxed);
        let slice = buffer.slice(..);
        let (tx, rx) = oneshot();
        slice.map_async(wgpu::MapMode::Read, move |r| tx.send(r));
        #[cfg(not(target_arch = "wasm32"))]
        self.wait()?;
        rx.await
            .ok_or_else(|| Error::Gpu("the device dropped a readback before mapping it (device lost?)".into()))?
            .map_err(|e| Error::Gpu(format!("mapping the readback buffer failed: {e}")))?;
        let out = {
            let view = slice.get_mapped_range().map_err(|e| Error::Gpu(format!("reading the readback buffer failed: {e}")))?;
            bytemuck::cast_slice::<u8, f32>(&view)[..len].to_vec()
        };
        buffer.unmap();
        Ok(out)
    }

    /// [`Self::read_f32_async`], blocking (native builds; see [`block_on`]).
    pub fn read_f32(&self, buffer: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
        block_on(self.read_f32_async(buffer, len))
    }

    /// The time of one host round trip with no work in it: a 16-byte
    /// copy submitted, then its readback mapped (native builds). What each
    /// readback of a frame costs beyond its submission's work, at least.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn empty_round_trip(&self) -> Result<std::time::Duration> {
        let buffer = self.storage("round trip", 16)?;
        let t = std::time::Instant::now();
        self.download(&buffer, 4)?;
        Ok(t.elapsed())
    }
}
