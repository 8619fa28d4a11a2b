//! Running the model at another resolution than the frame's (`--scale` of `ccvnorm infer` and `eval`).
//!
//! The network sees at most 192 px of disparity (spec §5: the cost volume's 96 half-resolution
//! levels), so a pair whose disparities go beyond it (a half- or full-size Middlebury scene, a wide
//! baseline, a close object) has to be shrunk first; a smaller frame is also faster. A pair whose
//! disparities use little of that range (a quarter-size Middlebury scene: 7–60 px) gains from being
//! enlarged: the cost volume's half-resolution grid then falls on the frame's own pixels, and depth
//! edges come out sharper instead of blended over two or three pixels. Resampling by `s`:
//! - the images are resampled to `round(s·W) × round(s·H)` with a triangle filter (bilinear when
//!   enlarging; anti-aliased, its support growing with the reduction, when shrinking: the `image`
//!   crate's `FilterType::Triangle`);
//! - the LiDAR map follows: shrinking, each point moves to the small pixel that contains its
//!   pixel's centre (where several meet, the largest disparity, the nearest surface, is kept);
//!   enlarging, each large pixel takes the point of the pixel that contains its centre, so a point
//!   covers about s × s pixels and the share of pixels with a point stays what it was; either way the
//!   disparity is multiplied by the horizontal ratio `w / W`;
//! - the model's disparity comes back to `W × H` by bilinear interpolation (pixel centres aligned)
//!   and is divided by the same ratio (values beyond 1, so not through the `image` crate, which
//!   clamps float pixels to [0, 1]), so outputs and scores stay in the input's pixels; its
//!   confidence is interpolated alike.
//!
//! `--scale auto` ([`auto_scale`]) picks `s` from the disparities the frame is expected to have: the
//! 99th percentile of its LiDAR points' (or, for a model without LiDAR, of a first pass at scale 1).
//! It enlarges a frame whose disparities leave room in the range, keeps one that fills it, and
//! shrinks one whose LiDAR reaches beyond it just enough to bring that percentile within reach.

use image::imageops::{self, FilterType};
use image::{ImageBuffer, Rgb};

use crate::io::{is_valid, DispMap, RgbImage};

/// The largest `--scale`: 4 runs the model on 16 times the pixels.
pub const MAX_SCALE: f64 = 4.0;

/// A scale in (0, [`MAX_SCALE`]] (NaN is not); the error is the reason, for the caller to prefix with
/// the argument's name.
pub fn check_scale(v: f64) -> Result<f64, String> {
    if v > 0.0 && v <= MAX_SCALE {
        Ok(v)
    } else {
        Err(format!(
            "{v}: must be in (0, {MAX_SCALE}] (the model runs at that multiple of the frame's size)"
        ))
    }
}

/// `--max-scale`: a number in [1, [`MAX_SCALE`]].
pub fn parse_max_scale(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("--max-scale {s}: not a number"))?;
    if (1.0..=MAX_SCALE).contains(&v) {
        Ok(v)
    } else {
        Err(format!("--max-scale {s}: must be in [1, {MAX_SCALE}]"))
    }
}

/// What `--scale` asks for: a fixed multiple of the frame's size, or one chosen per frame
/// ([`auto_scale`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ScaleArg {
    Auto,
    Fixed(f64),
}

impl std::fmt::Display for ScaleArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ScaleArg::Auto => write!(f, "auto"),
            ScaleArg::Fixed(s) => write!(f, "{s}"),
        }
    }
}

/// `--scale`: `auto` or a number in (0, [`MAX_SCALE`]] ([`check_scale`]).
pub fn parse_scale(s: &str) -> Result<ScaleArg, String> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(ScaleArg::Auto);
    }
    let v: f64 = s
        .parse()
        .map_err(|_| format!("--scale {s}: neither `auto` nor a number"))?;
    check_scale(v).map(ScaleArg::Fixed).map_err(|_| {
        format!("--scale {s}: must be in (0, {MAX_SCALE}] (the model runs at that multiple of the frame's size)")
    })
}

/// `--scale auto` fills this share of the model's disparity range with the frame's high disparity
/// ([`high_disparity`]), leaving headroom for nearer surfaces that the LiDAR missed.
pub const AUTO_FILL: f64 = 0.75;
/// The percentile of the expected disparities that [`auto_scale`] goes by.
pub const AUTO_PERCENTILE: f64 = 0.99;

/// The [`AUTO_PERCENTILE`] percentile of the valid ([`is_valid`]: finite, > 0) values (nearest
/// rank), or `None` when there are none.
pub fn high_disparity(values: &[f32]) -> Option<f32> {
    let mut v: Vec<f32> = values.iter().copied().filter(|&d| is_valid(d)).collect();
    if v.is_empty() {
        return None;
    }
    let k = (((v.len() - 1) as f64) * AUTO_PERCENTILE).round() as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    Some(*x)
}

/// The smallest scale `--scale auto` shrinks to.
pub const AUTO_MIN_SCALE: f64 = 0.25;

/// The scale `--scale auto` runs a frame at, from `top`, the disparity (px at the frame's size) that
/// 99% of its pixels are expected to stay below ([`high_disparity`]), and the model's range
/// `maxdisp`:
/// - `top` beyond the range: the largest multiple of 0.05 that brings `s·top` within it (at least
///   [`AUTO_MIN_SCALE`]): every pixel beyond the range is lost at 1, which costs far more than the
///   resolution a little shrinking gives up (six synthetic held-out scenes enlarged 1.5×, 99th
///   percentiles 198–286 px: mean EPE 18.17 px at 1, 3.17 px shrunk so, 3.34 / 3.74 px shrunk to 0.9
///   / 0.75 of the range);
/// - else the largest multiple of 0.25 that keeps `s·top` within [`AUTO_FILL`] of the range, at most
///   `max_scale`, and never below 1 (a frame with a few disparities near the top of the range loses
///   more to the lower resolution than it gains at those pixels).
pub fn auto_scale(top: f32, maxdisp: usize, max_scale: f64) -> f64 {
    let (top, range) = (top as f64, maxdisp as f64);
    if top.is_nan() || top <= 0.0 {
        return 1.0;
    }
    if top > range {
        return ((range / top * 20.0).floor() / 20.0).max(AUTO_MIN_SCALE);
    }
    ((AUTO_FILL * range / top * 4.0).floor() / 4.0).clamp(1.0, max_scale.max(1.0))
}

/// The frame size the model runs at for `scale` (each side rounded, at least 1 px).
pub fn scaled_size(width: u32, height: u32, scale: f64) -> (u32, u32) {
    let side = |n: u32| ((n as f64 * scale).round() as u32).max(1);
    (side(width), side(height))
}

/// `img` resampled to `width × height` (triangle filter: bilinear when enlarging, anti-aliased when
/// shrinking).
pub fn resize_rgb(img: &RgbImage, width: u32, height: u32) -> RgbImage {
    let n = img.width as usize * img.height as usize;
    let w = img.width as usize;
    let src: ImageBuffer<Rgb<f32>, Vec<f32>> =
        ImageBuffer::from_fn(img.width, img.height, |x, y| {
            let i = y as usize * w + x as usize;
            Rgb([img.data[i], img.data[n + i], img.data[2 * n + i]])
        });
    let out = imageops::resize(&src, width, height, FilterType::Triangle);
    let m = width as usize * height as usize;
    let mut data = vec![0.0f32; 3 * m];
    for (i, p) in out.pixels().enumerate() {
        for c in 0..3 {
            data[c * m + i] = p.0[c].clamp(0.0, 1.0);
        }
    }
    RgbImage {
        width,
        height,
        data,
    }
}

/// A sparse LiDAR disparity map (0 = no point) moved to a `width × height` grid: each point to the
/// pixel holding its centre, its disparity times `width / m.width`; the largest disparity wins.
pub fn shrink_sparse(m: &DispMap, width: u32, height: u32) -> DispMap {
    let (sx, sy) = (
        width as f64 / m.width as f64,
        height as f64 / m.height as f64,
    );
    let mut out = DispMap::zeros(width, height);
    for y in 0..m.height {
        let y2 = (((y as f64 + 0.5) * sy) as u32).min(height - 1);
        for x in 0..m.width {
            let d = m.get(x, y);
            if !is_valid(d) {
                continue;
            }
            let x2 = (((x as f64 + 0.5) * sx) as u32).min(width - 1);
            let d2 = (d as f64 * sx) as f32;
            let i = (y2 * width + x2) as usize;
            if d2 > out.data[i] {
                out.data[i] = d2;
            }
        }
    }
    out
}

/// A sparse LiDAR disparity map (0 = no point) at `width × height`: [`shrink_sparse`] when the grid is
/// no larger, else enlarged by nearest neighbour: each pixel takes the value of the pixel that holds
/// its centre, times `width / m.width`.
pub fn resize_sparse(m: &DispMap, width: u32, height: u32) -> DispMap {
    if width <= m.width && height <= m.height {
        return shrink_sparse(m, width, height);
    }
    let gain = width as f64 / m.width as f64;
    let src =
        |i: u32, n: u32, to: u32| (((i as f64 + 0.5) * n as f64 / to as f64) as u32).min(n - 1);
    let xs: Vec<u32> = (0..width).map(|x| src(x, m.width, width)).collect();
    let mut out = DispMap::zeros(width, height);
    for y in 0..height {
        let ys = src(y, m.height, height);
        for (x, &x0) in xs.iter().enumerate() {
            let d = m.get(x0, ys);
            if is_valid(d) {
                out.data[(y * width) as usize + x] = (d as f64 * gain) as f32;
            }
        }
    }
    out
}

/// A dense map bilinearly resampled to `width × height` (pixel centres aligned, edges clamped),
/// values times `gain`: the model's disparity back at the input's size with `gain = W / w`, or its
/// confidence with `gain = 1`. (Written out: the `image` crate's resize clamps float pixels to
/// [0, 1], which a disparity is not.)
pub fn grow_dense(data: &[f32], w: u32, h: u32, width: u32, height: u32, gain: f32) -> Vec<f32> {
    assert_eq!(data.len(), w as usize * h as usize, "w * h values");
    // source coordinate of a target pixel centre, with its two neighbours and the weight of the second
    let axis = |n: u32, to: u32| -> Vec<(usize, usize, f32)> {
        (0..to)
            .map(|i| {
                let c = ((i as f64 + 0.5) * n as f64 / to as f64 - 0.5).clamp(0.0, (n - 1) as f64);
                let i0 = c.floor() as usize;
                let i1 = (i0 + 1).min(n as usize - 1);
                (i0, i1, (c - i0 as f64) as f32)
            })
            .collect()
    };
    let (xs, ys) = (axis(w, width), axis(h, height));
    let w = w as usize;
    let mut out = Vec::with_capacity(width as usize * height as usize);
    for &(y0, y1, fy) in &ys {
        let (r0, r1) = (&data[y0 * w..(y0 + 1) * w], &data[y1 * w..(y1 + 1) * w]);
        for &(x0, x1, fx) in &xs {
            let top = r0[x0] + (r0[x1] - r0[x0]) * fx;
            let bottom = r1[x0] + (r1[x1] - r1[x0]) * fx;
            out.push((top + (bottom - top) * fy) * gain);
        }
    }
    out
}

/// A frame's model input at `width × height`: both images and, where given, both LiDAR maps.
pub struct Resized {
    pub left: RgbImage,
    pub right: RgbImage,
    pub left_sd: Option<DispMap>,
    pub right_sd: Option<DispMap>,
}

/// [`resize_rgb`] of both images and [`resize_sparse`] of both LiDAR maps.
pub fn resize_frame(
    left: &RgbImage,
    right: &RgbImage,
    lidar: Option<(&DispMap, &DispMap)>,
    width: u32,
    height: u32,
) -> Resized {
    let (left_sd, right_sd) = match lidar {
        Some((l, r)) => (
            Some(resize_sparse(l, width, height)),
            Some(resize_sparse(r, width, height)),
        ),
        None => (None, None),
    };
    Resized {
        left: resize_rgb(left, width, height),
        right: resize_rgb(right, width, height),
        left_sd,
        right_sd,
    }
}

/// The model's disparity and confidence at `w × h` back at `width × height`: the disparity in the
/// frame's pixels (times `width / w`), the confidence kept in [0, 1]. At the same size, both
/// as they are.
pub fn grow_output(
    disparity: Vec<f32>,
    confidence: Vec<f32>,
    (w, h): (u32, u32),
    (width, height): (u32, u32),
) -> (Vec<f32>, Vec<f32>) {
    if (w, h) == (width, height) {
        return (disparity, confidence);
    }
    let gain = width as f32 / w as f32;
    let d = grow_dense(&disparity, w, h, width, height, gain);
    let c = grow_dense(&confidence, w, h, width, height, 1.0);
    (d, c.into_iter().map(|v| v.clamp(0.0, 1.0)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rgb(w: u32, h: u32, f: impl Fn(u32, u32, usize) -> f32) -> RgbImage {
        let n = (w * h) as usize;
        let mut data = vec![0.0; 3 * n];
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    data[c * n + (y * w + x) as usize] = f(x, y, c);
                }
            }
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn sizes_round_and_never_vanish() {
        assert_eq!(scaled_size(1242, 375, 0.5), (621, 188));
        assert_eq!(scaled_size(741, 500, 1.0), (741, 500));
        assert_eq!(scaled_size(3, 1, 0.1), (1, 1));
    }

    #[test]
    fn a_constant_image_stays_constant_per_channel_and_planar() {
        let a = rgb(37, 23, |_, _, c| [0.2, 0.5, 0.9][c]);
        let b = resize_rgb(&a, 18, 11);
        assert_eq!((b.width, b.height, b.data.len()), (18, 11, 3 * 18 * 11));
        for c in 0..3 {
            for &v in &b.data[c * 198..(c + 1) * 198] {
                assert!((v - [0.2, 0.5, 0.9][c]).abs() < 1e-5, "channel {c}: {v}");
            }
        }
    }

    #[test]
    fn shrinking_averages_a_fine_pattern_instead_of_sampling_it() {
        // one-pixel stripes: a point-sampled half would be all 0 or all 1; a filtered one is ~0.5
        let a = rgb(64, 32, |x, _, _| (x % 2) as f32);
        let b = resize_rgb(&a, 32, 16);
        let mean = b.data.iter().sum::<f32>() / b.data.len() as f32;
        let spread = b
            .data
            .iter()
            .map(|v| (v - 0.5).abs())
            .fold(0.0f32, f32::max);
        assert!(
            (mean - 0.5).abs() < 0.02 && spread < 0.2,
            "mean {mean}, max |v-0.5| {spread}"
        );
    }

    #[test]
    fn lidar_points_move_with_their_pixel_and_keep_the_nearest() {
        let mut m = DispMap::zeros(10, 6);
        m.data[(2 * 10 + 7) as usize] = 40.0; // (7, 2) -> (3, 1) at half size
        m.data[50] = 10.0; // (0, 5) and (1, 4) share (0, 2): 30 wins
        m.data[(4 * 10 + 1) as usize] = 30.0;
        let s = shrink_sparse(&m, 5, 3);
        assert_eq!(s.get(3, 1), 20.0);
        assert_eq!(s.get(0, 2), 15.0);
        let n = s.data.iter().filter(|&&v| v > 0.0).count();
        assert_eq!(n, 2, "only the two cells with points: {:?}", s.data);
    }

    #[test]
    fn growing_a_plane_gives_the_plane_at_the_input_size() {
        // disparity linear in x at the small size; back at twice the size and in its pixels
        let (w, h) = (16u32, 9u32);
        let small: Vec<f32> = (0..w * h).map(|i| 10.0 + 0.5 * (i % w) as f32).collect();
        let big = grow_dense(&small, w, h, 2 * w, 2 * h, 2.0);
        assert_eq!(big.len(), (4 * w * h) as usize);
        // x_small = (x + 0.5) / 2 - 0.5, clamped at the edges
        for y in 0..2 * h {
            for x in 0..2 * w {
                let xs = ((x as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (w - 1) as f32);
                let want = 2.0 * (10.0 + 0.5 * xs);
                let got = big[(y * 2 * w + x) as usize];
                assert!((got - want).abs() < 1e-3, "({x}, {y}): {got} vs {want}");
            }
        }
    }

    #[test]
    fn growing_to_the_same_size_is_the_identity_beyond_one() {
        let (w, h) = (7u32, 5u32);
        let v: Vec<f32> = (0..w * h).map(|i| 150.0 - 3.7 * i as f32).collect();
        assert_eq!(grow_dense(&v, w, h, w, h, 1.0), v);
    }

    #[test]
    fn enlarging_lidar_is_nearest_neighbour_with_the_disparity_scaled() {
        // seeded sparse map, odd sizes; reference: each large pixel from the pixel holding its centre
        let (w, h) = (13u32, 7u32);
        let mut m = DispMap::zeros(w, h);
        let mut seed = 12345u64;
        for i in 0..(w * h) as usize {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            if (seed >> 60) < 3 {
                m.data[i] = 1.0 + (seed >> 40) as f32 / (1u64 << 24) as f32 * 90.0;
            }
        }
        for (w2, h2) in [(26u32, 14u32), (23, 12), (13, 7)] {
            let big = resize_sparse(&m, w2, h2);
            assert_eq!((big.width, big.height), (w2, h2));
            let gain = w2 as f64 / w as f64;
            for y in 0..h2 {
                for x in 0..w2 {
                    let (xs, ys) = (
                        (((x as f64 + 0.5) * w as f64 / w2 as f64) as u32).min(w - 1),
                        (((y as f64 + 0.5) * h as f64 / h2 as f64) as u32).min(h - 1),
                    );
                    let d = m.get(xs, ys);
                    let want = if d > 0.0 {
                        (d as f64 * gain) as f32
                    } else {
                        0.0
                    };
                    assert_eq!(big.get(x, y), want, "({x}, {y}) of {w2}x{h2}");
                }
            }
        }
        // at twice the size every point covers 2x2 pixels: the share of pixels with a point stays
        let big = resize_sparse(&m, 2 * w, 2 * h);
        assert!((big.density() - m.density()).abs() < 1e-9);
    }

    #[test]
    fn the_high_disparity_is_the_99th_percentile_of_valid_values() {
        assert_eq!(high_disparity(&[0.0, f32::NAN, -3.0]), None);
        assert_eq!(high_disparity(&[7.5]), Some(7.5));
        // 1..=1000 shuffled, with invalid values mixed in: nearest rank of 0.99 over 1000 values
        let mut v: Vec<f32> = (1..=1000).map(|i| ((i * 389) % 1000 + 1) as f32).collect();
        v.extend([0.0, f32::NAN, f32::INFINITY, -1.0]);
        assert_eq!(high_disparity(&v), Some(990.0));
    }

    #[test]
    fn auto_scale_fills_three_quarters_of_the_range_and_shrinks_only_beyond_it() {
        // quarter-size Middlebury (LiDAR to ~58 px): 144 / 58.1 = 2.48 -> 2 (the cap) or 2.25
        assert_eq!(auto_scale(58.1, 192, 2.0), 2.0);
        assert_eq!(auto_scale(58.1, 192, 4.0), 2.25);
        // half-size Aloe (~76 px): 144 / 76.3 = 1.89 -> 1.75
        assert_eq!(auto_scale(76.3, 192, 2.0), 1.75);
        // the KITTI frame (~143 px): 144 / 142.5 = 1.01 -> 1; up to the range's end, 1 as well
        assert_eq!(auto_scale(142.5, 192, 2.0), 1.0);
        assert_eq!(auto_scale(191.0, 192, 2.0), 1.0);
        assert_eq!(auto_scale(192.0, 192, 2.0), 1.0);
        // beyond it: shrunk in steps of 0.05 until the percentile is within reach
        assert_eq!(auto_scale(198.0, 192, 2.0), 0.95); // 0.9697
        assert_eq!(auto_scale(286.0, 192, 2.0), 0.65); // 0.6713
        assert_eq!(auto_scale(384.0, 192, 4.0), 0.5);
        for top in [192.5f32, 200.0, 250.0, 333.3, 700.0] {
            let s = auto_scale(top, 192, 2.0);
            assert!(
                s * top as f64 <= 192.0 && (s + 0.05) * top as f64 > 192.0,
                "{top}: {s}"
            );
        }
        // no smaller than a quarter
        assert_eq!(auto_scale(5000.0, 192, 2.0), AUTO_MIN_SCALE);
        // nothing to go by
        assert_eq!(auto_scale(0.0, 192, 2.0), 1.0);
        assert_eq!(auto_scale(f32::NAN, 192, 2.0), 1.0);
        // a cap below 1 is no cap; tiny disparities stop at the cap
        assert_eq!(auto_scale(10.0, 192, 1.0), 1.0);
        assert_eq!(auto_scale(1.0, 192, 4.0), 4.0);
    }

    #[test]
    fn scale_arguments_parse() {
        assert_eq!(parse_scale("auto"), Ok(ScaleArg::Auto));
        assert_eq!(parse_scale("AUTO"), Ok(ScaleArg::Auto));
        assert_eq!(parse_scale("0.5"), Ok(ScaleArg::Fixed(0.5)));
        assert_eq!(parse_scale("2"), Ok(ScaleArg::Fixed(2.0)));
        for bad in ["0", "-1", "4.5", "nan", "half"] {
            let e = parse_scale(bad).unwrap_err();
            assert!(e.starts_with(&format!("--scale {bad}:")), "{bad}: {e}");
        }
        assert_eq!(parse_max_scale("2"), Ok(2.0));
        for bad in ["0.5", "5", "x"] {
            assert!(parse_max_scale(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn enlarging_an_image_interpolates_between_pixel_centres() {
        // a horizontal ramp enlarged twice stays a ramp (bilinear, centres aligned) inside the border
        let a = rgb(9, 4, |x, _, _| x as f32 / 8.0);
        let b = resize_rgb(&a, 18, 8);
        for x in 1..17u32 {
            let want = (((x as f32 + 0.5) / 2.0 - 0.5) / 8.0).clamp(0.0, 1.0);
            let got = b.data[(3 * 18 + x) as usize];
            assert!((got - want).abs() < 2e-3, "x {x}: {got} vs {want}");
        }
    }
}
