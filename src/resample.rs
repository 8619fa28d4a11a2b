//! Running the model at a reduced resolution (`--scale` of `ccvnorm infer` and `eval`).
//!
//! The network sees at most 192 px of disparity (spec §5: the cost volume's 96 half-resolution
//! levels), so a pair whose disparities go beyond it (a half- or full-size Middlebury scene, a wide
//! baseline, a close object) has to be shrunk first; a smaller frame is also faster. Shrinking by `s`:
//! - the images are resampled to `round(s·W) × round(s·H)` with a triangle filter whose support
//!   grows with the reduction (the `image` crate's `FilterType::Triangle`: an anti-aliased resize);
//! - each LiDAR point moves to the small pixel that contains its pixel's centre, its disparity
//!   multiplied by the horizontal ratio `w / W`; where several points meet, the largest disparity (the
//!   nearest surface, which hides the others) is kept;
//! - the model's disparity comes back to `W × H` by bilinear interpolation (pixel centres aligned)
//!   and is divided by the same ratio (values beyond 1, so not through the `image` crate, which
//!   clamps float pixels to [0, 1]), so outputs and scores stay in the input's pixels; its
//!   confidence is interpolated alike.

use image::imageops::{self, FilterType};
use image::{ImageBuffer, Rgb};

use crate::io::{is_valid, DispMap, RgbImage};

/// A scale in (0, 1] (NaN is not); the error is the reason, for the caller to prefix with the
/// argument's name.
pub fn check_scale(v: f64) -> Result<f64, String> {
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(format!(
            "{v}: must be in (0, 1] (the model runs at that fraction of the frame's size)"
        ))
    }
}

/// `--scale`: a number in (0, 1] ([`check_scale`]).
pub fn parse_scale(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("--scale {s}: not a number"))?;
    check_scale(v).map_err(|e| format!("--scale {e}"))
}

/// The frame size the model runs at for `scale` (each side rounded, at least 1 px).
pub fn scaled_size(width: u32, height: u32, scale: f64) -> (u32, u32) {
    let side = |n: u32| ((n as f64 * scale).round() as u32).max(1);
    (side(width), side(height))
}

/// `img` resampled to `width × height` (triangle filter, anti-aliased when shrinking).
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
pub struct Shrunk {
    pub left: RgbImage,
    pub right: RgbImage,
    pub left_sd: Option<DispMap>,
    pub right_sd: Option<DispMap>,
}

/// [`resize_rgb`] of both images and [`shrink_sparse`] of both LiDAR maps.
pub fn shrink_frame(
    left: &RgbImage,
    right: &RgbImage,
    lidar: Option<(&DispMap, &DispMap)>,
    width: u32,
    height: u32,
) -> Shrunk {
    let (left_sd, right_sd) = match lidar {
        Some((l, r)) => (
            Some(shrink_sparse(l, width, height)),
            Some(shrink_sparse(r, width, height)),
        ),
        None => (None, None),
    };
    Shrunk {
        left: resize_rgb(left, width, height),
        right: resize_rgb(right, width, height),
        left_sd,
        right_sd,
    }
}

/// The model's disparity and confidence at `w × h` back at `width × height`: the disparity in the
/// large frame's pixels (times `width / w`), the confidence kept in [0, 1]. At the same size, both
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
}
