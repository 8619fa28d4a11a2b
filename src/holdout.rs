//! Honest evaluation of LiDAR + stereo fusion: LiDAR held out **by area**, the LiDAR-only baseline, and a
//! simulated LiDAR sensor for frames that only have a dense ground truth.
//!
//! - [`HoldOut`]: which pixels of the left image are held out. `tiles:N[:P]` is a checkerboard of N×N-pixel
//!   tiles (phase P ∈ {0, 1} picks which colour is held out); `bands:N[:P]` alternates bands of N image rows
//!   (about N/4–N/5 beams of a Velodyne HDL-64 in a KITTI image). Input LiDAR inside the held-out area is
//!   removed from **both** views (a right-view point belongs to the left pixel it came from); only held-out
//!   pixels are scored, so the nearest input point of a scored pixel is typically tens of pixels away.
//! - [`nearest_fill`]: the LiDAR-only baseline: every pixel takes the disparity of the nearest input point
//!   (Euclidean distance in the image; ties to the smaller row, then the smaller column). No image is used.
//! - [`simulate_sensor`]: a LiDAR sensor mounted beside the left camera, seen from its own position, with
//!   beams, range noise, dropouts and outliers, sampled from a dense left disparity map (see its docs).

use std::fmt;
use std::str::FromStr;

use crate::io::{is_valid, DispMap};

/// Which part of the left image is held out of the LiDAR input (and scored).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HoldOut {
    /// Nothing is held out: every ground-truth pixel without an input point is scored.
    #[default]
    None,
    /// Checkerboard of `size`×`size` tiles; the tiles with `(tx + ty) % 2 == phase` are held out.
    Tiles { size: u32, phase: u32 },
    /// Bands of `rows` image rows; the bands with `band % 2 == phase` are held out.
    Bands { rows: u32, phase: u32 },
}

/// A `--holdout` value that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad hold-out '{0}': expected none, tiles:N[:PHASE] or bands:N[:PHASE] (N >= 4 px, PHASE 0 or 1)")]
pub struct HoldOutParseError(pub String);

impl FromStr for HoldOut {
    type Err = HoldOutParseError;

    fn from_str(s: &str) -> Result<HoldOut, HoldOutParseError> {
        let bad = || HoldOutParseError(s.to_string());
        if s == "none" {
            return Ok(HoldOut::None);
        }
        let mut it = s.split(':');
        let kind = it.next().ok_or_else(bad)?;
        let n: u32 = it.next().ok_or_else(bad)?.parse().map_err(|_| bad())?;
        let phase: u32 = match it.next() {
            Some(p) => p.parse().map_err(|_| bad())?,
            None => 0,
        };
        if it.next().is_some() || n < 4 || phase > 1 {
            return Err(bad());
        }
        match kind {
            "tiles" => Ok(HoldOut::Tiles { size: n, phase }),
            "bands" => Ok(HoldOut::Bands { rows: n, phase }),
            _ => Err(bad()),
        }
    }
}

impl fmt::Display for HoldOut {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HoldOut::None => write!(f, "none"),
            HoldOut::Tiles { size, phase } => write!(f, "tiles:{size}:{phase}"),
            HoldOut::Bands { rows, phase } => write!(f, "bands:{rows}:{phase}"),
        }
    }
}

impl HoldOut {
    /// Whether left-image pixel (x, y) (full-frame coordinates; negative = outside) is held out.
    pub fn is_held(&self, x: i64, y: i64) -> bool {
        match *self {
            HoldOut::None => false,
            HoldOut::Tiles { size, phase } => {
                let (tx, ty) = (x.div_euclid(size as i64), y.div_euclid(size as i64));
                (tx + ty).rem_euclid(2) == phase as i64
            }
            HoldOut::Bands { rows, phase } => {
                y.div_euclid(rows as i64).rem_euclid(2) == phase as i64
            }
        }
    }

    /// Splits a left-view sparse map into (input: points outside the held-out area, held: points inside).
    pub fn split_left(&self, left: &DispMap) -> (DispMap, DispMap) {
        let mut keep = DispMap::zeros(left.width, left.height);
        let mut held = DispMap::zeros(left.width, left.height);
        for y in 0..left.height {
            for x in 0..left.width {
                let d = left.get(x, y);
                if !is_valid(d) {
                    continue;
                }
                if self.is_held(x as i64, y as i64) {
                    held.set(x, y, d);
                } else {
                    keep.set(x, y, d);
                }
            }
        }
        (keep, held)
    }

    /// A right-view sparse map without the points whose left-view pixel, round(x_right + d), is held out.
    pub fn filter_right(&self, right: &DispMap) -> DispMap {
        let mut out = DispMap::zeros(right.width, right.height);
        for y in 0..right.height {
            for x in 0..right.width {
                let d = right.get(x, y);
                if !is_valid(d) {
                    continue;
                }
                let xl = left_column(x, d);
                if !self.is_held(xl, y as i64) {
                    out.set(x, y, d);
                }
            }
        }
        out
    }

    /// Restricts a ground-truth map to the held-out area (`None` keeps it whole).
    pub fn restrict(&self, gt: &DispMap) -> DispMap {
        if *self == HoldOut::None {
            return gt.clone();
        }
        let mut out = DispMap::zeros(gt.width, gt.height);
        for y in 0..gt.height {
            for x in 0..gt.width {
                if self.is_held(x as i64, y as i64) {
                    out.set(x, y, gt.get(x, y));
                }
            }
        }
        out
    }
}

/// The left-view column a right-view point at column `x` with disparity `d` came from: round(x + d).
fn left_column(x: u32, d: f32) -> i64 {
    (x as f64 + d as f64).round_ties_even() as i64
}

/// Keeps a deterministic fraction `keep` ∈ (0, 1] of a sparse (left, right) LiDAR pair, chosen per left-view
/// pixel by a fixed hash (a right-view point follows the left pixel it came from, round(x_right + d)), so
/// that a smaller fraction's points are a subset of a larger one's.
pub fn thin(left: &DispMap, right: &DispMap, keep: f64) -> (DispMap, DispMap) {
    let kept = |x: i64, y: i64| unit_hash(0x7A1C_0DE5, x, y, 21) < keep;
    let mut l = DispMap::zeros(left.width, left.height);
    for y in 0..left.height {
        for x in 0..left.width {
            let d = left.get(x, y);
            if is_valid(d) && kept(x as i64, y as i64) {
                l.set(x, y, d);
            }
        }
    }
    let mut r = DispMap::zeros(right.width, right.height);
    for y in 0..right.height {
        for x in 0..right.width {
            let d = right.get(x, y);
            if is_valid(d) && kept(left_column(x, d), y as i64) {
                r.set(x, y, d);
            }
        }
    }
    (l, r)
}

/// Removes from `gt` every pixel where `input` has a point, so that no scored pixel is in the model's input.
/// Returns how many ground-truth pixels were removed.
pub fn exclude_input_pixels(gt: &mut DispMap, input: &DispMap) -> usize {
    assert_eq!(
        (gt.width, gt.height),
        (input.width, input.height),
        "size mismatch"
    );
    let mut n = 0;
    for (g, &i) in gt.data.iter_mut().zip(&input.data) {
        if is_valid(i) && is_valid(*g) {
            *g = 0.0;
            n += 1;
        }
    }
    n
}

/// The LiDAR-only baseline: every pixel gets the disparity of its nearest valid point of `lidar`
/// (Euclidean distance in pixels; ties go to the smaller row, then the smaller column). `None` when the
/// map has no valid point.
///
/// Exact: points are bucketed in square cells and each pixel searches rings of cells outwards until the
/// ring cannot hold a nearer point.
pub fn nearest_fill(lidar: &DispMap) -> Option<DispMap> {
    const CELL: i64 = 16;
    let (w, h) = (lidar.width as i64, lidar.height as i64);
    let (cw, ch) = ((w + CELL - 1) / CELL, (h + CELL - 1) / CELL);
    let mut cells: Vec<Vec<(i64, i64, f32)>> = vec![Vec::new(); (cw * ch) as usize];
    let mut any = false;
    for y in 0..h {
        for x in 0..w {
            let d = lidar.get(x as u32, y as u32);
            if is_valid(d) {
                cells[((y / CELL) * cw + x / CELL) as usize].push((x, y, d));
                any = true;
            }
        }
    }
    if !any {
        return None;
    }
    let mut out = DispMap::zeros(lidar.width, lidar.height);
    for y in 0..h {
        for x in 0..w {
            let (cx, cy) = (x / CELL, y / CELL);
            // best = (squared distance, y, x, d): lexicographic order implements the tie rule
            let mut best: Option<(i64, i64, i64, f32)> = None;
            let mut r = 0i64;
            loop {
                for gy in (cy - r).max(0)..=(cy + r).min(ch - 1) {
                    for gx in (cx - r).max(0)..=(cx + r).min(cw - 1) {
                        if (gy - cy).abs() != r && (gx - cx).abs() != r {
                            continue; // inner cells were searched at a smaller r
                        }
                        for &(px, py, d) in &cells[(gy * cw + gx) as usize] {
                            let k = ((px - x).pow(2) + (py - y).pow(2), py, px, d);
                            if best.is_none_or(|b| (k.0, k.1, k.2) < (b.0, b.1, b.2)) {
                                best = Some(k);
                            }
                        }
                    }
                }
                // every point outside the searched square is more than r*CELL - (offset in cell) away
                let reach = r * CELL
                    + (x - cx * CELL)
                        .min(y - cy * CELL)
                        .min((cx * CELL + CELL - 1 - x).min(cy * CELL + CELL - 1 - y));
                let done_all = cx - r <= 0 && cy - r <= 0 && cx + r >= cw - 1 && cy + r >= ch - 1;
                if let Some(b) = best {
                    if b.0 <= reach * reach || done_all {
                        break;
                    }
                } else if done_all {
                    break;
                }
                r += 1;
            }
            out.set(x as u32, y as u32, best.expect("map has a point").3);
        }
    }
    Some(out)
}

/// A deterministic hash of (seed, x, y, stream) in [0, 1) (splitmix64).
fn unit_hash(seed: u64, x: i64, y: i64, stream: u64) -> f64 {
    let mut z = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ stream.wrapping_mul(0x1656_67B1_9E37_79F9);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// A standard normal from two hashes (Box–Muller).
fn normal_hash(seed: u64, x: i64, y: i64, stream: u64) -> f64 {
    let u1 = unit_hash(seed, x, y, stream).max(1e-12);
    let u2 = unit_hash(seed, x, y, stream + 1);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Parameters of [`simulate_sensor`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorParams {
    /// Sensor offset to the right of the left camera, in units of the stereo baseline.
    pub right: f64,
    /// Sensor offset above the left camera, in units of the stereo baseline.
    pub up: f64,
    /// Mean spacing of the beams in sensor-image rows (each beam's row jitters by ±1).
    pub beam_rows: f64,
    /// Azimuth step along a beam in pixels.
    pub step_px: f64,
    /// Disparity noise σ = `noise_px + noise_quad · d²` px (range noise grows with depth², so its
    /// disparity equivalent grows with d²).
    pub noise_px: f64,
    pub noise_quad: f64,
    /// Fraction of returns dropped at random.
    pub dropout: f64,
    /// Fraction of returns replaced by a uniformly random disparity in [1, 192].
    pub outliers: f64,
    pub seed: u64,
}

impl Default for SensorParams {
    fn default() -> Self {
        // ~0.06 m right and ~0.08 m above a camera with a 0.54 m baseline, as the training LiDAR
        // (tools/train/synth.py); beams and step give ~5% density before dropouts.
        SensorParams {
            right: 0.11,
            up: 0.15,
            beam_rows: 4.5,
            step_px: 4.0,
            noise_px: 0.05,
            noise_quad: 1e-4,
            dropout: 0.05,
            outliers: 0.003,
            seed: 0x5EED_11DA,
        }
    }
}

/// A LiDAR sensor simulated from a dense **left** ground truth `gt` (px, invalid = no surface).
///
/// The sensor sits `right`·B to the right of and `up`·B above the left camera, so a point of disparity d
/// seen by the left camera at (x, y) is at (x − right·d, y + up·d) in the sensor's own image. Each beam ray
/// (sensor row r, column c on the scan grid) is marched from near (d = 192) to far along its epipolar line in
/// the left image: it hits the surface where the left GT agrees with the ray's disparity; where the ray slips
/// behind a foreground edge (the left GT jumps above the ray), it returns the background it saw just before
/// the edge, as a real sensor beside the camera does, and that point lands on a foreground pixel of the left
/// image (the LiDAR–camera parallax). Returns get range noise, dropouts and outliers (deterministic per
/// `seed`), are projected into the left view at (x, y) and into the right view at x − d, nearest (largest d)
/// kept per pixel.
pub fn simulate_sensor(gt: &DispMap, p: &SensorParams) -> (DispMap, DispMap) {
    let (w, h) = (gt.width as i64, gt.height as i64);
    let mut left = DispMap::zeros(gt.width, gt.height);
    let mut right = DispMap::zeros(gt.width, gt.height);
    let at = |x: f64, y: f64| -> Option<f32> {
        let (xi, yi) = (x.round() as i64, y.round() as i64);
        if xi < 0 || yi < 0 || xi >= w || yi >= h {
            return None;
        }
        let g = gt.get(xi as u32, yi as u32);
        is_valid(g).then_some(g)
    };
    // the scan grid covers the sensor's view of the image area (shifted by up to 192 * offset)
    let dmax = 192.0f64;
    let ys0 = -(p.up * dmax).ceil();
    let xs1 = w as f64 + (p.right * dmax).ceil();
    let step_d = 0.5 / p.right.max(p.up).max(1e-3);
    let mut beam = 0i64;
    let mut row = ys0;
    while row < h as f64 + p.up.abs() * dmax {
        let ys = row + (unit_hash(p.seed, beam, 0, 11) * 2.0 - 1.0).round();
        let x_off = unit_hash(p.seed, beam, 0, 12) * p.step_px;
        let mut k = 0i64;
        loop {
            let xs = -p.right.abs() * dmax + x_off + k as f64 * p.step_px;
            if xs >= xs1 {
                break;
            }
            k += 1;
            if unit_hash(p.seed, k, beam, 1) < p.dropout {
                continue;
            }
            // march the ray from near to far
            let mut d = dmax;
            let mut prev: Option<f64> = None; // left GT seen just before, while in free space
            let mut hit: Option<f64> = None;
            while d > 0.5 {
                let (xl, yl) = (xs + p.right * d, ys - p.up * d);
                if let Some(g) = at(xl, yl) {
                    let g = g as f64;
                    if g >= d - step_d {
                        if g <= d + step_d {
                            hit = Some(g);
                        } else if let Some(b) = prev {
                            // behind a foreground edge: the background it saw before the edge
                            hit = Some(b);
                        }
                        break;
                    }
                    prev = Some(g);
                }
                d -= step_d;
            }
            let Some(dt) = hit else { continue };
            let (xl, yl) = (
                (xs + p.right * dt).round_ties_even(),
                (ys - p.up * dt).round_ties_even(),
            );
            if xl < 0.0 || yl < 0.0 || xl >= w as f64 || yl >= h as f64 {
                continue;
            }
            let mut dm =
                dt + (p.noise_px + p.noise_quad * dt * dt) * normal_hash(p.seed, k, beam, 3);
            if unit_hash(p.seed, k, beam, 5) < p.outliers {
                dm = 1.0 + 191.0 * unit_hash(p.seed, k, beam, 6);
            }
            if dm <= 0.0 {
                continue;
            }
            let dm = dm as f32;
            let (xl, yl) = (xl as u32, yl as u32);
            if left.get(xl, yl) < dm {
                left.set(xl, yl, dm);
            }
            let xr = (xl as f64 - dt).round_ties_even();
            if xr >= 0.0 && xr < w as f64 && right.get(xr as u32, yl) < dm {
                right.set(xr as u32, yl, dm);
            }
        }
        beam += 1;
        row += p.beam_rows;
    }
    (left, right)
}
