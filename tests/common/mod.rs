//! Shared test helpers: fixtures, the GPU, named tolerances.
#![allow(dead_code)]

use pairloc::data::npy;
use pairloc::gpu::Gpu;
use std::path::PathBuf;
use std::sync::Arc;

pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

pub fn load_npy(name: &str) -> (Vec<f32>, Vec<usize>) {
    npy::read_f32(&fixture(name)).unwrap_or_else(|e| panic!("fixture {name}: {e}"))
}

/// The test GPU: `$PAIRLOC_ADAPTER` or the best adapter (lavapipe in CI).
pub fn gpu() -> Arc<Gpu> {
    Arc::new(Gpu::new(None).expect("a Vulkan adapter (install mesa-vulkan-drivers)"))
}

/// The map of the committed 7-Scenes-layout dataset's train split
/// (`fixtures/datasets/seven_scenes`, six images), encoded with `weights`.
pub fn seven_scenes_fixture_map(weights: &str) -> pairloc::data::map_file::Map {
    use pairloc::data::{dataset, seven_scenes::Split};
    let root = fixture("datasets/seven_scenes");
    let train = dataset::load(&root, Split::Train, None, None).unwrap();
    let model = pairloc::nn::model::Model::load(weights).unwrap();
    pairloc::mapping::build_map(gpu(), &model, Default::default(), &train, &root, 4, pairloc::batch::OnBadImage::Fail, &mut |_, _| {}).unwrap()
}

/// Set by `scripts/test.sh` (so in CI, on lavapipe, which runs them all):
/// a kernel variant the adapter cannot run then fails the test instead of
/// being skipped.
pub const REQUIRE_ALL_VARIANTS: &str = "PAIRLOC_REQUIRE_ALL_VARIANTS";

/// A kernel variant the adapter cannot run (`why`, e.g. "the adapter cannot
/// run the subgroup matching kernel"): a failure where
/// [`REQUIRE_ALL_VARIANTS`] is set, else a skip named on stderr.
pub fn skip_variant(why: &str) {
    if std::env::var_os(REQUIRE_ALL_VARIANTS).is_some() {
        panic!("{REQUIRE_ALL_VARIANTS} is set and {why}");
    }
    eprintln!("SKIPPED: {why}");
}

/// max |a - e| / max |e|
pub fn max_rel_err(actual: &[f32], expected: &[f32]) -> f32 {
    assert_eq!(actual.len(), expected.len(), "lengths differ");
    let scale = expected.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(f32::MIN_POSITIVE);
    actual.iter().zip(expected).fold(0.0f32, |m, (a, e)| m.max((a - e).abs())) / scale
}

pub fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum();
    let na: f64 = a.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    dot / (na * nb)
}

/// Writes a state dict as safetensors in the given dtype (f32, f16, bf16).
pub fn write_safetensors(map: &pairloc::nn::tensor::TensorMap, dtype: safetensors::Dtype, path: &std::path::Path) {
    write_safetensors_with_metadata(map, dtype, path, None);
}

/// As [`write_safetensors`], with `__metadata__` strings.
pub fn write_safetensors_with_metadata(
    map: &pairloc::nn::tensor::TensorMap,
    dtype: safetensors::Dtype,
    path: &std::path::Path,
    metadata: Option<std::collections::HashMap<String, String>>,
) {
    let mut names: Vec<&String> = map.keys().collect();
    names.sort();
    let encoded: Vec<(String, Vec<usize>, Vec<u8>)> = names
        .into_iter()
        .map(|name| {
            let t = &map[name];
            let bytes: Vec<u8> = match dtype {
                safetensors::Dtype::F32 => t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                safetensors::Dtype::F16 => t.data.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect(),
                safetensors::Dtype::BF16 => t.data.iter().flat_map(|v| half::bf16::from_f32(*v).to_le_bytes()).collect(),
                other => panic!("unsupported test dtype {other:?}"),
            };
            (name.clone(), t.shape.clone(), bytes)
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = encoded
        .iter()
        .map(|(n, s, b)| (n.clone(), safetensors::tensor::TensorView::new(dtype, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize_to_file(views, &metadata, path).unwrap();
}

/// A fresh empty directory under the target dir.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Uniform and Gaussian draws from the project's splitmix64, and the
/// random vectors and rotations the geometry tests build scenes from.
pub struct Rng(pub pairloc::rng::SplitMix64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(pairloc::rng::SplitMix64(seed))
    }
    /// In [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0.uniform()
    }
    pub fn normal(&mut self) -> f64 {
        self.0.normal()
    }
    pub fn vec(&mut self, scale: f64) -> pairloc::geometry::Vec3 {
        pairloc::geometry::Vec3::new(self.normal(), self.normal(), self.normal()) * scale
    }
    /// Uniform on SO(3) (a normalised Gaussian quaternion).
    pub fn rotation(&mut self) -> pairloc::geometry::Rot {
        pairloc::geometry::Rot::from_quaternion(nalgebra::Quaternion::new(self.normal(), self.normal(), self.normal(), self.normal()))
    }
    /// A rotation of Gaussian angle (`sigma_deg` per axis) about a random axis.
    pub fn perturbation(&mut self, sigma_deg: f64) -> pairloc::geometry::Rot {
        pairloc::geometry::Rot::from_scaled_axis(self.vec(sigma_deg.to_radians()))
    }
}
