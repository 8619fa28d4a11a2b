//! The table `ccvnorm eval` prints: plain bad-N beside the authors' err_Npx, each named as computed.

use ccvnorm::metrics::FrameMetrics;

fn pct(v: Option<f64>) -> String {
    v.map(|x| format!("{:.2}", 100.0 * x)).unwrap_or("-".into())
}

fn num(v: Option<f64>, prec: usize) -> String {
    v.map(|x| format!("{x:.prec$}")).unwrap_or("-".into())
}

pub fn print_table(rows: &[FrameMetrics], mean: &FrameMetrics) {
    let depth = rows.iter().any(|r| r.rmse_mm.is_some());
    let agree = rows.iter().any(|r| r.input_px.is_some());
    let width = rows
        .iter()
        .map(|r| r.frame.len())
        .max()
        .unwrap_or(5)
        .max(5)
        .max(format!("mean ({})", mean.frames).len());
    println!(
        "bad-N: |e| > N px (plain); err_Npx: |e| >= N px and >= 5% of the ground truth (the authors'); \
         D1: KITTI's |e| > 3 px and > 5%"
    );
    let mut head = format!(
        "{:<width$} {:>9} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>7} {:>8} {:>8}",
        "frame",
        "scored px",
        "bad-1 %",
        "bad-2 %",
        "bad-3 %",
        "err_1px%",
        "err_2px%",
        "err_3px%",
        "D1 %",
        "RMSE px",
        "MAE px"
    );
    if depth {
        head += &format!(
            " {:>9} {:>9} {:>8} {:>8} {:>7}",
            "RMSE mm", "MAE mm", "iRMSE", "iMAE", "MRE"
        );
    }
    if agree {
        head += &format!(
            " {:>9} {:>11} {:>10}",
            "input px", "in bad-3 %", "in MAE px"
        );
    }
    println!("{head}");
    println!("{}", "-".repeat(head.len()));
    let line = |r: &FrameMetrics| {
        let mut s = format!(
            "{:<width$} {:>9} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>7} {:>8} {:>8}",
            r.frame,
            r.disp_valid_px.map(|n| n.to_string()).unwrap_or("-".into()),
            pct(r.bad_1px),
            pct(r.bad_2px),
            pct(r.bad_3px),
            pct(r.err_1px),
            pct(r.err_2px),
            pct(r.err_3px),
            pct(r.d1),
            num(r.rmse_px, 3),
            num(r.mae_px, 3)
        );
        if depth {
            s += &format!(
                " {:>9} {:>9} {:>8} {:>8} {:>7}",
                num(r.rmse_mm, 1),
                num(r.mae_mm, 1),
                num(r.irmse_1km, 3),
                num(r.imae_1km, 3),
                num(r.mre, 4)
            );
        }
        if agree {
            s += &format!(
                " {:>9} {:>11} {:>10}",
                r.input_px.map(|n| n.to_string()).unwrap_or("-".into()),
                pct(r.input_bad_3px),
                num(r.input_mae_px, 3)
            );
        }
        s
    };
    for r in rows {
        println!("{}", line(r));
    }
    println!("{}", "-".repeat(head.len()));
    let mut m = mean.clone();
    m.frame = format!("mean ({})", mean.frames);
    println!("{}", line(&m));
}
