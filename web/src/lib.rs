//! The page's handle on pairloc: a [`WebLocalizer`] opened from a model's
//! and a map's bytes, localizing encoded photos through WebGPU. Every call
//! that touches the device returns a promise (readbacks are awaited: a
//! browser maps buffers between tasks, never while a call blocks).
//!
//! Results are JSON text: a localization is the record `pairloc localize
//! --format jsonl` writes, plus the retrieved images, per-stage timings
//! and the adapter, so the page and the end-to-end test compare it with
//! the native result field by field.

// The page has one thread: the library's `Arc<Gpu>` is never shared across
// threads here, and a call's `RefCell` borrow is held across its awaits on
// purpose, so that a second call while one is in flight is refused ("busy")
// rather than interleaved.
#![allow(clippy::arc_with_non_send_sync, clippy::await_holding_refcell_ref)]

use pairloc::data::map_file::Map;
use pairloc::data::results::{format_record, ResultFormat};
use pairloc::geometry::camera::Camera;
use pairloc::gpu::Gpu;
use pairloc::data::feature_file::FeatureFile;
use pairloc::localizer::{Localization, Localizer, LocalizerOptions, RelPoseMode, StageTimes};
use pairloc::nn::model::Model;
use std::cell::RefCell;
use std::rc::Rc;
use std::sync::Arc;
use wasm_bindgen::prelude::*;
use web_time::Instant;

#[wasm_bindgen]
extern "C" {
    #[wasm_bindgen(js_namespace = console)]
    fn error(message: &str);
}

/// A panic in wasm is an `unreachable` trap with no message: the hook puts
/// the message on the console first (the page shows the trap).
#[wasm_bindgen(start)]
pub fn start() {
    std::panic::set_hook(Box::new(|info| error(&format!("pairloc panicked: {info}"))));
}

/// A localizer for one map, on the page's WebGPU adapter.
#[wasm_bindgen]
pub struct WebLocalizer {
    inner: Rc<RefCell<Localizer>>,
    adapter: String,
    /// The adapter as wgpu reports it (Debug), for the record.
    adapter_info: String,
    conv_kernel: String,
    subgroups: bool,
}

fn js_error(e: impl std::fmt::Display) -> JsValue {
    JsError::new(&e.to_string()).into()
}

#[wasm_bindgen]
impl WebLocalizer {
    /// Opens WebGPU, loads the model (safetensors bytes) and the map (a
    /// `.map` file's bytes, built with that model) and, where given, the
    /// map's local features (its `.features` file's bytes); the names name
    /// them in errors. `relpose` is learned, geometric, hybrid or empty
    /// (hybrid with features, else learned), as `pairloc localize
    /// --relpose`; the geometric modes run the pure-Rust two-view solver
    /// (`--two-view rust` natively). `intrinsics` is the photos' camera as
    /// `--intrinsics` takes it (fx,fy,cx,cy[,width,height] or 7scenes);
    /// empty: the map's camera at the photo's size.
    pub async fn open(
        model: Vec<u8>,
        model_name: String,
        map: Vec<u8>,
        map_name: String,
        features: Option<Vec<u8>>,
        features_name: String,
        relpose: String,
        intrinsics: String,
    ) -> Result<WebLocalizer, JsValue> {
        let model = Model::from_safetensors_bytes(&model_name, &model).map_err(js_error)?;
        let map = Map::decode(&map).map_err(|reason| js_error(format!("map {map_name}: {reason}")))?;
        map.check_weights(&model.fingerprint, map_name.as_ref()).map_err(js_error)?;
        let head = model.require_head(&model_name).map_err(js_error)?;
        let mut options = LocalizerOptions::default();
        if !relpose.is_empty() {
            let mode = RelPoseMode::parse(&relpose).ok_or_else(|| js_error(format!("relative poses must be learned, geometric or hybrid, not {relpose:?}")))?;
            options.relpose = Some(mode);
        }
        if !intrinsics.trim().is_empty() {
            options.geometry.query_camera = Some(Camera::parse_arg(intrinsics.trim()).map_err(js_error)?);
        }
        let features = features.map(|bytes| FeatureFile::from_bytes(&features_name, bytes)).transpose().map_err(js_error)?;
        let gpu = Arc::new(Gpu::open(None).await.map_err(js_error)?);
        let adapter = gpu.info.name.clone();
        let adapter_info = format!("{:?}", gpu.info);
        let conv_kernel = gpu.conv_variant.describe(gpu.subgroup_pixels);
        let subgroups = gpu.has_subgroups();
        let wanted = options.relpose;
        let mut localizer = Localizer::new(gpu, &model.backbone, Some(head), &map, options).map_err(js_error)?;
        if let Some(file) = features {
            localizer = localizer.with_features(file).map_err(js_error)?;
        }
        // A geometric mode without features: the library's own message.
        if let Some(mode) = wanted {
            localizer.set_mode(mode).map_err(js_error)?;
        }
        Ok(WebLocalizer { inner: Rc::new(RefCell::new(localizer)), adapter, adapter_info, conv_kernel, subgroups })
    }

    /// The adapter, the conv kernel chosen for it, and the map, as JSON.
    pub fn info(&self) -> String {
        let loc = self.inner.borrow();
        serde_json::json!({
            "adapter": self.adapter,
            "adapter_info": self.adapter_info,
            "conv_kernel": self.conv_kernel,
            "subgroups": self.subgroups,
            "map_images": loc.map_poses().len(),
            "relpose": loc.mode().name(),
            "crop": loc.preprocess().crop,
            "resize": loc.preprocess().resize,
        })
        .to_string()
    }

    /// Localizes one encoded photo (PNG or JPEG); resolves to the JSON of
    /// the result (see the module's doc). `name` goes into the record.
    pub fn localize(&self, name: String, image: Vec<u8>) -> js_sys::Promise {
        let inner = self.inner.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let t = Instant::now();
            let rgb = pairloc::nn::preprocess::decode(&image).map_err(|reason| js_error(format!("image {name}: {reason}")))?;
            let decode = t.elapsed();
            let mut loc = exclusive(&inner)?;
            let found = loc.localize_async(&rgb).await.map_err(js_error)?;
            Ok(JsValue::from_str(&result_json(&loc, &name, &found, decode.as_secs_f64() * 1e3)))
        })
    }

    /// The descriptor of one encoded photo, preprocessed as the map's
    /// images were; resolves to a Float32Array.
    pub fn descriptor(&self, image: Vec<u8>) -> js_sys::Promise {
        let inner = self.inner.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let rgb = pairloc::nn::preprocess::decode(&image).map_err(js_error)?;
            let mut loc = exclusive(&inner)?;
            let tensor = loc.preprocess().tensor(&rgb).map_err(js_error)?;
            let d = loc.encode_async(&tensor, 1).await.map_err(js_error)?;
            Ok(js_sys::Float32Array::from(d.as_slice()).into())
        })
    }

    /// Map image `index`'s path and descriptor as the map file holds them
    /// (computed by whoever built the map: the native engine), for parity
    /// checks against [`WebLocalizer::descriptor`] of the same image.
    pub fn map_path(&self, index: u32) -> Result<String, JsValue> {
        let loc = self.inner.borrow();
        check_index(&loc, index)?;
        Ok(loc.map_path(index).display().to_string())
    }

    pub fn map_descriptor(&self, index: u32) -> Result<js_sys::Float32Array, JsValue> {
        let loc = self.inner.borrow();
        check_index(&loc, index)?;
        Ok(js_sys::Float32Array::from(loc.map_descriptor(index)))
    }

    /// Milliseconds per forward of the backbone at the map's crop size,
    /// batch 1: the median of `iters` after one warm-up; JSON with the
    /// minimum, maximum and the adapter.
    pub fn bench(&self, iters: u32) -> js_sys::Promise {
        let inner = self.inner.clone();
        let adapter = self.adapter.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let mut loc = exclusive(&inner)?;
            let side = loc.preprocess().crop;
            let input: Vec<f32> = (0..3 * side * side).map(|i| ((i % 97) as f32 / 48.0) - 1.0).collect();
            loc.encode_async(&input, 1).await.map_err(js_error)?;
            let mut ms = Vec::new();
            for _ in 0..iters.max(1) {
                let t = Instant::now();
                loc.encode_async(&input, 1).await.map_err(js_error)?;
                ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            ms.sort_by(f64::total_cmp);
            let json = serde_json::json!({
                "adapter": adapter,
                "size": side,
                "forwards": ms.len(),
                "median_ms": ms[ms.len() / 2],
                "min_ms": ms[0],
                "max_ms": ms[ms.len() - 1],
            });
            Ok(JsValue::from_str(&json.to_string()))
        })
    }
}

/// The localizer for one call, or an error while another call is in flight.
fn exclusive(inner: &RefCell<Localizer>) -> Result<std::cell::RefMut<'_, Localizer>, JsValue> {
    inner.try_borrow_mut().map_err(|_| js_error("the localizer is busy with another photo"))
}

fn check_index(loc: &Localizer, index: u32) -> Result<(), JsValue> {
    let n = loc.map_poses().len();
    if index as usize >= n {
        return Err(js_error(format!("map image {index}: the map has {n} images")));
    }
    Ok(())
}

/// The JSONL record of `pairloc localize`, with `retrieved`, `times_ms`
/// and `stages` added.
fn result_json(loc: &Localizer, name: &str, found: &Localization, decode_ms: f64) -> String {
    let record = loc.record(found, 0, name);
    let line = format_record(ResultFormat::Jsonl, &record);
    let mut value: serde_json::Value = serde_json::from_str(&line).expect("format_record writes JSON");
    let retrieved: Vec<serde_json::Value> = found
        .retrieved
        .iter()
        .map(|h| serde_json::json!({"index": h.index, "path": loc.map_path(h.index).display().to_string(), "score": h.score}))
        .collect();
    value["retrieved"] = retrieved.into();
    value["times_ms"] = stage_times(&found.times, decode_ms);
    value.to_string()
}

fn stage_times(t: &StageTimes, decode_ms: f64) -> serde_json::Value {
    let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
    serde_json::json!({
        "decode": decode_ms,
        "preprocess": ms(t.preprocess),
        "gpu_submission": ms(t.resident),
        "features": ms(t.features),
        "matching": ms(t.matching),
        "ransac": ms(t.ransac),
        "fuse": ms(t.fuse),
        "solve": ms(t.solve),
        "total": decode_ms + ms(t.total()),
    })
}
