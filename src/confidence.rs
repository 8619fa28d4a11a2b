//! The confidence map and what shows that it means something.
//!
//! The engine computes the confidence in the soft-argmin's own pass (`shaders/soft_argmin.wgsl`,
//! `shaders/deconv_soft_argmin.wgsl`): the probability mass of its softmax over the disparity levels
//! within ±[`crate::kernels::soft_argmin::CONF_RADIUS`] levels of the distribution's mode. This module
//! holds the host side: the 16-bit PNG encoding (`confidence.png`, value/65535), the `--min-confidence`
//! mask, and the sparsification curve (the error of the most confident 10 %, 20 % … 100 % of the scored
//! pixels, beside the oracle curve that ranks the pixels by their true error).

use std::path::Path;

use crate::io::{is_valid, DispMap, IoError, IoResult};

/// `confidence.png` stores round(confidence · 65535).
pub const CONFIDENCE_PNG_SCALE: f64 = 65535.0;

/// The fractions the sparsification curve is evaluated at: 0.1, 0.2, … 1.0.
pub const FRACTIONS: [f64; 10] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];

/// Encodes a confidence in [0, 1] as the u16 of `confidence.png` (rounded to nearest, clamped; NaN -> 0).
#[inline]
pub fn encode_u16(c: f32) -> u16 {
    if c.is_nan() {
        return 0;
    }
    (c as f64 * CONFIDENCE_PNG_SCALE)
        .round()
        .clamp(0.0, u16::MAX as f64) as u16
}

/// Encodes a `width x height` confidence map as a 16-bit grayscale PNG (value/65535). `path` names the
/// file in errors.
pub fn encode_png(width: u32, height: u32, conf: &[f32], path: &Path) -> IoResult<Vec<u8>> {
    if width == 0 || height == 0 || conf.len() != width as usize * height as usize {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            reason: format!(
                "confidence map of {} values for a {width}x{height} frame",
                conf.len()
            ),
        });
    }
    let raw: Vec<u16> = conf.iter().map(|&c| encode_u16(c)).collect();
    let buf = ::image::ImageBuffer::<::image::Luma<u16>, Vec<u16>>::from_raw(width, height, raw)
        .expect("length checked above");
    let mut out = Vec::new();
    buf.write_with_encoder(::image::codecs::png::PngEncoder::new(&mut out))
        .map_err(|e| IoError::Invalid {
            path: path.to_path_buf(),
            reason: format!("PNG encoding failed: {e}"),
        })?;
    Ok(out)
}

/// Reads `confidence.png` back: (width, height, confidence in [0, 1]).
pub fn read_png(path: impl AsRef<Path>) -> IoResult<(u32, u32, Vec<f32>)> {
    let (w, h, raw) = crate::io::read_kitti_png_u16(path)?;
    Ok((
        w,
        h,
        raw.iter()
            .map(|&v| (v as f64 / CONFIDENCE_PNG_SCALE) as f32)
            .collect(),
    ))
}

/// `--min-confidence`: sets the disparity of every pixel whose confidence is below `min` to 0 (invalid;
/// `disparity.png`, `depth.png` and `points.ply` then skip it). Returns the number of pixels masked.
pub fn mask_below(disp: &mut DispMap, conf: &[f32], min: f32) -> usize {
    assert_eq!(
        disp.data.len(),
        conf.len(),
        "disparity and confidence sizes"
    );
    let mut n = 0;
    for (d, &c) in disp.data.iter_mut().zip(conf) {
        // NaN confidence counts as below any threshold
        if c.partial_cmp(&min).is_none_or(|o| o.is_lt()) && is_valid(*d) {
            *d = 0.0;
            n += 1;
        }
    }
    n
}

/// Checks a `--min-confidence` value.
pub fn check_min(min: f32) -> Result<f32, String> {
    if (0.0..=1.0).contains(&min) {
        Ok(min)
    } else {
        Err(format!(
            "--min-confidence {min}: must be in [0, 1] (the confidence is a probability mass)"
        ))
    }
}

/// The sparsification curve of one frame (or the mean over frames).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Sparsification {
    /// Pixels scored (valid ground truth and a valid prediction).
    pub pixels: usize,
    /// [`FRACTIONS`].
    pub fractions: Vec<f64>,
    /// Mean absolute error (px) of the most confident fraction of the scored pixels.
    pub curve: Vec<f64>,
    /// The same with the pixels ranked by their true error (the best any confidence could do).
    pub oracle: Vec<f64>,
    /// Area under `curve` over (0, 1]: the mean of its ten values (a right Riemann sum with step 0.1).
    pub auc: f64,
    /// The same for the oracle.
    pub oracle_auc: f64,
}

impl Sparsification {
    /// `auc − oracle_auc` (AUSE, Ilg et al. 2018): 0 for a confidence that ranks the pixels as their
    /// errors do.
    pub fn ause(&self) -> f64 {
        self.auc - self.oracle_auc
    }

    /// The curve at fraction 0.5 over the curve at 1.0 (the mean error): the error of the most confident
    /// half relative to the error of all scored pixels.
    pub fn half_ratio(&self) -> f64 {
        self.curve[4] / self.curve[9]
    }

    /// Mean of per-frame curves; `None` for no frames.
    pub fn mean(frames: &[Sparsification]) -> Option<Sparsification> {
        let n = frames.len();
        if n == 0 {
            return None;
        }
        let avg = |f: &dyn Fn(&Sparsification) -> &Vec<f64>| -> Vec<f64> {
            (0..FRACTIONS.len())
                .map(|i| frames.iter().map(|s| f(s)[i]).sum::<f64>() / n as f64)
                .collect()
        };
        let curve = avg(&|s| &s.curve);
        let oracle = avg(&|s| &s.oracle);
        Some(Sparsification {
            pixels: frames.iter().map(|s| s.pixels).sum(),
            fractions: FRACTIONS.to_vec(),
            auc: curve.iter().sum::<f64>() / curve.len() as f64,
            oracle_auc: oracle.iter().sum::<f64>() / oracle.len() as f64,
            curve,
            oracle,
        })
    }
}

/// Mean of the first `ceil(f · n)` values of `errs` taken in `order`, for each fraction `f`.
fn curve(errs: &[f64], order: &[usize]) -> Vec<f64> {
    let n = order.len();
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0f64);
    for &i in order {
        prefix.push(prefix.last().unwrap() + errs[i]);
    }
    FRACTIONS
        .iter()
        .map(|f| {
            let k = ((f * n as f64).ceil() as usize).clamp(1, n);
            prefix[k] / k as f64
        })
        .collect()
}

/// The sparsification of a predicted disparity with its confidence against a ground truth: every pixel
/// where `gt` is valid and `pred` is finite is scored with |pred − gt| (px); the pixels are ranked by
/// confidence, highest first (ties by index). `None` when no pixel is scored.
pub fn sparsification(pred: &[f32], conf: &[f32], gt: &[f32]) -> Option<Sparsification> {
    assert!(
        pred.len() == conf.len() && pred.len() == gt.len(),
        "prediction, confidence and ground truth sizes"
    );
    let idx: Vec<usize> = (0..gt.len())
        .filter(|&i| is_valid(gt[i]) && pred[i].is_finite())
        .collect();
    if idx.is_empty() {
        return None;
    }
    let errs: Vec<f64> = idx
        .iter()
        .map(|&i| (pred[i] as f64 - gt[i] as f64).abs())
        .collect();
    let c: Vec<f32> = idx
        .iter()
        .map(|&i| if conf[i].is_nan() { -1.0 } else { conf[i] })
        .collect();
    let mut by_conf: Vec<usize> = (0..idx.len()).collect();
    by_conf.sort_by(|&a, &b| c[b].total_cmp(&c[a]).then(a.cmp(&b)));
    let mut by_err: Vec<usize> = (0..idx.len()).collect();
    by_err.sort_by(|&a, &b| errs[a].total_cmp(&errs[b]).then(a.cmp(&b)));
    let curve_c = curve(&errs, &by_conf);
    let oracle = curve(&errs, &by_err);
    Some(Sparsification {
        pixels: idx.len(),
        fractions: FRACTIONS.to_vec(),
        auc: curve_c.iter().sum::<f64>() / curve_c.len() as f64,
        oracle_auc: oracle.iter().sum::<f64>() / oracle.len() as f64,
        curve: curve_c,
        oracle,
    })
}

/// The curve as one line per fraction: `10%  1.234 px  (oracle 0.123 px)`.
pub fn describe(s: &Sparsification) -> String {
    let mut out = String::new();
    for ((f, c), o) in s.fractions.iter().zip(&s.curve).zip(&s.oracle) {
        out += &format!("  {:>4.0}%  {c:>8.3} px   oracle {o:>8.3} px\n", 100.0 * f);
    }
    out += &format!(
        "  area {:.3} px (oracle {:.3} px, AUSE {:.3} px); most confident half / all: {:.3}; {} px scored",
        s.auc,
        s.oracle_auc,
        s.ause(),
        s.half_ratio(),
        s.pixels
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_by_hand() {
        // four scored pixels (the last is invalid GT), errors 4, 1, 3, 2
        let gt = [10.0, 10.0, 10.0, 10.0, 0.0];
        let pred = [14.0, 11.0, 7.0, 12.0, 50.0];
        let conf = [0.1, 0.9, 0.2, 0.8, 1.0];
        let s = sparsification(&pred, &conf, &gt).unwrap();
        assert_eq!(s.pixels, 4);
        // 10%..: ceil(0.1*4)=1 -> [1]; 0.3 -> 2 -> [1,2]; 0.6 -> 3 -> [1,2,3]; 0.8 -> 4
        let want = [1.0, 1.0, 1.5, 1.5, 1.5, 2.0, 2.0, 2.5, 2.5, 2.5];
        for (g, w) in s.curve.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{:?}", s.curve);
        }
        // the confidence ranks exactly as the errors: curve == oracle, AUSE 0
        assert_eq!(s.curve, s.oracle);
        assert!(s.ause().abs() < 1e-12);
        assert!((s.half_ratio() - 0.6).abs() < 1e-12);

        // the reverse ranking is worse than the oracle wherever a fraction leaves a pixel out (70 % is
        // ceil(2.8) = 3 of 4 pixels; from 80 % on all 4 are in)
        let rev = [0.9, 0.1, 0.8, 0.2, 0.0];
        let r = sparsification(&pred, &rev, &gt).unwrap();
        assert!(r.curve[..7].iter().zip(&r.oracle).all(|(c, o)| c > o));
        assert_eq!(r.curve[7..], r.oracle[7..]);
        assert!(r.ause() > 0.5);
    }

    #[test]
    fn nothing_scored_and_nan_confidence() {
        assert!(sparsification(&[1.0], &[0.5], &[0.0]).is_none());
        // NaN confidence ranks last
        let s = sparsification(&[11.0, 10.0], &[f32::NAN, 0.1], &[10.0, 10.0]).unwrap();
        assert_eq!(s.curve[0], 0.0);
    }

    #[test]
    fn mean_and_mask_and_encoding() {
        let a = sparsification(&[11.0, 12.0], &[0.9, 0.1], &[10.0, 10.0]).unwrap();
        let b = sparsification(&[13.0, 10.0], &[0.9, 0.1], &[10.0, 10.0]).unwrap();
        let m = Sparsification::mean(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(m.pixels, 4);
        assert!((m.curve[0] - 2.0).abs() < 1e-12 && (m.curve[9] - 1.5).abs() < 1e-12);
        assert!(Sparsification::mean(&[]).is_none());

        let mut d = DispMap {
            width: 3,
            height: 1,
            data: vec![5.0, 6.0, 0.0],
        };
        assert_eq!(mask_below(&mut d, &[0.2, 0.8, 0.1], 0.5), 1);
        assert_eq!(d.data, vec![0.0, 6.0, 0.0]);
        assert!(check_min(1.5).is_err() && check_min(-0.1).is_err() && check_min(0.3).is_ok());

        assert_eq!(encode_u16(0.0), 0);
        assert_eq!(encode_u16(1.0), 65535);
        assert_eq!(encode_u16(0.5), 32768);
        assert_eq!(encode_u16(2.0), 65535);
        assert_eq!(encode_u16(f32::NAN), 0);
        let dir = std::env::temp_dir().join(format!("ccvnorm-conf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.png");
        let conf = [0.0, 0.25, 1.0, 0.7];
        std::fs::write(&p, encode_png(2, 2, &conf, &p).unwrap()).unwrap();
        let (w, h, back) = read_png(&p).unwrap();
        assert_eq!((w, h), (2, 2));
        for (a, b) in back.iter().zip(conf) {
            assert!((a - b).abs() <= 0.5 / 65535.0 + 1e-7);
        }
        assert!(encode_png(2, 2, &conf[..3], &p).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
