//! `--scale` for one frame: a fixed number, or `auto` ([`ccvnorm::resample::auto_scale`]) from the
//! frame's LiDAR or a first pass, lowered to what the device can hold.

use anyhow::Result;
use ccvnorm::io::DispMap;
use ccvnorm::model::Engine;
use ccvnorm::resample;

use super::common::StereoInput;

/// What [`choose_scale`] decided: how (for `auto`), and the first pass at scale 1 when it
/// made one and the scale stayed 1.
pub struct ScaleChoice {
    pub note: Option<String>,
    pub first: Option<(DispMap, Vec<f32>)>,
}

/// For a frame at a fixed scale: a note when the left LiDAR's 99th percentile lies beyond what the
/// model reaches at `input.scale` (`maxdisp` px of the size it runs at), naming what `auto` would
/// choose instead. `infer` says it; `eval` says the same of the ground truth.
pub fn lidar_beyond_reach(input: &StereoInput, maxdisp: usize, max_scale: f64) -> Option<String> {
    let s = input.scale;
    let t = input
        .lidar_high_disparity()
        .filter(|&t| t as f64 * s > maxdisp as f64)?;
    Some(format!(
        "the left LiDAR's 99th percentile, {t:.1} px, lies beyond what the model reaches at \
         --scale {s} ({:.0} px): pixels beyond it cannot come out right; --scale auto would run \
         this frame at {}",
        maxdisp as f64 / s,
        resample::auto_scale(t, maxdisp, max_scale)
    ))
}

/// Sets [`StereoInput::scale`] for `--scale` (`arg`): a fixed number as it is; `auto`
/// ([`resample::auto_scale`], at most `max_scale`) from the 99th percentile of the left LiDAR's
/// disparities for a model that takes LiDAR, else from that of a first pass at scale 1 (returned,
/// to be used as it is when the scale stays 1; its output ends at the range, so for such a model
/// `auto` never shrinks). A frame whose plan would not fit the device's memory budget is enlarged
/// less, in steps of 0.25, and, once at 1, shrunk in steps of 0.05 (to [`resample::AUTO_MIN_SCALE`]).
/// The note says what was chosen and why (`None` for a fixed scale).
pub fn choose_scale(
    input: &mut StereoInput,
    arg: resample::ScaleArg,
    max_scale: f64,
    engine: &mut Engine,
) -> Result<ScaleChoice> {
    let maxdisp = engine.spec.maxdisp;
    if let resample::ScaleArg::Fixed(s) = arg {
        input.scale = s;
        return Ok(ScaleChoice {
            note: None,
            first: None,
        });
    }
    let lidar = engine.spec.variant.uses_lidar();
    let (top, from, first) = if lidar {
        (
            input.lidar_high_disparity(),
            "the left LiDAR's points",
            None,
        )
    } else {
        input.scale = 1.0;
        let out = input.run_output(engine)?;
        let top = resample::high_disparity(&out.0.data);
        (top, "a first pass at scale 1", Some(out))
    };
    let Some(top) = top else {
        input.scale = 1.0;
        return Ok(ScaleChoice {
            note: Some(format!("auto: 1 ({from}: no valid disparity)")),
            first,
        });
    };
    let first_choice = resample::auto_scale(top, maxdisp, max_scale);
    let mut s = first_choice;
    let mut why = String::new();
    let hint = if engine.storage() == ccvnorm::model::Storage::F32 {
        " (--storage f16 halves the activations)"
    } else {
        ""
    };
    loop {
        let (w, h) = resample::scaled_size(input.width(), input.height(), s);
        if engine.fits(h, w)? {
            break;
        }
        let step = if s > 1.0 { 0.25 } else { 0.05 };
        if s - step < resample::AUTO_MIN_SCALE - 1e-9 {
            // nothing fits: run what the rule asked for, and let the engine say what it needs
            why = format!(
                "; no scale down to {} fits the device's memory",
                resample::AUTO_MIN_SCALE
            );
            s = first_choice;
            break;
        }
        why = format!(
            ", lowered from {first_choice}: at {s} the model would run at {w}x{h}, which would not \
             fit the device's memory{hint}"
        );
        // in whole steps from 1 (0.05 steps drift in binary)
        s = ((s - step) * 20.0).round() / 20.0;
    }
    input.scale = s;
    let (w, h) = input.model_size();
    Ok(ScaleChoice {
        note: Some(format!(
            "auto: {s} (99th percentile of {from}: {top:.1} px, the model's range {maxdisp} px{why}); \
             the model runs at {w}x{h}"
        )),
        first: first.filter(|_| s == 1.0),
    })
}
