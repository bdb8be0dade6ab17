//! `pairloc._pairloc`: the Rust side of the Python package. Each call
//! converts its Python arguments to owned Rust values, releases the GIL
//! (`Python::detach`) while the library and the GPU work, and returns
//! plain values (JSON text, bytes) that `pairloc/__init__.py` turns into
//! dicts and numpy arrays. Errors keep the library's messages.

use pairloc::batch::{embed_files, for_each_batch, OnBadImage, Prepare};
use pairloc::data::results::{format_record, ResultFormat};
use pairloc::geometry::camera::Camera;
use pairloc::localizer::{Localizer as Engine, LocalizerOptions, RelPoseMode};
use pairloc::nn::preprocess::{decode, Rgb8};
use pairloc::resume::localize_run_record;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::path::PathBuf;
use std::sync::Mutex;

/// The library's error as the Python exception users expect: OSError for
/// files, ValueError for bad input, RuntimeError for the GPU.
fn to_py(e: pairloc::Error) -> PyErr {
    use pairloc::Error::*;
    let message = e.to_string();
    match e {
        Io { .. } => PyOSError::new_err(message),
        NoAdapter { .. } | NoWebGpu { .. } | AdapterNotFound { .. } | Device { .. } | Gpu(_) => PyRuntimeError::new_err(message),
        _ => PyValueError::new_err(message),
    }
}

/// `pairloc localize`'s options from the keyword arguments; `None` is the
/// library's default, as the CLI's omitted option is.
fn options(relpose: Option<&str>, intrinsics: Option<&str>, candidates: Option<usize>) -> pairloc::Result<LocalizerOptions> {
    let mut options = LocalizerOptions::default();
    if let Some(m) = relpose {
        let mode = RelPoseMode::parse(m).ok_or_else(|| pairloc::Error::Invalid(format!("relpose must be learned, geometric or hybrid, not {m:?}")))?;
        options.relpose = Some(mode);
    }
    options.geometry.query_camera = intrinsics.map(Camera::parse_arg).transpose()?;
    if let Some(n) = candidates {
        options.geometry.candidates = pairloc::relpose::checked_candidates("candidates", n)?;
    }
    Ok(options)
}

/// One localizer: the weights, the map (and its features) on one device.
#[pyclass(module = "pairloc._pairloc")]
struct Localizer {
    engine: Mutex<Engine>,
}

impl Localizer {
    /// Localizes an image and returns its JSON Lines record.
    fn run(&self, py: Python<'_>, image: pairloc::Result<Rgb8>, name: &str, index: usize) -> PyResult<String> {
        let engine = &self.engine;
        py.detach(|| {
            let image = image?;
            let mut engine = engine.lock().map_err(|_| pairloc::Error::Invalid("an earlier call panicked inside this Localizer".into()))?;
            let found = engine.localize(&image)?;
            Ok(format_record(ResultFormat::Jsonl, &engine.record(&found, index, name)))
        })
        .map_err(to_py)
    }
}

#[pymethods]
impl Localizer {
    #[new]
    #[pyo3(signature = (weights, map, relpose=None, intrinsics=None, adapter=None, candidates=None))]
    fn new(py: Python<'_>, weights: String, map: PathBuf, relpose: Option<String>, intrinsics: Option<String>, adapter: Option<String>, candidates: Option<usize>) -> PyResult<Self> {
        py.detach(|| {
            let options = options(relpose.as_deref(), intrinsics.as_deref(), candidates)?;
            Engine::open(&weights, &map, adapter.as_deref(), options)
        })
        .map(|engine| Localizer { engine: Mutex::new(engine) })
        .map_err(to_py)
    }

    /// The record of the image file at `path`.
    fn localize_path(&self, py: Python<'_>, path: PathBuf, index: usize) -> PyResult<String> {
        let name = path.display().to_string();
        let image = pairloc::nn::preprocess::load(&path);
        self.run(py, image, &name, index)
    }

    /// The record of a PNG or JPEG held in memory.
    fn localize_encoded(&self, py: Python<'_>, data: &[u8], name: String, index: usize) -> PyResult<String> {
        let image = decode(data).map_err(|reason| pairloc::Error::Image { path: PathBuf::from(&name), reason });
        self.run(py, image, &name, index)
    }

    /// The record of `height x width` RGB pixels, row-major, 3 bytes each.
    fn localize_rgb(&self, py: Python<'_>, data: &[u8], width: usize, height: usize, name: String, index: usize) -> PyResult<String> {
        let image = if width == 0 || height == 0 || data.len() != width * height * 3 {
            Err(pairloc::Error::Invalid(format!("{name}: {} bytes are not a {height}x{width}x3 RGB image", data.len())))
        } else {
            Ok(Rgb8 { width, height, pixels: data.to_vec() })
        };
        self.run(py, image, &name, index)
    }

    /// Image files as `pairloc localize` reads them: decoded on other
    /// threads while the GPU works, `batch` frames a submission. Returns,
    /// per path in order, (record, "", false) or ("", why it was skipped,
    /// whether that was a file error).
    #[pyo3(signature = (paths, first_index=0, batch=8))]
    fn localize_files(&self, py: Python<'_>, paths: Vec<PathBuf>, first_index: usize, batch: usize) -> PyResult<Vec<(String, String, bool)>> {
        let engine = &self.engine;
        py.detach(|| {
            let mut engine = engine.lock().map_err(|_| pairloc::Error::Invalid("an earlier call panicked inside this Localizer".into()))?;
            let mut out: Vec<(String, String, bool)> = vec![(String::new(), String::new(), false); paths.len()];
            let position: std::collections::HashMap<&std::path::Path, usize> = paths.iter().enumerate().map(|(i, p)| (p.as_path(), i)).collect();
            let mut skipped: Vec<(usize, String, bool)> = Vec::new();
            let mut report = |p: &std::path::Path, e: &pairloc::Error| skipped.push((position[p], e.to_string(), matches!(e, pairloc::Error::Io { .. })));
            let prepare = if engine.needs_gray() { Prepare::TensorAndGray } else { Prepare::Tensor };
            let stop = std::sync::atomic::AtomicBool::new(false);
            let preprocess = engine.preprocess();
            for_each_batch(&paths, preprocess, prepare, batch.max(1), OnBadImage::Skip(&mut report), &stop, |tensors, batch_paths, grays| {
                // A frame that cannot be localized for its own reason is
                // that record's error (named), not the batch's.
                let found = engine.localize_frames_each(tensors, grays, batch_paths.len())?;
                for (path, result) in batch_paths.iter().zip(found) {
                    let i = position[path.as_path()];
                    match result {
                        Ok(loc) => out[i].0 = format_record(ResultFormat::Jsonl, &engine.record(&loc, first_index + i, &path.display().to_string())),
                        Err(e) => out[i].1 = e.of_image(path).to_string(),
                    }
                }
                Ok(())
            })?;
            for (i, why, io) in skipped {
                (out[i].1, out[i].2) = (why, io);
            }
            Ok(out)
        })
        .map_err(to_py)
    }

    /// learned, geometric or hybrid: what this localizer's relative poses are.
    #[getter]
    fn relpose(&self) -> PyResult<&'static str> {
        let engine = self.engine.lock().map_err(|_| PyRuntimeError::new_err("an earlier call panicked inside this Localizer"))?;
        Ok(engine.mode().name())
    }

    /// Map images retrieved and verified per query in the geometric modes;
    /// `None` in learned mode.
    #[getter]
    fn candidates(&self) -> PyResult<Option<usize>> {
        let engine = self.engine.lock().map_err(|_| PyRuntimeError::new_err("an earlier call panicked inside this Localizer"))?;
        let geometric = engine.mode() != RelPoseMode::Learned;
        Ok(engine.verifier().filter(|_| geometric).map(|v| v.options().candidates))
    }
}

/// Descriptors of image files: (little-endian f32 bytes, rows, columns),
/// one row per image in order. `resize` and `crop` default to the model's
/// (what its maps use).
#[pyfunction]
#[pyo3(signature = (weights, paths, adapter=None, batch=8, resize=None, crop=None))]
#[allow(clippy::too_many_arguments)]
fn embed(py: Python<'_>, weights: String, paths: Vec<PathBuf>, adapter: Option<String>, batch: usize, resize: Option<usize>, crop: Option<usize>) -> PyResult<(Vec<u8>, usize, usize)> {
    py.detach(|| {
        let model = pairloc::nn::model::Model::load(&weights)?;
        let gpu = std::sync::Arc::new(pairloc::gpu::Gpu::new(adapter.as_deref())?);
        let mut engine = pairloc::nn::resnet::Engine::new(gpu, &model.backbone)?;
        let prep = model.preprocess_or(resize, crop);
        prep.validate()?;
        let (rows, kept) = embed_files(&mut engine, &paths, prep, batch.max(1), OnBadImage::Fail, &mut |_, _| {})?;
        let d = engine.descriptor_len();
        Ok((rows.iter().flat_map(|v| v.to_le_bytes()).collect(), kept.len(), d))
    })
    .map_err(to_py)
}

/// A dataset's images of `split` (format detected from the layout).
fn dataset_images(dataset: &std::path::Path, split: &str) -> pairloc::Result<Vec<pairloc::data::poses::PosedImage>> {
    let split = pairloc::data::seven_scenes::Split::parse(split).ok_or_else(|| pairloc::Error::Invalid(format!("split must be train or test, not {split:?}")))?;
    pairloc::data::dataset::load(dataset, split, None, None)
}

/// Encodes `images` into `map` (new, or read from `out` to extend) and,
/// with `features`, adds their local features beside it; writes both.
/// Returns (images added, images in the map, images given features).
#[allow(clippy::too_many_arguments)]
fn map_images(
    weights: &str,
    dataset: &std::path::Path,
    out: &std::path::Path,
    split: &str,
    extend: bool,
    intrinsics: Option<&str>,
    features: bool,
    max_keypoints: Option<usize>,
    sift: &str,
    adapter: Option<&str>,
) -> pairloc::Result<(usize, usize, usize)> {
    use pairloc::mapping::{add_images, add_map_features, dataset_root, write_new_map, MapFeatures};
    let camera = intrinsics.map(Camera::parse_arg).transpose()?;
    let backend = pairloc::features::Backend::parse(sift).ok_or_else(|| pairloc::Error::Invalid(format!("sift must be auto, gpu or cpu, not {sift:?}")))?;
    let images = dataset_images(dataset, split)?;
    let model = pairloc::nn::model::Model::load(weights)?;
    let gpu = std::sync::Arc::new(pairloc::gpu::Gpu::new(adapter)?);
    let mut map = if extend {
        let map = pairloc::data::map_file::Map::read(out)?;
        map.check_weights(&model.fingerprint, out)?;
        map
    } else {
        pairloc::data::map_file::Map::new(model.backbone.descriptor_len(), &model.fingerprint, model.preprocess_or(None, None))
    };
    let mut engine = pairloc::nn::resnet::Engine::new(gpu.clone(), &model.backbone)?;
    let added = add_images(&mut map, &mut engine, &images, &dataset_root(dataset), 8, OnBadImage::Fail, &mut |_, _| {})?;
    if extend {
        map.write(out)?;
    } else {
        write_new_map(&map, out)?; // and the features of the map it replaces are gone
    }
    let mut described = 0;
    if features {
        let defaults = pairloc::features::FeatureOptions::default();
        let options = pairloc::features::FeatureOptions { max_keypoints: max_keypoints.unwrap_or(defaults.max_keypoints), backend, ..defaults };
        if let MapFeatures::Written { images, .. } = add_map_features(&gpu, &map, out, &images, dataset, camera, options, extend, &mut |_, _| {})? {
            described = images;
        }
    }
    Ok((added, map.entries.len(), described))
}

/// `pairloc map build` (extend=False) and `pairloc map add` (extend=True).
#[pyfunction]
#[pyo3(signature = (weights, dataset, out, split="train", extend=false, intrinsics=None, features=true, max_keypoints=None, sift="auto", adapter=None))]
#[allow(clippy::too_many_arguments)]
fn build_map(
    py: Python<'_>,
    weights: String,
    dataset: PathBuf,
    out: PathBuf,
    split: &str,
    extend: bool,
    intrinsics: Option<String>,
    features: bool,
    max_keypoints: Option<usize>,
    sift: &str,
    adapter: Option<String>,
) -> PyResult<(usize, usize, usize)> {
    let split = split.to_string();
    let sift = sift.to_string();
    py.detach(|| map_images(&weights, &dataset, &out, &split, extend, intrinsics.as_deref(), features, max_keypoints, &sift, adapter.as_deref())).map_err(to_py)
}

/// `pairloc fuse` of one JSON Lines record (the query's neighbours and
/// their relative poses): the output line, or ValueError with the reason.
#[pyfunction]
#[pyo3(signature = (line, neighbours=None, translation_threshold=None, rotation_threshold=None))]
fn fuse(line: &str, neighbours: Option<usize>, translation_threshold: Option<f64>, rotation_threshold: Option<f64>) -> PyResult<String> {
    // None: `pairloc fuse`'s defaults, which are these.
    let defaults = pairloc::fusion::FusionOptions::default();
    let options = pairloc::fusion::FusionOptions {
        neighbours: neighbours.unwrap_or(defaults.neighbours).max(1),
        translation_threshold_deg: translation_threshold.unwrap_or(defaults.translation_threshold_deg),
        rotation_threshold_deg: rotation_threshold.unwrap_or(defaults.rotation_threshold_deg),
        ..defaults
    };
    pairloc::data::fuse_jsonl::fuse_line(line, &options).map_err(PyValueError::new_err)
}

/// `pairloc eval --report`: the report of localizing a dataset split with
/// ground truth against a map, as JSON text.
#[pyfunction]
#[pyo3(signature = (weights, map, dataset, split="test", relpose=None, intrinsics=None, candidates=None, top=None, adapter=None))]
#[allow(clippy::too_many_arguments)]
fn evaluate(
    py: Python<'_>,
    weights: String,
    map: PathBuf,
    dataset: PathBuf,
    split: &str,
    relpose: Option<String>,
    intrinsics: Option<String>,
    candidates: Option<usize>,
    top: Option<usize>,
    adapter: Option<String>,
) -> PyResult<String> {
    let split = split.to_string();
    py.detach(|| {
        let test = dataset_images(&dataset, &split)?;
        let mut options = options(relpose.as_deref(), intrinsics.as_deref(), candidates)?;
        // As `pairloc eval --top`: retrieved (learned mode), chosen and fused.
        let top = top.unwrap_or(options.top_n).max(1);
        options.top_n = top;
        options.fusion.neighbours = top;
        let mut localizer = Engine::open(&weights, &map, adapter.as_deref(), options)?;
        let poses = localizer.map_poses().to_vec();
        let report = pairloc::eval::evaluate(&mut localizer, &test, &poses, top, false, 8, &mut |_, _| {})?;
        serde_json::to_string(&report).map_err(|e| pairloc::Error::Invalid(e.to_string()))
    })
    .map_err(to_py)
}

/// A JSON Lines results file about to be written by `pairloc.ray`: its run
/// record, as `pairloc localize` writes it (`out` + `.run`), for the
/// weights, map and options the workers will localize with. `done`: the
/// images the whole records of `out` name, being resumed (none: a file
/// begun, its record written); `images`: this run's, as named. A resumed
/// file another run began, or whose records name none of `images`, raises
/// ValueError naming why; one with no record returns the warning to print.
#[pyfunction]
#[pyo3(signature = (out, weights, map, done, images, relpose=None, intrinsics=None, candidates=None))]
#[allow(clippy::too_many_arguments)]
fn begin_results(
    py: Python<'_>,
    out: PathBuf,
    weights: String,
    map: PathBuf,
    done: Vec<String>,
    images: Vec<String>,
    relpose: Option<String>,
    intrinsics: Option<String>,
    candidates: Option<usize>,
) -> PyResult<Option<String>> {
    py.detach(|| {
        let options = options(relpose.as_deref(), intrinsics.as_deref(), candidates)?;
        // The mode the workers' localizers resolve to, without a device.
        let has_head = pairloc::nn::model::Model::load(&weights)?.head.is_some();
        let features_path = pairloc::data::feature_file::path_for_map(&map);
        let has_features = features_path.is_file();
        let mode = pairloc::localizer::resolve_mode(options.relpose, has_features, has_head);
        let features = (mode != RelPoseMode::Learned && has_features).then(|| pairloc::data::feature_file::FeatureFile::open(&features_path)).transpose()?;
        let run = localize_run_record(&map, ResultFormat::Jsonl, &options, mode, features.as_ref(), &[])?;
        pairloc::resume::begin_results(&out, &run, &done.into_iter().collect(), &images)
    })
    .map_err(to_py)
}

/// The library's version.
#[pyfunction]
fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

#[pymodule]
fn _pairloc(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Localizer>()?;
    m.add_function(wrap_pyfunction!(embed, m)?)?;
    m.add_function(wrap_pyfunction!(build_map, m)?)?;
    m.add_function(wrap_pyfunction!(fuse, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(begin_results, m)?)?;
    m.add_function(wrap_pyfunction!(version, m)?)?;
    Ok(())
}
