//! Host round trips per frame, counted (`pairloc::gpu::readbacks`, every
//! device's readbacks): the GPU-resident path reads back once per batch
//! of frames, the staged one once per stage. The count is the process's,
//! so this file holds one test: no other test's readbacks fall between.

mod common;

use common::*;
use pairloc::data::dataset;
use pairloc::data::seven_scenes::Split;
use pairloc::localizer::{Localizer, LocalizerOptions, RelPoseMode};
use pairloc::nn::model::Model;

const WEIGHTS: &str = "synthetic:resnet18";

#[test]
fn the_resident_path_reads_back_once_a_batch_and_the_staged_one_once_a_stage() {
    let test = dataset::load(&fixture("datasets/seven_scenes"), Split::Test, None, None).unwrap();
    let model = Model::load(WEIGHTS).unwrap();
    let map = seven_scenes_fixture_map(WEIGHTS);
    let tensors: Vec<f32> = test.iter().take(2).flat_map(|t| map.preprocess.tensor(&pairloc::nn::preprocess::load(&t.path).unwrap()).unwrap()).collect();
    let per_frame = tensors.len() / 2;
    let readbacks_of = |resident: bool, frames: usize| {
        let options = LocalizerOptions { gpu_resident: resident, relpose: Some(RelPoseMode::Learned), ..LocalizerOptions::default() };
        let mut localizer = Localizer::new(gpu(), &model.backbone, model.head.as_ref(), &map, options).unwrap();
        let before = pairloc::gpu::readbacks();
        let found = localizer.localize_tensors(&tensors[..frames * per_frame], frames).unwrap();
        assert_eq!(found.len(), frames);
        pairloc::gpu::readbacks() - before
    };
    // Backbone, normalisation, retrieval and the head in one submission.
    assert_eq!(readbacks_of(true, 1), 1);
    assert_eq!(readbacks_of(true, 2), 1);
    // Encode, retrieve, head: one each.
    assert_eq!(readbacks_of(false, 1), 3);
}
