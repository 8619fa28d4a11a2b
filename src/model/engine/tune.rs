//! Tuning the row blocks of the 3D convs on the frames themselves ([`Engine::tune`]).

use super::super::graph::Op;
use super::{Engine, Frame};
use crate::error::ModelError;
use crate::kernels::tune::is_winograd_form;
use crate::kernels::{conv3d, deconv3d};
use crate::model::topology;

/// `CCVNORM_TUNE` is set to anything but empty or `0`: tune on the first frame ([`Engine::tune`]).
pub fn tune_from_env() -> bool {
    std::env::var("CCVNORM_TUNE").is_ok_and(|v| !v.is_empty() && v != "0")
}

/// What [`Engine::tune`] measured for one layer shape: the default row block's time and the best
/// one's (device time where the device has timestamp queries, else wall clock; median of 3).
#[derive(Clone, Debug)]
pub struct TuneRow {
    /// The ops with this shape (`l20`, `l23+l26`...).
    pub layers: String,
    pub default_xb: u32,
    pub default_ms: f64,
    pub best_xb: u32,
    pub best_ms: f64,
    /// Every row block tried, with its time.
    pub tried: Vec<(u32, f64)>,
}

impl Engine {
    /// With `on`, the first frame of each size first runs [`Engine::tune`] on itself.
    pub fn set_auto_tune(&mut self, on: bool) {
        self.auto_tune = on;
    }

    /// Frame sizes (with storage) this engine has tuned.
    pub fn tuned_sizes(&self) -> usize {
        self.tuned.len()
    }

    /// What tuning measured for frames of `h x w` at the current storage, if they were tuned.
    pub fn tune_report(&self, h: u32, w: u32) -> Option<&[TuneRow]> {
        self.tuned.get(&(h, w, self.storage)).map(|v| v.as_slice())
    }

    /// Tunes the register blocking of the 3D convs for this device: runs `f` once, then times every
    /// conv3d / transposed-conv layer shape of the frame's plan (on the frame's own activations) with
    /// the row blocks its kernel supports (a hill climb from the default: neighbours are tried while
    /// they are faster), keeps the fastest where it beats the default heuristic by more than 3%
    /// (noise), and records the choice in the kernel library ([`Kernels::set_row_block`]), so every
    /// later plan of any engine sharing the library uses it. A stride-1 conv3d also tries its
    /// Winograd forms ([`crate::kernels::winograd`], row block 0, and [`crate::kernels::winograd_split`]).
    /// The outputs are the same either way
    /// (each output's sum runs in the same order) except where the Winograd form is chosen, which
    /// rounds differently (well under the fixtures' 1e-3 px); only the time changes.
    pub fn tune(&mut self, f: &Frame) -> Result<Vec<TuneRow>, ModelError> {
        use crate::kernels::{Io, TuneKey};
        let key = (f.height, f.width, self.storage);
        self.tuned.insert(key, Vec::new()); // no recursion through the frame below
        self.infer(f)?;
        let gpu = self.gpu.clone();
        let plan = &self.plans[&key].plan;
        let buf = |t: usize| plan.tensor(t);
        let mut seen: Vec<(TuneKey, usize)> = Vec::new();
        let mut rows: Vec<TuneRow> = Vec::new();
        for op in &plan.graph.ops {
            let (l, input, out) = match op {
                Op::Conv3d { w, input, out, .. } | Op::Deconv3d { w, input, out, .. } => {
                    (*w, *input, *out)
                }
                _ => continue,
            };
            let ocb = self.weights.conv3d[topology::index(l)].ocb;
            let io = Io::of(&buf(input), &buf(out));
            let tk = match op {
                Op::Conv3d { s, .. } => conv3d::tune_key(s, ocb, io),
                Op::Deconv3d { s, .. } => deconv3d::tune_key(s, ocb, io),
                _ => unreachable!("matched above"),
            };
            let label = format!("l{l}");
            if let Some(&(_, i)) = seen.iter().find(|(k, _)| *k == tk) {
                rows[i].layers.push_str(&format!("+{label}"));
                continue;
            }
            let default_xb = tk.default_row_block();
            // hill climb from the default over the candidates (each compiles a pipeline, and the
            // small row blocks of the big layers take seconds): step to a neighbour while it is faster
            let cands = tk.candidates();
            let mut tried: Vec<(u32, f64)> = Vec::new();
            let time = |xb: u32, tried: &mut Vec<(u32, f64)>| -> Result<f64, ModelError> {
                if let Some(&(_, t)) = tried.iter().find(|(x, _)| *x == xb) {
                    return Ok(t);
                }
                gpu.set_row_block(tk, Some(xb));
                let steps = super::super::plan::record_op(&gpu, op, &buf, &self.weights, None)?;
                let t = gpu.median_run(&steps, 2)? * 1e3;
                tried.push((xb, t));
                Ok(t)
            };
            // the climb runs over the direct form's row blocks from its default; the Winograd form,
            // where the layer has one, is timed on its own
            let wino: Vec<u32> = cands
                .iter()
                .copied()
                .filter(|&x| is_winograd_form(x))
                .collect();
            let cands: Vec<u32> = cands
                .into_iter()
                .filter(|&x| !is_winograd_form(x))
                .collect();
            let direct_xb = tk.direct_row_block();
            let climb = |tried: &mut Vec<(u32, f64)>| -> Result<(), ModelError> {
                for &form in &wino {
                    time(form, tried)?;
                }
                let mut at = cands.iter().position(|&x| x == direct_xb).unwrap_or(0);
                let mut t_at = time(cands[at], tried)?;
                for dir in [-1i64, 1] {
                    loop {
                        let next = at as i64 + dir;
                        if next < 0 || next >= cands.len() as i64 {
                            break;
                        }
                        let t = time(cands[next as usize], tried)?;
                        if t < t_at {
                            at = next as usize;
                            t_at = t;
                        } else {
                            break;
                        }
                    }
                }
                Ok(())
            };
            if let Err(e) = climb(&mut tried) {
                // leave this layer on its default, and the plans to be recorded again
                gpu.set_row_block(tk, None);
                self.retire(|_| true);
                return Err(e);
            }
            tried.sort_by_key(|t| t.0);
            let default_ms = tried
                .iter()
                .find(|(x, _)| *x == default_xb)
                .map_or(f64::INFINITY, |t| t.1);
            let (best_xb, best_ms) =
                tried
                    .iter()
                    .copied()
                    .fold((default_xb, default_ms), |b, t| {
                        if t.1 < 0.97 * b.1 {
                            t
                        } else {
                            b
                        }
                    });
            gpu.set_row_block(tk, (best_xb != default_xb).then_some(best_xb));
            seen.push((tk, rows.len()));
            rows.push(TuneRow {
                layers: label,
                default_xb,
                default_ms,
                best_xb,
                best_ms,
                tried,
            });
        }
        // later frames re-record with the tuned blocks (plans with a frame in flight once it is collected)
        self.retire(|_| true);
        self.tuned.insert(key, rows.clone());
        Ok(rows)
    }
}
