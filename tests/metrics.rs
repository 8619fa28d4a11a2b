//! Metrics of spec §11.4 against hand-computed values.

use std::path::Path;

use ccvnorm::io::DispMap;
use ccvnorm::metrics::{
    depth_metrics, disparity_metrics, evaluate_frame, mean_over_frames, pred_disp_to_depth,
    DisparityMetrics, FrameMetrics, MetricsError,
};

fn map(data: &[f32]) -> DispMap {
    DispMap::new(data.len() as u32, 1, data.to_vec(), Path::new("m")).unwrap()
}

fn close(a: f64, b: f64) {
    assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{a} vs {b}");
}

/// target, prediction, |e| and what each pixel tests:
///  40 →  42   : e = 2 = 5% of 40 exactly: an err_1px and err_2px error (≥ is non-strict)
///  40 →  41.5 : e = 1.5 < 5% (2): correct for every N
///  40 →  44   : e = 4: error for N = 1, 2, 3 and a D1 outlier (4 > 3, 10% > 5%)
///  10 →  13   : e = 3 exactly: err_3px error (≥ 3) but NOT D1 (needs > 3)
///  80 →  76   : e = 4 = 5% of 80 exactly: err_3px error (≥ 5%) but NOT D1 (needs > 5%)
/// 200 → 209   : e = 9 ≥ 3 but < 5% (10): correct everywhere (the 5% rule)
///   0 → 999   : invalid target, ignored
fn disparity_case() -> (DispMap, DispMap) {
    (
        map(&[42.0, 41.5, 44.0, 13.0, 76.0, 209.0, 999.0]),
        map(&[40.0, 40.0, 40.0, 10.0, 80.0, 200.0, 0.0]),
    )
}

#[test]
fn disparity_metrics_match_hand_computation() {
    let (pred, target) = disparity_case();
    let m = disparity_metrics(&pred, &target).unwrap();
    assert_eq!(m.valid_px, 6);
    close(m.err_1px, 4.0 / 6.0);
    close(m.err_2px, 4.0 / 6.0);
    close(m.err_3px, 3.0 / 6.0);
    close(m.d1, 1.0 / 6.0);
    // plain bad-N (|e| > N, no 5% rule): |e| = 2, 1.5, 4, 3, 4, 9
    close(m.bad_1px, 6.0 / 6.0);
    close(m.bad_2px, 4.0 / 6.0);
    close(m.bad_3px, 3.0 / 6.0);
    close(m.mae_px, (2.0 + 1.5 + 4.0 + 3.0 + 4.0 + 9.0) / 6.0);
    close(
        m.rmse_px,
        ((4.0 + 2.25 + 16.0 + 9.0 + 16.0 + 81.0) / 6.0f64).sqrt(),
    );
}

#[test]
fn strict_and_non_strict_boundaries() {
    // |e| exactly N with a small target: counted by err_Npx (≥), for N = 1, 2, 3.
    for n in [1.0f32, 2.0, 3.0] {
        let m = disparity_metrics(&map(&[10.0 + n]), &map(&[10.0])).unwrap();
        let errs = [m.err_1px, m.err_2px, m.err_3px];
        for (k, e) in errs.iter().enumerate() {
            let expected = if (k as f32 + 1.0) <= n { 1.0 } else { 0.0 };
            assert_eq!(*e, expected, "e = {n}, N = {}", k + 1);
        }
    }
    // plain bad-N is strict: |e| exactly N is not an outlier, and there is no 5% rule
    let m = disparity_metrics(&map(&[13.0]), &map(&[10.0])).unwrap();
    assert_eq!((m.bad_2px, m.bad_3px), (1.0, 0.0));
    let m = disparity_metrics(&map(&[209.0]), &map(&[200.0])).unwrap();
    assert_eq!((m.err_3px, m.bad_3px), (0.0, 1.0));
    // Just under N is correct.
    let m = disparity_metrics(&map(&[12.999]), &map(&[10.0])).unwrap();
    assert_eq!((m.err_2px, m.err_3px, m.d1), (1.0, 0.0, 0.0));
    // Just over 3 px and over 5%: D1.
    let m = disparity_metrics(&map(&[13.001]), &map(&[10.0])).unwrap();
    assert_eq!((m.err_3px, m.d1), (1.0, 1.0));
    // Prediction below the target counts the same as above.
    let m = disparity_metrics(&map(&[36.0]), &map(&[40.0])).unwrap();
    assert_eq!((m.err_3px, m.d1), (1.0, 1.0));
}

#[test]
fn perfect_prediction_scores_zero() {
    let t = map(&[5.0, 0.0, 100.0]);
    let m = disparity_metrics(&t, &t).unwrap();
    assert_eq!(
        m,
        DisparityMetrics {
            valid_px: 2,
            err_1px: 0.0,
            err_2px: 0.0,
            err_3px: 0.0,
            d1: 0.0,
            rmse_px: 0.0,
            mae_px: 0.0,
            bad_1px: 0.0,
            bad_2px: 0.0,
            bad_3px: 0.0,
        }
    );
}

#[test]
fn depth_metrics_match_hand_computation() {
    // fb = 100: disparities 10, 4, 0.5, 0 → depths 10, 25, 200 → clipped 100, 1e10 → clipped 100.
    let fb = 100.0;
    assert_eq!(pred_disp_to_depth(10.0, fb), 10.0);
    assert_eq!(pred_disp_to_depth(4.0, fb), 25.0);
    assert_eq!(pred_disp_to_depth(0.5, fb), 100.0);
    assert_eq!(pred_disp_to_depth(0.0, fb), 100.0);
    let pred = map(&[10.0, 4.0, 0.5, 0.0, 3.0]);
    let target = map(&[10.0, 20.0, 50.0, 25.0, 0.0]);
    let m = depth_metrics(&pred, &target, fb).unwrap();
    assert_eq!(m.valid_px, 4);
    // e (m) = 0, 5, 50, 75
    close(m.rmse_mm, 1000.0 * (8150.0f64 / 4.0).sqrt());
    close(m.mae_mm, 1000.0 * 130.0 / 4.0);
    // 1000·(1/pred − 1/target) = 0, −10, −10, −30 (1/km)
    close(m.irmse_1km, (1100.0f64 / 4.0).sqrt());
    close(m.imae_1km, 50.0 / 4.0);
    close(m.mre, (0.0 + 0.25 + 1.0 + 3.0) / 4.0);
}

#[test]
fn mean_is_over_per_image_values_not_pooled_pixels() {
    // Frame A: 1 valid pixel, wrong. Frame B: 3 valid pixels, all right. Mean 0.5 (pooled would be 0.25).
    let a = evaluate_frame("a", &map(&[20.0]), Some(&map(&[10.0])), None, None).unwrap();
    let b = evaluate_frame(
        "b",
        &map(&[1.0, 2.0, 3.0]),
        Some(&map(&[1.0, 2.0, 3.0])),
        None,
        None,
    )
    .unwrap();
    let mean = mean_over_frames(&[a.clone(), b]);
    assert_eq!(mean.frame, "mean");
    assert_eq!(mean.frames, 2);
    assert_eq!(mean.err_3px, Some(0.5));
    assert_eq!(mean.d1, Some(0.5));
    assert_eq!(mean.mae_px, Some(5.0));
    assert_eq!(mean.disp_valid_px, Some(4));
    assert_eq!(mean.rmse_mm, None);
    assert_eq!(a.disparity().unwrap().valid_px, 1);
    assert!(a.depth().is_none());
    let empty = mean_over_frames(&[]);
    assert_eq!((empty.frames, empty.err_1px), (0, None));
}

#[test]
fn frame_metrics_serialise_to_json_and_csv() {
    let (pred, target) = disparity_case();
    let depth_t = map(&[10.0, 20.0, 0.0, 5.0, 1.0, 2.0, 0.0]);
    let f = evaluate_frame(
        "000000_10",
        &pred,
        Some(&target),
        Some(&depth_t),
        Some(389.6),
    )
    .unwrap();
    assert_eq!(f.depth_valid_px, Some(5));
    assert!(f.depth().is_some() && f.disparity().is_some());
    let json = serde_json::to_value(&f).unwrap();
    assert_eq!(json["frame"], "000000_10");
    assert_eq!(json["disp_valid_px"], 6);
    assert!(json["rmse_mm"].is_f64());
    let mut w = csv::Writer::from_writer(Vec::new());
    w.serialize(&f).unwrap();
    w.serialize(FrameMetrics::new("no depth", f.disparity(), None))
        .unwrap();
    w.serialize(mean_over_frames(&[f])).unwrap();
    let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 4);
    assert!(lines[0].starts_with(
        "frame,frames,disp_valid_px,err_1px,err_2px,err_3px,d1,rmse_px,mae_px,bad_1px,bad_2px,bad_3px,\
         depth_valid_px"
    ));
    assert!(lines[2].ends_with(",,,,,,"), "{}", lines[2]);
}

#[test]
fn bad_arguments_are_errors_not_panics() {
    let t = map(&[1.0, 2.0]);
    assert!(matches!(
        disparity_metrics(&map(&[1.0]), &t),
        Err(MetricsError::SizeMismatch {
            pred_width: 1,
            target_width: 2,
            ..
        })
    ));
    assert_eq!(
        disparity_metrics(&map(&[1.0, 1.0]), &map(&[0.0, 0.0])),
        Err(MetricsError::NoValidPixels)
    );
    assert!(matches!(
        disparity_metrics(&map(&[1.0, f32::NAN]), &t),
        Err(MetricsError::NonFinitePrediction { x: 1, y: 0, .. })
    ));
    // NaN where the target is invalid is ignored (predictions are not masked, but such pixels do not count).
    assert!(disparity_metrics(&map(&[1.0, f32::NAN]), &map(&[1.0, 0.0])).is_ok());
    assert_eq!(
        depth_metrics(&t, &t, 0.0),
        Err(MetricsError::BadFocalBaseline(0.0))
    );
    assert!(matches!(
        depth_metrics(&t, &t, f64::NAN),
        Err(MetricsError::BadFocalBaseline(_))
    ));
    assert_eq!(
        evaluate_frame("x", &t, None, Some(&t), None),
        Err(MetricsError::MissingFocalBaseline)
    );
    let broken = DispMap {
        width: 2,
        height: 2,
        data: vec![1.0],
    };
    assert!(matches!(
        disparity_metrics(&broken, &t),
        Err(MetricsError::BadLength { .. })
    ));
}
