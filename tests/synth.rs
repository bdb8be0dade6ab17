//! pairloc synth: poses agree with what was drawn (within a pixel), the
//! output is the 7-Scenes layout, images have texture, views spread as
//! hand-held sequences do, and a seed gives the same images.

mod common;

use common::*;
use pairloc::data::seven_scenes::{self, Split};
use pairloc::geometry::{rotation_angle_deg, Vec3};
use pairloc::synth::render::{Intrinsics, Lighting, Renderer};
use pairloc::synth::scene::{Material, Scene};
use pairloc::synth::trajectory::look;
use pairloc::synth::{generate, SynthOptions};

#[test]
fn a_box_is_drawn_where_the_pose_and_intrinsics_project_it() {
    let gpu = gpu();
    let (w, h) = (160u32, 120u32);
    let k = Intrinsics::default_for(w, h);
    for (min, max, eye) in [
        (Vec3::new(3.0, -0.4, 0.8), Vec3::new(3.5, 0.5, 1.4), Vec3::new(0.0, 0.1, 1.2)),
        (Vec3::new(2.0, 0.3, 0.2), Vec3::new(2.4, 0.9, 0.7), Vec3::new(-0.5, -0.7, 1.5)),
    ] {
        let mut scene = Scene::default();
        let id = scene.cuboid(min, max, Material::Furniture, Material::Poster, 1.0);
        let mut renderer = Renderer::new(&gpu, &scene, w, h).unwrap();
        let centre = (min + max) / 2.0;
        let pose = look(eye, centre - eye + Vec3::new(0.1, 0.05, -0.03), 0.04);
        let room = pairloc::synth::scene::Room { name: "t".into(), min: Vec3::zeros(), max: Vec3::new(5.0, 5.0, 3.0), lights: vec![] };
        let frame = renderer.render(&gpu, &pose, &k, &Lighting::for_sequence(&room, 1)).unwrap();
        // The silhouette's pixel extent against the projected corners'.
        let corners: Vec<(f64, f64, f64)> = (0..8)
            .map(|c| Vec3::new(if c & 1 == 0 { min.x } else { max.x }, if c & 2 == 0 { min.y } else { max.y }, if c & 4 == 0 { min.z } else { max.z }))
            .map(|p| k.project(&pose, &p).unwrap())
            .collect();
        let (umin, umax) = corners.iter().fold((f64::MAX, f64::MIN), |a, c| (a.0.min(c.0), a.1.max(c.0)));
        let (vmin, vmax) = corners.iter().fold((f64::MAX, f64::MIN), |a, c| (a.0.min(c.1), a.1.max(c.1)));
        let pixels: Vec<(usize, usize)> = (0..(w * h) as usize).filter(|i| frame.object[*i] == id).map(|i| (i % w as usize, i / w as usize)).collect();
        assert!(!pixels.is_empty());
        let (pu0, pu1) = pixels.iter().fold((usize::MAX, 0), |a, p| (a.0.min(p.0), a.1.max(p.0)));
        let (pv0, pv1) = pixels.iter().fold((usize::MAX, 0), |a, p| (a.0.min(p.1), a.1.max(p.1)));
        for (drawn, projected) in [(pu0, umin), (pu1, umax), (pv0, vmin), (pv1, vmax)] {
            assert!((drawn as f64 - projected).abs() <= 1.0, "silhouette edge {drawn} vs projected {projected:.2}");
        }
        // Depth: at the pixel where the centre of the face towards the camera
        // (x = min.x; the camera is at smaller x) projects, the drawn depth
        // is that point's depth along the optical axis.
        let face_centre = Vec3::new(min.x, centre.y, centre.z);
        let (u, v, z) = k.project(&pose, &face_centre).unwrap();
        let i = v.round() as usize * w as usize + u.round() as usize;
        assert_eq!(frame.object[i], id);
        // One pixel of offset moves the depth on an oblique face by at most ~1%.
        assert!((frame.depth[i] as f64 - z).abs() < 0.01 * z, "depth {} vs {z}", frame.depth[i]);
    }
}

fn small_set(dir: &std::path::Path, seed: u64) -> SynthOptions {
    let options = SynthOptions { rooms: 2, frames: 36, width: 128, height: 96, seed, ..Default::default() };
    generate(&gpu(), dir, &options, |_, _| {}).unwrap();
    options
}

#[test]
fn output_is_the_seven_scenes_layout_with_texture_and_hand_held_motion() {
    let dir = temp_dir("synth_layout");
    small_set(&dir, 1);
    let train = seven_scenes::read(&dir, Split::Train).unwrap();
    let test = seven_scenes::read(&dir, Split::Test).unwrap();
    assert_eq!((train.len(), test.len()), (2 * 24, 2 * 12));
    assert_eq!(train.iter().filter(|p| p.scene == "room1").count(), 24);
    let k: Vec<f64> = std::fs::read_to_string(dir.join("intrinsics.txt")).unwrap().split_whitespace().map(|v| v.parse().unwrap()).collect();
    assert_eq!(k.len(), 6);
    assert_eq!((k[4], k[5]), (128.0, 96.0));
    // Texture: mean gradient magnitude of grey levels, per image.
    for img in train.iter().step_by(5) {
        let rgb = pairloc::nn::preprocess::load(&img.path).unwrap();
        let grey: Vec<f64> = rgb.pixels.chunks(3).map(|p| (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0).collect();
        let (w, h) = (rgb.width, rgb.height);
        let mut energy = 0.0;
        for y in 0..h - 1 {
            for x in 0..w - 1 {
                energy += (grey[y * w + x + 1] - grey[y * w + x]).abs() + (grey[(y + 1) * w + x] - grey[y * w + x]).abs();
            }
        }
        let mean = energy / ((w - 1) * (h - 1)) as f64;
        assert!(mean > 2.0, "{}: mean gradient {mean:.2} grey levels", img.path.display());
    }
    // Neighbouring frames: hand-held steps at 10 fps.
    let seq: Vec<_> = train.iter().filter(|p| p.path.to_string_lossy().contains("room0/seq-01")).collect();
    let steps: Vec<(f64, f64)> =
        seq.windows(2).map(|w| ((w[1].pose.center - w[0].pose.center).norm(), rotation_angle_deg(&w[0].pose.rotation, &w[1].pose.rotation))).collect();
    let mut baselines: Vec<f64> = steps.iter().map(|s| s.0).collect();
    let mut angles: Vec<f64> = steps.iter().map(|s| s.1).collect();
    baselines.sort_by(f64::total_cmp);
    angles.sort_by(f64::total_cmp);
    let (b, a) = (baselines[baselines.len() / 2], angles[angles.len() / 2]);
    assert!((0.002..0.1).contains(&b), "median step {b} m");
    assert!((0.1..10.0).contains(&a), "median turn {a} deg");
    assert!(angles.last().unwrap() < &30.0, "no jumps between frames");
}

#[test]
fn a_seed_gives_the_same_images() {
    let (a, b, c) = (temp_dir("synth_seed_a"), temp_dir("synth_seed_b"), temp_dir("synth_seed_c"));
    small_set(&a, 5);
    small_set(&b, 5);
    small_set(&c, 6);
    let frame = "room1/seq-02/frame-000007.color.png";
    let read = |d: &std::path::Path| std::fs::read(d.join(frame)).unwrap();
    assert_eq!(read(&a), read(&b));
    assert_ne!(read(&a), read(&c));
}

/// `train_stride` (the demo renders only its map's frames): the kept frames
/// are the full render's, byte for byte, with the same poses and frame
/// numbers; the frames between are absent; test walks stay whole.
#[test]
fn a_train_stride_renders_the_same_frames_and_skips_the_rest() {
    let (full, sparse) = (temp_dir("synth_stride_full"), temp_dir("synth_stride_sparse"));
    let options = small_set(&full, 3);
    generate(&gpu(), &sparse, &SynthOptions { train_stride: 5, ..options }, |_, _| {}).unwrap();
    let relative = |root: &std::path::Path, images: Vec<pairloc::data::poses::PosedImage>| {
        images.into_iter().map(|i| (i.path.strip_prefix(root).unwrap().to_path_buf(), i.pose)).collect::<Vec<_>>()
    };
    let train_full = relative(&full, seven_scenes::read(&full, Split::Train).unwrap());
    let train_sparse = relative(&sparse, seven_scenes::read(&sparse, Split::Train).unwrap());
    // 2 rooms x 2 walks of 12 frames: frames 0, 5, 10 of each.
    let kept: Vec<_> = train_full.iter().filter(|(p, _)| {
        let name = p.file_name().unwrap().to_string_lossy();
        ["frame-000000", "frame-000005", "frame-000010"].iter().any(|f| name.starts_with(f))
    }).cloned().collect();
    assert_eq!(kept.len(), 2 * 2 * 3);
    assert_eq!(train_sparse.len(), kept.len());
    for ((a, pa), (b, pb)) in kept.iter().zip(&train_sparse) {
        assert_eq!(a, b);
        assert_eq!(pa.center, pb.center, "{}", a.display());
        assert_eq!(std::fs::read(full.join(a)).unwrap(), std::fs::read(sparse.join(b)).unwrap(), "{}", a.display());
    }
    let test_full = relative(&full, seven_scenes::read(&full, Split::Test).unwrap());
    let test_sparse = relative(&sparse, seven_scenes::read(&sparse, Split::Test).unwrap());
    assert_eq!(test_full.iter().map(|t| &t.0).collect::<Vec<_>>(), test_sparse.iter().map(|t| &t.0).collect::<Vec<_>>());
    assert_eq!(test_sparse.len(), 2 * 12);
}

/// The materials' hash (`hash2` in shaders/synth.wgsl) repeats on no
/// shift of up to 100 cells of the integer lattice that `noise()` feeds
/// it: a period there is a texture that repeats on every wall, which SIFT
/// then matches from one wall to the next (version 1's hash repeated every
/// 50 cells in x and 100 in y: 0.83 m of wall grain). Read on the device
/// through a compute entry point added to the shader's own source.
#[test]
fn the_texture_hash_repeats_on_no_lattice_shift_up_to_100_cells() {
    const PROBE: &str = "
@group(0) @binding(7) var<storage, read_write> probe: array<f32>;
@compute @workgroup_size(PROBE_GROUP)
fn probe_hash(@builtin(global_invocation_id) id: vec3<u32>) {
    if (id.x < arrayLength(&probe)) {
        probe[id.x] = hash2(vec2<f32>(f32(id.x % PROBE_WIDTH), f32(id.x / PROBE_WIDTH)));
    }
}";
    const W: usize = 400;
    const H: usize = 200;
    const GROUP: usize = 64;
    const MAX_SHIFT: usize = 100;
    let gpu = gpu();
    let constants = [("PROBE_WIDTH", W as u32), ("PROBE_GROUP", GROUP as u32)];
    let source = pairloc::gpu::wgsl::assemble(&constants, &[include_str!("../shaders/synth.wgsl"), PROBE]);
    let pipeline = gpu.pipeline(&gpu.shader("synth.wgsl + probe", &source), "probe_hash");
    let out = gpu.storage("probe", (W * H * 4) as u64).unwrap();
    let dispatch = pairloc::gpu::Dispatch {
        bind_group: pairloc::gpu::bind_numbered(&gpu, &pipeline, &[(7, &out)]),
        pipeline,
        workgroups: [(W * H).div_ceil(GROUP) as u32, 1, 1],
    };
    pairloc::gpu::submit(&gpu, [&dispatch], |_| {});
    let h = gpu.download(&out, W * H).unwrap();
    assert!(h.iter().all(|v| (0.0..1.0).contains(v)), "values in [0, 1)");
    let mean = h.iter().map(|&v| v as f64).sum::<f64>() / h.len() as f64;
    // Uniform values: the mean of 80 000 has a standard deviation of 0.001.
    assert!((mean - 0.5).abs() < 0.01, "mean {mean:.4}");
    let at = |x: usize, y: usize| h[y * W + x];
    // Two independent uniform values are within 1e-3 of each other 0.2 %
    // of the time; a period makes it every time.
    let same_share = |dx: usize, dy: usize| {
        let (mut same, mut all) = (0usize, 0usize);
        for y in 0..H - dy {
            for x in 0..W - dx {
                all += 1;
                same += ((at(x, y) - at(x + dx, y + dy)).abs() < 1e-3) as usize;
            }
        }
        same as f64 / all as f64
    };
    for shift in 1..=MAX_SHIFT {
        for (dx, dy) in [(shift, 0), (0, shift), (shift, shift)] {
            let share = same_share(dx, dy);
            assert!(share < 0.01, "shift ({dx}, {dy}): {:.1} % of cells hash alike", share * 100.0);
        }
    }
}
