//! The GPU matcher against the CPU reference: nearest-two scores and
//! indices equal exactly (integer dot products, see shaders/match.wgsl),
//! on sets whose sizes are not multiples of the workgroup (64) or the tile
//! (32), empty and one-row sets, duplicated rows (ties to the lower index),
//! and many pairs in one submission; ratio test and mutual check on top.
//! Both kernels: the tiled one, then the subgroup one in both its register
//! tiles (`SubgroupTile`; a named skip where
//! the adapter lacks 8-wide subgroups, a failure where
//! `PAIRLOC_REQUIRE_ALL_VARIANTS` is set, as scripts/test.sh sets it).

mod common;

use pairloc::features::{root_sift_u8, Features, DESCRIPTOR_LEN};
use pairloc::matching::store::{CallSet, Placed};
use pairloc::matching::{nearest_two_cpu, select_matches, MatchKernel, MatchOptions, Matcher, SubgroupTile};
use pairloc::rng::SplitMix64;

/// `check` on the tiled kernel, then on the subgroup one where the adapter runs it.
fn for_each_kernel(mut check: impl FnMut(&Matcher, &str)) {
    let mut matcher = Matcher::new(common::gpu());
    matcher.use_subgroup_kernel(false);
    assert_eq!(matcher.kernel(), MatchKernel::Tiled);
    check(&matcher, "tiled");
    matcher.use_subgroup_kernel(true);
    if matcher.kernel() == MatchKernel::Subgroup {
        // Both register tiles, whichever this host's adapter picks.
        for (tile, name) in [(SubgroupTile::WIDE, "subgroup 3x8"), (SubgroupTile::NARROW, "subgroup 6x1")] {
            matcher.use_subgroup_tile(tile);
            assert_eq!(matcher.subgroup_tile(), tile);
            check(&matcher, name);
        }
    } else {
        common::skip_variant("the adapter cannot run the subgroup matching kernel (no 8-wide subgroups)");
    }
}

/// Random RootSIFT-like descriptors: sparse non-negative histograms.
fn random_features(rng: &mut SplitMix64, n: usize) -> Features {
    let mut descriptors = Vec::with_capacity(n * DESCRIPTOR_LEN);
    for _ in 0..n {
        let raw: Vec<f32> = (0..DESCRIPTOR_LEN).map(|_| if rng.next_u64().is_multiple_of(3) { (rng.next_u64() % 1000) as f32 } else { 0.0 }).collect();
        descriptors.extend(root_sift_u8(&raw));
    }
    let keypoints = (0..n).map(|i| [i as f32, 0.0]).collect();
    Features { width: 640, height: 480, keypoints, descriptors }
}

/// `b` holds noisy copies of the first `shared` rows of `a`, then others.
fn related(rng: &mut SplitMix64, a: &Features, shared: usize, extra: usize) -> Features {
    let mut b = random_features(rng, shared + extra);
    for i in 0..shared.min(a.len()) {
        for k in 0..DESCRIPTOR_LEN {
            let v = a.descriptors[i * DESCRIPTOR_LEN + k] as i32 + (rng.next_u64() % 7) as i32 - 3;
            b.descriptors[i * DESCRIPTOR_LEN + k] = v.clamp(0, 255) as u8;
        }
    }
    b
}

#[test]
fn gpu_nearest_two_equals_cpu_reference() {
    let mut rng = SplitMix64(3);
    let mut sets: Vec<Features> = [0, 1, 31, 33, 64, 65, 100, 333].iter().map(|&n| random_features(&mut rng, n)).collect();
    // Ties: a set holding one row twice (at 5 and 40).
    let mut dup = random_features(&mut rng, 70);
    let row: Vec<u8> = dup.descriptor(5).to_vec();
    dup.descriptors[40 * DESCRIPTOR_LEN..41 * DESCRIPTOR_LEN].copy_from_slice(&row);
    sets.push(dup);
    let refs: Vec<&Features> = sets.iter().collect();
    let mut pairs = Vec::new();
    for a in 0..sets.len() {
        for b in 0..sets.len() {
            pairs.push((a, b));
        }
    }
    for_each_kernel(|matcher, kernel| {
        let gpu = matcher.nearest_two(&refs, &pairs).unwrap();
        let mut compared = 0;
        for (&(a, b), got) in pairs.iter().zip(&gpu) {
            let want = nearest_two_cpu(&sets[a], &sets[b]);
            assert_eq!(got, &want, "{kernel}: pair ({a}, {b}): {} x {} rows", sets[a].len(), sets[b].len());
            compared += want.len();
        }
        assert_eq!(compared, 697 * 9, "{kernel}: every row of every pair compared");
        // The duplicated row of set 8 matched against itself: index 5 (the lower), best == second.
        let self_pair = pairs.iter().position(|&p| p == (8, 8)).unwrap();
        assert_eq!(gpu[self_pair][40].index, 5, "{kernel}");
        assert_eq!(gpu[self_pair][40].best, gpu[self_pair][40].second, "{kernel}");
    });
}

#[test]
fn ratio_and_mutual_check_keep_true_matches() {
    let mut rng = SplitMix64(4);
    let query = random_features(&mut rng, 150);
    let map = related(&mut rng, &query, 90, 77);
    let options = MatchOptions::default();
    let want = select_matches(&nearest_two_cpu(&map, &query), &nearest_two_cpu(&query, &map), &options);
    // The 90 shared rows (map i <-> query i) survive; nothing else does.
    assert_eq!(want.len(), 90, "{want:?}");
    assert!(want.iter().all(|&(a, b)| a == b && a < 90));
    for_each_kernel(|matcher, kernel| {
        let got = matcher.match_pairs(&[&map, &query], &[(0, 1)], &options).unwrap();
        assert_eq!(got[0], want, "{kernel}");
        // Without the mutual check, a ratio of 1 keeps one match per map row.
        let loose = MatchOptions { ratio: 1.0, mutual: false };
        assert_eq!(matcher.match_pairs(&[&map, &query], &[(0, 1)], &loose).unwrap()[0].len(), map.len(), "{kernel}");
    });
}

#[test]
fn bad_pair_indices_are_an_error() {
    let mut rng = SplitMix64(5);
    let a = random_features(&mut rng, 3);
    let matcher = Matcher::new(common::gpu());
    assert!(matcher.nearest_two(&[&a], &[(0, 1)]).is_err());
}

/// A kept-set call that names a slot holding no set, or a pair beyond its
/// sets, or a store of another device's matcher is an error, not a panic.
#[test]
fn bad_kept_set_calls_are_errors() {
    let mut rng = SplitMix64(12);
    let a = random_features(&mut rng, 40);
    let matcher = Matcher::new(common::gpu());
    let mut store = matcher.kept_sets::<u32, Features>(2, 40).unwrap().expect("two slots fit");
    let options = MatchOptions::default();
    let run = |store: &mut _, sets: &[CallSet], pairs: &[(usize, usize)]| pollster::block_on(matcher.match_kept_async(store, sets, pairs, &options));
    let empty_slot = run(&mut store, &[CallSet::Fresh(&a), CallSet::Kept(1)], &[(1, 0)]).unwrap_err().to_string();
    assert!(empty_slot.contains("kept slot 1, which holds no set"), "{empty_slot}");
    assert!(run(&mut store, &[CallSet::Fresh(&a), CallSet::Kept(7)], &[(1, 0)]).is_err());
    assert!(matches!(store.admit(&matcher, &[3], |_| Ok(Some(a.clone()))).unwrap()[..], [Placed::Kept(0)]));
    assert!(run(&mut store, &[CallSet::Fresh(&a), CallSet::Kept(0)], &[(1, 2)]).is_err());
    assert_eq!(run(&mut store, &[CallSet::Fresh(&a), CallSet::Kept(0)], &[(1, 0)]).unwrap()[0].len(), a.len(), "a set against itself matches every row");
    let other = Matcher::new(common::gpu());
    let foreign = store.admit(&other, &[4], |_| Ok(Some(a.clone()))).err().expect("another device's matcher").to_string();
    assert!(foreign.contains("another device"), "{foreign}");
}

/// `match_pairs` checks that a match is mutual against each row of b's
/// best row of a, which every task of the forward pass forms for its own
/// rows of a (the reverse keys: subgroup shuffles in one kernel,
/// workgroup memory in the other); its matches must equal those of both
/// full directions on the CPU, over related and unrelated pairs, empty
/// and one-row sets, and a crowd (many rows of a picking one row of b at
/// once), in one call.
#[test]
fn match_pairs_equal_both_full_directions() {
    let mut rng = SplitMix64(6);
    let query = random_features(&mut rng, 300);
    let mut sets = vec![query.clone()];
    for (shared, extra) in [(120, 80), (40, 300), (0, 200), (1, 0), (0, 0), (299, 1)] {
        sets.push(related(&mut rng, &query, shared, extra));
    }
    // 70 noisy copies of query row 7, then 30 of row 8.
    let crowd: Vec<Features> = (0..100).map(|i| related(&mut rng, &Features { descriptors: query.descriptor(7 + i / 70).to_vec(), keypoints: vec![[0.0, 0.0]], ..query.clone() }, 1, 0)).collect();
    sets.push(Features {
        descriptors: crowd.iter().flat_map(|c| c.descriptors.iter().copied()).collect(),
        keypoints: crowd.iter().flat_map(|c| c.keypoints.iter().copied()).collect(),
        ..query.clone()
    });
    // Exact copies of query row 9 at rows 5, 50 and 100, in different
    // tasks of every kernel: query row 9's best is a three-way tie, which
    // goes to row 5 (the CPU's order, and the reverse keys' across tasks).
    let mut copies = random_features(&mut rng, 130);
    for row in [5, 50, 100] {
        copies.descriptors[row * DESCRIPTOR_LEN..(row + 1) * DESCRIPTOR_LEN].copy_from_slice(query.descriptor(9));
    }
    sets.push(copies);
    let refs: Vec<&Features> = sets.iter().collect();
    let pairs: Vec<(usize, usize)> = (1..sets.len()).flat_map(|m| [(m, 0), (0, m)]).collect();
    let tie = pairs.len() - 2; // (copies, query)
    let cpu = select_matches(&nearest_two_cpu(&sets[pairs[tie].0], &sets[0]), &nearest_two_cpu(&sets[0], &sets[pairs[tie].0]), &MatchOptions::default());
    assert!(cpu.contains(&(5, 9)) && !cpu.iter().any(|&(a, _)| a == 50 || a == 100), "the tie goes to row 5: {cpu:?}");
    for options in [MatchOptions::default(), MatchOptions { ratio: 0.95, mutual: true }, MatchOptions { ratio: 0.8, mutual: false }] {
        let want: Vec<_> = pairs.iter().map(|&(a, b)| select_matches(&nearest_two_cpu(&sets[a], &sets[b]), &nearest_two_cpu(&sets[b], &sets[a]), &options)).collect();
        let kept: usize = want.iter().map(Vec::len).sum();
        assert!(kept > 300, "{options:?}: only {kept} matches: the test checks little");
        for_each_kernel(|matcher, kernel| {
            let got = matcher.match_pairs(&refs, &pairs, &options).unwrap();
            for ((&(a, b), g), w) in pairs.iter().zip(&got).zip(&want) {
                assert_eq!(g, w, "{kernel}, {options:?}: pair ({a}, {b})");
            }
        });
    }
}

/// Many pairs in one call (300, of 30 to 69 rows and 40), each pair's
/// tasks and reverse keys at their own offsets: the same matches as the
/// CPU.
#[test]
fn many_pairs_in_one_call_equal_the_cpu() {
    let mut rng = SplitMix64(7);
    let query = random_features(&mut rng, 40);
    let mut sets = vec![query.clone()];
    for i in 0..150 {
        sets.push(related(&mut rng, &query, i % 40, 30));
    }
    let refs: Vec<&Features> = sets.iter().collect();
    let pairs: Vec<(usize, usize)> = (1..sets.len()).flat_map(|m| [(m, 0), (0, m)]).collect();
    assert_eq!(pairs.len(), 300);
    let options = MatchOptions::default();
    let want: Vec<_> = pairs.iter().map(|&(a, b)| select_matches(&nearest_two_cpu(&sets[a], &sets[b]), &nearest_two_cpu(&sets[b], &sets[a]), &options)).collect();
    let kept: usize = want.iter().map(Vec::len).sum();
    assert!(kept > 3000, "only {kept} matches: the test checks little");
    for_each_kernel(|matcher, kernel| {
        let got = matcher.match_pairs(&refs, &pairs, &options).unwrap();
        for ((&(a, b), g), w) in pairs.iter().zip(&got).zip(&want) {
            assert_eq!(g, w, "{kernel}: pair ({a}, {b})");
        }
    });
}

/// Sets kept on the device between calls match as sets uploaded with
/// each call do, over calls that keep, evict (least recently used), load
/// past the slots, skip a missing key, hold an empty set and one larger
/// than a slot, and grow the room after the slots with kept sets in it.
#[test]
fn kept_sets_match_as_uploaded_sets_do() {
    let mut rng = SplitMix64(11);
    let queries = [random_features(&mut rng, 300), random_features(&mut rng, 90)];
    // Map image 6 (600 rows) is larger than a slot (300 rows: slots and
    // the fresh rows start inside the subgroup kernel's texture rows of 256).
    let map: Vec<Features> = [(120, 80), (40, 216), (0, 0), (1, 256), (31, 0), (299, 1), (200, 400)]
        .iter()
        .map(|&(shared, extra)| related(&mut rng, &queries[0], shared, extra))
        .collect();
    // (map keys, queries) per call; key 9 is no map image.
    let calls: [(&[usize], &[usize]); 4] = [(&[0, 1, 2], &[0]), (&[1, 3, 4, 5], &[0]), (&[6, 0, 9, 3], &[0, 1]), (&[0, 1, 2, 5], &[0, 1])];
    // Per call: kept, loaded, missing.
    let placements = [(3, 0, 0), (3, 1, 0), (2, 1, 1), (3, 1, 0)];
    for options in [MatchOptions::default(), MatchOptions { ratio: 0.8, mutual: false }] {
        for_each_kernel(|matcher, kernel| {
            let mut store = matcher.kept_sets::<usize, Features>(3, 300).unwrap().expect("three slots fit");
            assert_eq!((store.slots(), store.slot_rows()), (3, 300));
            let mut rows_after_first = 0;
            for (call, (&(keys, qs), &placement)) in calls.iter().zip(&placements).enumerate() {
                let placed = store.admit(matcher, keys, |&k| Ok(map.get(k).cloned())).unwrap();
                let count = |f: fn(&Placed<Features>) -> bool| placed.iter().filter(|p| f(p)).count();
                let got_placement = (count(|p| matches!(p, Placed::Kept(_))), count(|p| matches!(p, Placed::Loaded(_))), count(|p| matches!(p, Placed::Missing)));
                assert_eq!(got_placement, placement, "{kernel}, call {call}: kept, loaded, missing");
                // Sets: the queries, then the placed map images; pairs both ways.
                let mut sets: Vec<CallSet> = qs.iter().map(|&q| CallSet::Fresh(&queries[q])).collect();
                let mut plain: Vec<&Features> = qs.iter().map(|&q| &queries[q]).collect();
                let mut pairs = Vec::new();
                for (p, &key) in placed.iter().zip(keys) {
                    let set = match p {
                        Placed::Kept(slot) => CallSet::Kept(*slot),
                        Placed::Loaded(f) => CallSet::Fresh(f),
                        Placed::Missing => continue,
                    };
                    for q in 0..qs.len() {
                        pairs.extend([(sets.len(), q), (q, sets.len())]);
                    }
                    sets.push(set);
                    plain.push(&map[key]);
                }
                let got = pollster::block_on(matcher.match_kept_async(&mut store, &sets, &pairs, &options)).unwrap();
                let want = matcher.match_pairs(&plain, &pairs, &options).unwrap();
                let kept: usize = want.iter().map(Vec::len).sum();
                assert!(kept > 100, "{kernel}, call {call}: only {kept} matches: the test checks little");
                assert_eq!(got, want, "{kernel}, {options:?}, call {call}");
                if call == 0 {
                    rows_after_first = store.rows();
                }
            }
            // Call 0 filled the slots; call 1 needs more room after them.
            assert!(store.rows() > rows_after_first, "{kernel}, {options:?}: the room after the slots never grew with sets kept");
        });
    }
}
