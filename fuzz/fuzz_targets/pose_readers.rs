//! Every text reader of posed images and cameras on the same arbitrary
//! text: CSV, Cambridge, COLMAP images.txt and cameras.txt, 7-Scenes pose
//! and split files, intrinsics.txt and the --intrinsics argument.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pairloc::data::{cambridge, colmap, csv, seven_scenes};
use std::path::PathBuf;

fn scratch() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pairloc-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join("input.txt")
}

fuzz_target!(|data: &[u8]| {
    thread_local!(static PATH: PathBuf = scratch());
    PATH.with(|path| {
        std::fs::write(path, data).unwrap();
        let dir = path.parent().unwrap();
        let _ = csv::read(path, "s");
        let _ = cambridge::read(path);
        let _ = colmap::read(path, dir, "s");
        let _ = colmap::read_cameras(path);
        let _ = seven_scenes::read_pose(path);
        let _ = seven_scenes::read_split(path);
        let _ = pairloc::geometry::camera::read_intrinsics_txt(path);
    });
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = pairloc::geometry::camera::Camera::parse_arg(text);
    }
});
