//! KITTI calibration: the 3D-object format (`calib/NNNNNN.txt`: P0..P3, R0_rect, Tr_velo_to_cam, ...) and the raw
//! format (`calib_cam_to_cam.txt` + `calib_velo_to_cam.txt`), both read into one [`StereoCalib`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::error::{IoError, IoResult};
use super::fs::read_bytes;

/// What the engine needs from a KITTI calibration: the rectified projections of the two colour cameras
/// (P2 = left / image_2, P3 = right / image_3), the rectifying rotation and the Velodyne → camera-0 transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoCalib {
    /// 3×4 rectified projection of the left colour camera (image_2).
    pub p2: [[f64; 4]; 3],
    /// 3×4 rectified projection of the right colour camera (image_3).
    pub p3: [[f64; 4]; 3],
    /// 3×3 rectifying rotation of camera 0 (`R0_rect` / raw `R_rect_00`).
    pub r0_rect: [[f64; 3]; 3],
    /// 3×4 rigid transform Velodyne → camera 0 (unrectified).
    pub tr_velo_to_cam: [[f64; 4]; 3],
}

impl StereoCalib {
    /// Focal length fx = `P2[0][0]` in pixels.
    pub fn focal(&self) -> f64 {
        self.p2[0][0]
    }

    /// fy = `P2[1][1]` in pixels.
    pub fn focal_y(&self) -> f64 {
        self.p2[1][1]
    }

    /// Principal point (cx, cy) = (`P2[0][2]`, `P2[1][2]`).
    pub fn principal_point(&self) -> (f64, f64) {
        (self.p2[0][2], self.p2[1][2])
    }

    /// Stereo baseline between image_2 and image_3 in metres: (`P2[0][3]` − `P3[0][3]`) / fx (≈ 0.533 m on KITTI).
    pub fn baseline(&self) -> f64 {
        (self.p2[0][3] - self.p3[0][3]) / self.focal()
    }

    /// fx · baseline in px·m, so that disparity = fb / depth (≈ 384.4 on the 2011_09_26 rig).
    pub fn fb(&self) -> f64 {
        self.focal() * self.baseline()
    }

    /// Checks the geometric sanity the rest of the code relies on (fx > 0, positive baseline); `path` names
    /// the file in the error.
    pub fn check(&self, path: &Path) -> IoResult<()> {
        let bad = |name: &str, reason: String| IoError::CalibMalformed {
            path: path.to_path_buf(),
            name: name.to_string(),
            reason,
        };
        if !is_positive(self.focal()) {
            return Err(bad(
                "P2",
                format!("focal length P2[0][0] = {} is not positive", self.focal()),
            ));
        }
        if !is_positive(self.p3[0][0]) {
            return Err(bad(
                "P3",
                format!("focal length P3[0][0] = {} is not positive", self.p3[0][0]),
            ));
        }
        if !is_positive(self.baseline()) {
            return Err(bad(
                "P3",
                format!(
                    "baseline (P2[0][3] - P3[0][3]) / fx = {} m is not positive (are P2 and P3 swapped?)",
                    self.baseline()
                ),
            ));
        }
        Ok(())
    }
}

/// Finite and > 0.
fn is_positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

/// Parsed `key: numbers...` lines. Values are parsed lazily so that unused lines such as `calib_time:` with
/// a date never cause errors.
struct KeyValues<'a> {
    path: &'a Path,
    entries: HashMap<&'a str, Vec<&'a str>>,
}

impl<'a> KeyValues<'a> {
    fn parse(text: &'a str, path: &'a Path) -> IoResult<Self> {
        let mut entries: HashMap<&str, Vec<&str>> = HashMap::new();
        for line in text.lines() {
            let Some((key, rest)) = line.split_once(':') else {
                continue;
            };
            let key = key.trim();
            if key.is_empty() {
                continue;
            }
            let values: Vec<&str> = rest.split_whitespace().collect();
            if entries.insert(key, values).is_some() {
                return Err(IoError::CalibMalformed {
                    path: path.to_path_buf(),
                    name: key.to_string(),
                    reason: "appears more than once".into(),
                });
            }
        }
        Ok(KeyValues { path, entries })
    }

    /// The entry under the first of `names` present; both an alias and its canonical name present is an error.
    fn find(&self, names: &[&str]) -> IoResult<Option<(String, &Vec<&'a str>)>> {
        let mut present: Vec<(String, &Vec<&'a str>)> = names
            .iter()
            .filter_map(|n| self.entries.get(*n).map(|v| (n.to_string(), v)))
            .collect();
        match present.len() {
            0 => Ok(None),
            1 => Ok(present.pop()),
            _ => Err(IoError::CalibMalformed {
                path: self.path.to_path_buf(),
                name: names[0].to_string(),
                reason: format!(
                    "given twice under different names ({})",
                    present
                        .iter()
                        .map(|p| p.0.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }),
        }
    }

    /// `rows × cols` numbers under one of `names` (the first is the name used in errors).
    fn matrix<const R: usize, const C: usize>(&self, names: &[&str]) -> IoResult<[[f64; C]; R]> {
        let Some((key, values)) = self.find(names)? else {
            return Err(IoError::CalibMissing {
                path: self.path.to_path_buf(),
                name: names.join(" / "),
            });
        };
        parse_matrix::<R, C>(values, &key, self.path)
    }
}

fn parse_matrix<const R: usize, const C: usize>(
    values: &[&str],
    name: &str,
    path: &Path,
) -> IoResult<[[f64; C]; R]> {
    let bad = |reason: String| IoError::CalibMalformed {
        path: path.to_path_buf(),
        name: name.to_string(),
        reason,
    };
    if values.len() != R * C {
        return Err(bad(format!(
            "has {} numbers, a {R}x{C} matrix needs {}",
            values.len(),
            R * C
        )));
    }
    let mut m = [[0f64; C]; R];
    for (i, tok) in values.iter().enumerate() {
        let v: f64 = tok.parse().map_err(|_| {
            bad(format!(
                "entry {i} ({:?}) is not a number",
                tok.chars().take(24).collect::<String>()
            ))
        })?;
        if !v.is_finite() {
            return Err(bad(format!("entry {i} ({tok}) is not finite")));
        }
        m[i / C][i % C] = v;
    }
    Ok(m)
}

/// Parses KITTI 3D-object calibration text (`P2`, `P3`, `R0_rect` or `R_rect`, `Tr_velo_to_cam` or
/// `Tr_velo_cam`; other keys such as `P0`, `P1`, `Tr_imu_to_velo` are ignored). `path` names it in errors.
pub fn parse_object_calib(text: &str, path: &Path) -> IoResult<StereoCalib> {
    let kv = KeyValues::parse(text, path)?;
    let calib = StereoCalib {
        p2: kv.matrix::<3, 4>(&["P2"])?,
        p3: kv.matrix::<3, 4>(&["P3"])?,
        r0_rect: kv.matrix::<3, 3>(&["R0_rect", "R_rect"])?,
        tr_velo_to_cam: kv.matrix::<3, 4>(&["Tr_velo_to_cam", "Tr_velo_cam"])?,
    };
    calib.check(path)?;
    Ok(calib)
}

/// Reads a KITTI 3D-object calibration file (e.g. `training/calib/000000.txt`).
pub fn read_object_calib(path: impl AsRef<Path>) -> IoResult<StereoCalib> {
    let path = path.as_ref();
    let text = read_text(path)?;
    parse_object_calib(&text, path)
}

/// Parses the KITTI raw pair: `calib_cam_to_cam.txt` text (P_rect_02, P_rect_03, R_rect_00) and
/// `calib_velo_to_cam.txt` text (R 3×3, T 3×1); other lines (`calib_time`, `S_00`, `delta_f`, ...) are ignored.
pub fn parse_raw_calib(
    cam_to_cam: &str,
    cam_path: &Path,
    velo_to_cam: &str,
    velo_path: &Path,
) -> IoResult<StereoCalib> {
    let cam = KeyValues::parse(cam_to_cam, cam_path)?;
    let velo = KeyValues::parse(velo_to_cam, velo_path)?;
    let r = velo.matrix::<3, 3>(&["R"])?;
    let t = velo.matrix::<3, 1>(&["T"])?;
    let mut tr = [[0f64; 4]; 3];
    for i in 0..3 {
        tr[i][..3].copy_from_slice(&r[i]);
        tr[i][3] = t[i][0];
    }
    let calib = StereoCalib {
        p2: cam.matrix::<3, 4>(&["P_rect_02"])?,
        p3: cam.matrix::<3, 4>(&["P_rect_03"])?,
        r0_rect: cam.matrix::<3, 3>(&["R_rect_00"])?,
        tr_velo_to_cam: tr,
    };
    calib.check(cam_path)?;
    Ok(calib)
}

/// Reads the KITTI raw pair of calibration files.
pub fn read_raw_calib(
    cam_to_cam: impl AsRef<Path>,
    velo_to_cam: impl AsRef<Path>,
) -> IoResult<StereoCalib> {
    let (cp, vp) = (cam_to_cam.as_ref(), velo_to_cam.as_ref());
    let c = read_text(cp)?;
    let v = read_text(vp)?;
    parse_raw_calib(&c, cp, &v, vp)
}

/// File names of the KITTI raw calibration pair inside a date folder (e.g. `2011_09_26/`).
pub const RAW_CAM_TO_CAM: &str = "calib_cam_to_cam.txt";
/// See [`RAW_CAM_TO_CAM`].
pub const RAW_VELO_TO_CAM: &str = "calib_velo_to_cam.txt";

/// Loads a calibration from whatever the user points at:
/// - a directory → the raw pair `calib_cam_to_cam.txt` + `calib_velo_to_cam.txt` inside it;
/// - a file named `calib_cam_to_cam.txt` or `calib_velo_to_cam.txt` → that file and its sibling;
/// - any other file → a 3D-object calibration file.
pub fn load_calib(path: impl AsRef<Path>) -> IoResult<StereoCalib> {
    let path = path.as_ref();
    let meta = std::fs::metadata(path).map_err(|source| IoError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    if meta.is_dir() {
        return read_raw_calib(path.join(RAW_CAM_TO_CAM), path.join(RAW_VELO_TO_CAM));
    }
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if name == RAW_CAM_TO_CAM || name == RAW_VELO_TO_CAM {
        let dir: PathBuf = path.parent().map(Path::to_path_buf).unwrap_or_default();
        return read_raw_calib(dir.join(RAW_CAM_TO_CAM), dir.join(RAW_VELO_TO_CAM));
    }
    read_object_calib(path)
}

fn read_text(path: &Path) -> IoResult<String> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| IoError::CalibMalformed {
        path: path.to_path_buf(),
        name: "(file)".into(),
        reason: format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
    })
}
