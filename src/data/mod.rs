//! Data formats, one file each: posed-image datasets (7-Scenes, Cambridge
//! Landmarks, COLMAP, CSV), the map and its feature file, localization
//! results and the run record beside them, `pairloc fuse`'s JSON Lines, and
//! `.npy`.

pub mod atomic;
pub mod cambridge;
pub mod colmap;
pub mod csv;
pub mod dataset;
pub mod feature_file;
pub mod fuse_jsonl;
pub mod map_file;
pub mod npy;
pub mod poses;
pub mod results;
pub mod run_record;
pub mod seven_scenes;
