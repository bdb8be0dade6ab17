//! GPU retrieval against a CPU reference: top N by dot product, ties to the
//! lower index, exclusions, scene labels, split maps, f16 storage.

mod common;

use common::*;
use pairloc::rng::SplitMix64;
use pairloc::retrieval::{ScanKernel, Hit, MapIndex, Precision, Query};

/// Scores are f32 sums of up to 512 products against f64.
const SCORE_MAX_REL: f32 = 1e-5;

fn random(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = SplitMix64(seed);
    (0..len).map(|_| rng.next_signed_unit()).collect()
}

/// Best first, ties to the lower index.
fn reference(map: &[f32], dim: usize, q: &[f32], n: usize, keep: impl Fn(usize) -> bool) -> Vec<(usize, f64)> {
    let mut scored: Vec<(usize, f64)> = map
        .chunks(dim)
        .enumerate()
        .filter(|(i, _)| keep(*i))
        .map(|(i, row)| (i, row.iter().zip(q).map(|(a, b)| *a as f64 * *b as f64).sum()))
        .collect();
    scored.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    scored.truncate(n);
    scored
}

fn assert_hits(hits: &[Hit], expected: &[(usize, f64)], what: &str) {
    let got: Vec<usize> = hits.iter().map(|h| h.index as usize).collect();
    let want: Vec<usize> = expected.iter().map(|e| e.0).collect();
    assert_eq!(got, want, "{what}");
    for (h, e) in hits.iter().zip(expected) {
        let scale = e.1.abs().max(1.0) as f32;
        assert!((h.score - e.1 as f32).abs() <= SCORE_MAX_REL * scale, "{what}: score {} vs {}", h.score, e.1);
    }
}

/// The plain pass 1, then the subgroup scans (batched for several queries,
/// split for one; a named skip where the adapter lacks 8-wide subgroups, a
/// failure where `PAIRLOC_REQUIRE_ALL_VARIANTS` is set, as scripts/test.sh
/// sets it). `check` gets the index and whether the subgroup scans are on.
fn for_each_scan(index: &mut MapIndex, mut check: impl FnMut(&MapIndex, &str)) {
    index.use_subgroup_scans(false);
    assert_eq!((index.scan_kernel(1), index.scan_kernel(8)), (ScanKernel::Plain, ScanKernel::Plain));
    check(index, "plain");
    index.use_subgroup_scans(true);
    if index.scan_kernel(8) == ScanKernel::Batched {
        assert_eq!(index.scan_kernel(1), ScanKernel::Split);
        check(index, "subgroup");
    } else {
        common::skip_variant("the adapter cannot run the subgroup retrieval scans (no 8-wide subgroups)");
    }
}

#[test]
fn top_n_matches_reference_on_odd_sizes_and_split_maps() {
    let gpu = gpu();
    for (rows, dim, chunk_rows, n) in [(1007, 512, usize::MAX, 5), (2500, 37, 700, 7), (3, 8, 1, 5), (20000, 64, 6000, 32)] {
        let map = random(rows * dim, rows as u64);
        let mut index = MapIndex::with_chunk_rows(gpu.clone(), &map, dim, None, Precision::F32, chunk_rows).unwrap();
        assert_eq!(index.chunk_count(), rows.div_ceil(chunk_rows.min(rows)));
        // 1 query (split scan), 3, and 11: one subgroup of 8 full, one with 5 idle lanes.
        for count in [1, 3, 11] {
            let qs: Vec<Vec<f32>> = (0..count).map(|i| random(dim, 100 + i)).collect();
            let queries: Vec<Query> = qs.iter().map(|q| Query { descriptor: q, exclude: &[], scene: None }).collect();
            for_each_scan(&mut index, |index, kernel| {
                let results = index.search(&queries, n).unwrap();
                for (q, hits) in qs.iter().zip(&results) {
                    assert_hits(hits, &reference(&map, dim, q, n, |_| true), &format!("{kernel} {rows}x{dim} chunks of {chunk_rows}"));
                }
            });
        }
    }
}

#[test]
fn ties_go_to_the_lower_index() {
    let gpu = gpu();
    let dim = 16;
    // Rows 3, 10, 11 and 40 are the same vector: equal scores, exactly.
    let mut map: Vec<f32> = (0..64 * dim).map(|i| ((i * 7919) % 13) as f32 - 6.0).collect();
    let best: Vec<f32> = (0..dim).map(|i| (i % 5) as f32).collect();
    for r in [40, 11, 3, 10] {
        map[r * dim..(r + 1) * dim].copy_from_slice(&best);
    }
    let mut index = MapIndex::with_chunk_rows(gpu, &map, dim, None, Precision::F32, 17).unwrap();
    let query = Query { descriptor: &best, exclude: &[], scene: None };
    for_each_scan(&mut index, |index, kernel| {
        for batch in [&[query][..], &[query, query]] {
            for hits in index.search(batch, 4).unwrap() {
                let got: Vec<u32> = hits.iter().map(|h| h.index).collect();
                assert_eq!(got, vec![3, 10, 11, 40], "{kernel} batch {}", batch.len());
            }
        }
    });
}

#[test]
fn exclusions_and_scene_labels_are_respected() {
    let gpu = gpu();
    let (rows, dim) = (500, 32);
    let map = random(rows * dim, 9);
    let labels: Vec<u32> = (0..rows as u32).map(|i| i % 3).collect();
    let mut index = MapIndex::with_chunk_rows(gpu, &map, dim, Some(&labels), Precision::F32, 128).unwrap();
    // The query is map row 77 itself: excluded, it must not come back.
    let q = map[77 * dim..78 * dim].to_vec();
    let exclude = [77u32, 5];
    let queries = [
        Query { descriptor: &q, exclude: &exclude, scene: None },
        Query { descriptor: &q, exclude: &exclude, scene: Some(2) },
        Query { descriptor: &q, exclude: &[], scene: Some(2) },
    ];
    for_each_scan(&mut index, |index, _| {
        let alone = index.search(&queries[1..2], 6).unwrap();
        assert_hits(&alone[0], &reference(&map, dim, &q, 6, |i| i != 77 && i != 5 && i % 3 == 2), "alone, excluded, scene 2");
        let results = index.search(&queries, 6).unwrap();
        assert_hits(&results[0], &reference(&map, dim, &q, 6, |i| i != 77 && i != 5), "excluded");
        assert_hits(&results[1], &reference(&map, dim, &q, 6, |i| i != 77 && i != 5 && i % 3 == 2), "excluded, scene 2");
        assert_hits(&results[2], &reference(&map, dim, &q, 6, |i| i % 3 == 2), "scene 2");
        assert_eq!(results[2][0].index, 77, "row 77 is in scene 2 and is its own best match");
    });
}

#[test]
fn fewer_eligible_rows_than_n_gives_fewer_hits() {
    let gpu = gpu();
    let map = random(10 * 8, 3);
    let labels = [0, 1, 1, 0, 0, 0, 1, 0, 0, 0];
    let mut index = MapIndex::new(gpu, &map, 8, Some(&labels), Precision::F32).unwrap();
    let q = random(8, 4);
    for_each_scan(&mut index, |index, kernel| {
        let hits = index.search(&[Query { descriptor: &q, exclude: &[2], scene: Some(1) }], 5).unwrap();
        assert_hits(&hits[0], &reference(&map, 8, &q, 5, |i| labels[i] == 1 && i != 2), &format!("{kernel}: two eligible"));
        assert_eq!(hits[0].len(), 2);
    });
}

#[test]
fn f16_map_ranks_as_the_rounded_values_do() {
    let gpu = gpu();
    let (rows, dim) = (3000, 512);
    let map = random(rows * dim, 21);
    let rounded: Vec<f32> = map.iter().map(|v| half::f16::from_f32(*v).to_f32()).collect();
    let mut index = MapIndex::with_chunk_rows(gpu, &map, dim, None, Precision::F16, 1100).unwrap();
    let qs: Vec<Vec<f32>> = (0..9).map(|i| random(dim, 22 + i)).collect();
    let queries: Vec<Query> = qs.iter().map(|q| Query { descriptor: q, exclude: &[], scene: None }).collect();
    for_each_scan(&mut index, |index, kernel| {
        for batch in [&queries[..1], &queries[..]] {
            for (q, hits) in qs.iter().zip(index.search(batch, 10).unwrap()) {
                assert_hits(&hits, &reference(&rounded, dim, q, 10, |_| true), &format!("f16 {kernel} batch {}", batch.len()));
            }
        }
    });
}

#[test]
fn bad_maps_and_queries_are_errors() {
    let gpu = gpu();
    assert!(MapIndex::new(gpu.clone(), &[1.0; 10], 4, None, Precision::F32).is_err());
    let nan = MapIndex::new(gpu.clone(), &[f32::NAN; 8], 4, None, Precision::F32);
    assert!(nan.err().map(|e| e.to_string()).unwrap_or_default().contains("row 0"));
    let index = MapIndex::new(gpu, &[1.0; 8], 4, None, Precision::F32).unwrap();
    assert!(index.search(&[Query { descriptor: &[1.0; 3], exclude: &[], scene: None }], 1).is_err());
    assert!(index.search(&[Query { descriptor: &[1.0; 4], exclude: &[], scene: None }], 33).is_err());
}

#[test]
fn large_query_batches_are_split_and_keep_their_order() {
    let gpu = gpu();
    let (rows, dim) = (40_000, 8);
    let map = random(rows * dim, 31);
    let mut index = MapIndex::new(gpu, &map, dim, None, Precision::F32).unwrap();
    // 300 queries x 2500 invocations x 32 x 8 bytes is far over one 128 MiB binding.
    let qs: Vec<Vec<f32>> = (0..300).map(|i| map[(i * 97) * dim..(i * 97 + 1) * dim].to_vec()).collect();
    let queries: Vec<Query> = qs.iter().map(|q| Query { descriptor: q, exclude: &[], scene: None }).collect();
    for_each_scan(&mut index, |index, kernel| {
        let results = index.search(&queries, 32).unwrap();
        assert_eq!(results.len(), 300);
        for (i, (q, hits)) in qs.iter().zip(&results).enumerate().step_by(37) {
            assert_hits(hits, &reference(&map, dim, q, 32, |_| true), &format!("{kernel} query {i}"));
        }
    });
}
