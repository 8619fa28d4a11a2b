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

/// The next scale `auto` tries below `s` when `s` does not fit: steps of 0.25 down to 1, then of
/// 0.05 (whole multiples, so that no binary drift creeps in); `None` below [`resample::AUTO_MIN_SCALE`].
fn step_down(s: f64) -> Option<f64> {
    let step = if s > 1.0 { 0.25 } else { 0.05 };
    let next = ((s - step) * 20.0).round() / 20.0;
    (next >= resample::AUTO_MIN_SCALE - 1e-9).then_some(next)
}

/// The largest scale from `start` down ([`step_down`]) whose plan fits the device's memory budget,
/// or `None` when none down to [`resample::AUTO_MIN_SCALE`] does.
fn largest_fitting(input: &StereoInput, engine: &Engine, start: f64) -> Result<Option<f64>> {
    let mut s = start;
    loop {
        let (w, h) = resample::scaled_size(input.width(), input.height(), s);
        if engine.fits(h, w)? {
            return Ok(Some(s));
        }
        match step_down(s) {
            Some(next) => s = next,
            None => return Ok(None),
        }
    }
}

/// Sets [`StereoInput::scale`] for `--scale` (`arg`): a fixed number as it is; `auto`
/// ([`resample::auto_scale`], at most `max_scale`) from the 99th percentile of the left LiDAR's
/// disparities for a model that takes LiDAR, else from that of a first pass (returned, to be used as
/// it is when the scale stays that of the pass). The first pass runs at 1, or, when a frame at 1
/// would not fit the device, at the largest scale below that does (its output reaches beyond the
/// range then, so such a frame may also come out shrunk; at 1 it ends at the range, so `auto` never
/// shrinks a frame that fits). A frame whose plan would not fit the device's memory budget is
/// enlarged less, in steps of 0.25, and, once at 1, shrunk in steps of 0.05 (to
/// [`resample::AUTO_MIN_SCALE`]); where nothing fits, the rule's own choice is kept, so that the
/// engine's memory error is what the user sees. The note says what was chosen and why (`None` for a
/// fixed scale).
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
    let hint = if engine.storage() == ccvnorm::model::Storage::F32 {
        " (--storage f16 halves the activations)"
    } else {
        ""
    };
    let (top, from, first) = if lidar {
        (
            input.lidar_high_disparity(),
            "the left LiDAR's points".to_string(),
            None,
        )
    } else {
        // where nothing fits, the pass at 1 fails with the engine's own error
        let s0 = largest_fitting(input, engine, 1.0)?.unwrap_or(1.0);
        input.scale = s0;
        let out = input.run_output(engine)?;
        let top = resample::high_disparity(&out.0.data);
        let from = if s0 == 1.0 {
            "a first pass at scale 1".to_string()
        } else {
            let (w, h) = input.model_size();
            format!("a first pass at scale {s0} ({w}x{h}; at 1 the frame would not fit the device's memory)")
        };
        (top, from, Some((s0, out)))
    };
    let Some(top) = top else {
        input.scale = first.as_ref().map_or(1.0, |f| f.0);
        return Ok(ScaleChoice {
            note: Some(format!(
                "auto: {} ({from}: no valid disparity)",
                input.scale
            )),
            first: first.map(|f| f.1),
        });
    };
    let first_choice = resample::auto_scale(top, maxdisp, max_scale);
    let (s, why) = match largest_fitting(input, engine, first_choice)? {
        Some(s) if s == first_choice => (s, String::new()),
        Some(s) => {
            let (w, h) = resample::scaled_size(input.width(), input.height(), first_choice);
            (
                s,
                format!(
                    ", lowered from {first_choice}: at {first_choice} the model would run at \
                     {w}x{h}, which would not fit the device's memory{hint}"
                ),
            )
        }
        None => (
            first_choice,
            format!(
                "; no scale down to {} fits the device's memory",
                resample::AUTO_MIN_SCALE
            ),
        ),
    };
    input.scale = s;
    let (w, h) = input.model_size();
    Ok(ScaleChoice {
        note: Some(format!(
            "auto: {s} (99th percentile of {from}: {top:.1} px, the model's range {maxdisp} px{why}); \
             the model runs at {w}x{h}"
        )),
        first: first.filter(|f| f.0 == s).map(|f| f.1),
    })
}
