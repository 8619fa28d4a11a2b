//! The held-out split, the LiDAR-only nearest fill, thinning and the simulated LiDAR sensor
//! (`ccvnorm::holdout`), against brute-force and hand-checked expectations.

use ccvnorm::holdout::{
    exclude_input_pixels, nearest_fill, simulate_sensor, thin, HoldOut, SensorParams,
};
use ccvnorm::io::DispMap;
fn map(w: u32, h: u32, f: impl Fn(u32, u32) -> f32) -> DispMap {
    let mut m = DispMap::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            m.set(x, y, f(x, y));
        }
    }
    m
}

#[test]
fn holdout_parses_and_partitions() {
    assert_eq!("none".parse::<HoldOut>().unwrap(), HoldOut::None);
    assert_eq!(
        "tiles:64".parse::<HoldOut>().unwrap(),
        HoldOut::Tiles { size: 64, phase: 0 }
    );
    assert_eq!(
        "bands:20:1".parse::<HoldOut>().unwrap(),
        HoldOut::Bands { rows: 20, phase: 1 }
    );
    for bad in [
        "",
        "tiles",
        "tiles:2",
        "tiles:64:2",
        "rings:8",
        "tiles:x",
        "tiles:8:0:1",
    ] {
        assert!(bad.parse::<HoldOut>().is_err(), "{bad}");
    }
    let t0 = HoldOut::Tiles { size: 8, phase: 0 };
    let t1 = HoldOut::Tiles { size: 8, phase: 1 };
    let (mut n0, mut n1) = (0, 0);
    for y in 0..64 {
        for x in 0..64 {
            assert_ne!(t0.is_held(x, y), t1.is_held(x, y));
            n0 += t0.is_held(x, y) as u32;
            n1 += t1.is_held(x, y) as u32;
        }
    }
    assert_eq!((n0, n1), (2048, 2048));
    assert!(t0.is_held(0, 0) && !t0.is_held(8, 0) && t0.is_held(8, 8));
    assert_eq!(t0.to_string(), "tiles:8:0");
}

#[test]
fn split_filter_and_restrict_are_consistent() {
    let (w, h) = (97u32, 41u32);
    let sparse = map(w, h, |x, y| {
        if (x * 7 + y * 3) % 11 == 0 {
            5.0 + (x % 7) as f32
        } else {
            0.0
        }
    });
    let ho = HoldOut::Tiles { size: 16, phase: 1 };
    let (keep, held) = ho.split_left(&sparse);
    for y in 0..h {
        for x in 0..w {
            let (k, hd, s) = (keep.get(x, y), held.get(x, y), sparse.get(x, y));
            assert_eq!(k + hd, s);
            assert!(k == 0.0 || hd == 0.0);
            if hd > 0.0 {
                assert!(ho.is_held(x as i64, y as i64));
            }
            if k > 0.0 {
                assert!(!ho.is_held(x as i64, y as i64));
            }
        }
    }
    let right = ho.filter_right(&sparse);
    for y in 0..h {
        for x in 0..w {
            let d = right.get(x, y);
            if d > 0.0 {
                let xl = (x as f64 + d as f64).round_ties_even() as i64;
                assert!(!ho.is_held(xl, y as i64));
            }
        }
    }
    let gt = map(w, h, |x, _| 1.0 + x as f32);
    let r = ho.restrict(&gt);
    for y in 0..h {
        for x in 0..w {
            let want = if ho.is_held(x as i64, y as i64) {
                gt.get(x, y)
            } else {
                0.0
            };
            assert_eq!(r.get(x, y), want);
        }
    }
    let mut g2 = gt.clone();
    let n = exclude_input_pixels(&mut g2, &sparse);
    assert_eq!(n, sparse.valid_count());
    assert_eq!(g2.valid_count(), gt.valid_count() - n);
}

#[test]
fn thinning_keeps_nested_fractions_and_pairs_views() {
    let (w, h) = (120u32, 50u32);
    let l = map(w, h, |x, y| {
        if (x + 3 * y) % 4 == 0 {
            10.0 + (x % 5) as f32
        } else {
            0.0
        }
    });
    let r = map(w, h, |x, y| {
        let xl = x + 10;
        if xl < w && (xl + 3 * y) % 4 == 0 {
            10.0
        } else {
            0.0
        }
    });
    let (l1, r1) = thin(&l, &r, 1.0);
    assert_eq!(
        (l1.valid_count(), r1.valid_count()),
        (l.valid_count(), r.valid_count())
    );
    let (l5, r5) = thin(&l, &r, 0.5);
    let (l2, _) = thin(&l, &r, 0.2);
    let f = l5.valid_count() as f64 / l.valid_count() as f64;
    assert!((0.4..0.6).contains(&f), "kept {f}");
    for i in 0..l.data.len() {
        if l2.data[i] > 0.0 {
            assert_eq!(l5.data[i], l.data[i], "0.2 is not a subset of 0.5 at {i}");
        }
    }
    // a right point survives exactly when the left point it came from does
    for y in 0..h {
        for x in 0..w - 10 {
            if r.get(x, y) > 0.0 {
                assert_eq!(r5.get(x, y) > 0.0, l5.get(x + 10, y) > 0.0, "({x}, {y})");
            }
        }
    }
}

#[test]
fn nearest_fill_matches_brute_force() {
    for (w, h, every) in [
        (75u32, 53u32, 37u32),
        (130, 19, 301),
        (40, 40, 1600),
        (33, 70, 5),
    ] {
        let pts = map(w, h, |x, y| {
            let i = y * w + x;
            if i.wrapping_mul(2_654_435_761) % every == 3 % every {
                1.0 + ((i * 31) % 97) as f32
            } else {
                0.0
            }
        });
        if pts.valid_count() == 0 {
            assert!(nearest_fill(&pts).is_none());
            continue;
        }
        let got = nearest_fill(&pts).unwrap();
        let list: Vec<(i64, i64, f32)> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .filter(|&(x, y)| pts.get(x, y) > 0.0)
            .map(|(x, y)| (x as i64, y as i64, pts.get(x, y)))
            .collect();
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let b = list
                    .iter()
                    .min_by_key(|&&(px, py, _)| ((px - x).pow(2) + (py - y).pow(2), py, px))
                    .unwrap();
                assert_eq!(
                    got.get(x as u32, y as u32),
                    b.2,
                    "pixel ({x}, {y}) of {w}x{h}"
                );
            }
        }
    }
    assert!(nearest_fill(&DispMap::zeros(8, 8)).is_none());
}

#[test]
fn simulated_sensor_is_sparse_noisy_deterministic_and_has_parallax() {
    // background d = 20 with a foreground box d = 80 in the middle
    let (w, h) = (300u32, 200u32);
    let fg = |x: u32, y: u32| (100..200).contains(&x) && (60..140).contains(&y);
    let gt = map(w, h, |x, y| if fg(x, y) { 80.0 } else { 20.0 });
    let p = SensorParams::default();
    let (l, r) = simulate_sensor(&gt, &p);
    assert_eq!(simulate_sensor(&gt, &p), (l.clone(), r.clone()));
    let dens = l.density();
    assert!((0.03..0.08).contains(&dens), "density {dens}");
    let (mut close, mut parallax, mut n) = (0, 0, 0);
    for y in 0..h {
        for x in 0..w {
            let d = l.get(x, y);
            if d <= 0.0 {
                continue;
            }
            n += 1;
            let g = gt.get(x, y);
            if (d - g).abs() < 1.0 {
                close += 1;
            } else if fg(x, y) && (d - 20.0).abs() < 1.0 {
                parallax += 1; // background seen past the box's edge, on a box pixel
            }
        }
    }
    assert!(
        close as f64 > 0.95 * n as f64 - parallax as f64,
        "{close} of {n} close"
    );
    assert!(parallax > 0, "no parallax points");
    assert!(parallax < n / 10, "{parallax} parallax points of {n}");
    // noise: not every return is exact
    let exact = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .filter(|&(x, y)| l.get(x, y) > 0.0 && l.get(x, y) == gt.get(x, y))
        .count();
    assert!(exact < n / 2, "{exact} of {n} exact");
    assert!(r.valid_count() > n / 2);
}
