//! The coordinate-set caches (coarser sets, kernel maps, backward rule books) reached from
//! inside rayon tasks, many at once: the calls finish (a watchdog fails the test instead of
//! hanging) and every caller gets the one shared set / map, although the caches now build
//! outside their locks and two tasks may build the same map. (The earlier lock-held builds
//! could deadlock by construction — a worker waiting inside a parallel build can run a
//! sibling task that takes the same lock — but did not in this test's schedule either.)

use radarloc_sparse::CoordinateSet;
use rayon::prelude::*;
use std::sync::{mpsc, Arc};
use std::time::Duration;

const ROUNDS: usize = 40;

fn coords() -> Vec<[i32; 4]> {
    // 2 samples of a 40 × 40 slab, 3 voxels thick: 1 600 (batch, x, y) columns per sample,
    // enough for the map builder to split its work into parallel chunks
    let mut v = Vec::new();
    for b in 0..2 {
        for x in 0..40 {
            for y in 0..40 {
                for z in 0..3 {
                    if (x * 7 + y * 3 + z + b) % 4 != 0 {
                        v.push([b, x, y, z]);
                    }
                }
            }
        }
    }
    v
}

#[test]
fn caches_reached_from_rayon_tasks_neither_deadlock_nor_duplicate() {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .expect("pool");
        // fresh sets, so every round builds its maps again while other tasks ask for them
        let result = pool.install(|| {
            let mut last = None;
            for _ in 0..ROUNDS {
                let set = CoordinateSet::new(coords(), 2).expect("set");
                let got: Vec<_> = (0..48)
                    .into_par_iter()
                    .map(|t| {
                        let down = set.downsample(2).expect("downsample");
                        let strided = set.kernel_map(&down, 2, 2).expect("strided map");
                        let subm = set.kernel_map(&set, 3, 1).expect("subm map");
                        // the strided map's backward rule book is built in parallel
                        let back = strided.backward_rules().pairs();
                        if t % 2 == 0 {
                            let _ = subm.backward_rules();
                        }
                        (down, strided, subm, back)
                    })
                    .collect();
                last = Some((set, got));
            }
            last.expect("rounds > 0")
        });
        let _ = tx.send(result);
    });
    let (set, got) = rx
        .recv_timeout(Duration::from_secs(120))
        .expect("deadlock: cache calls from rayon tasks did not finish in 120 s");
    let (d0, s0, m0, _) = &got[0];
    for (d, s, m, back) in &got {
        assert!(
            Arc::ptr_eq(d, d0),
            "every task gets the one cached coarser set"
        );
        assert!(
            Arc::ptr_eq(s, s0),
            "every task gets the one cached strided map"
        );
        assert!(
            Arc::ptr_eq(m, m0),
            "every task gets the one cached submanifold map"
        );
        assert_eq!(
            *back,
            set.len(),
            "a 2×2×2 stride-2 map pairs every input voxel once"
        );
    }
    assert_eq!(set.cached_kernel_maps(), 2);
    assert_eq!(s0.pairs(), set.len());
    assert!(m0.pairs() > set.len());
}
