//! `gruppo plot`: training curves from one or more runs' metrics.jsonl, drawn into a PNG
//! (episode return and length, the losses and entropy, KL and learning rate, against env steps).
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{anyhow, Result};
use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::*;
use plotters_backend::DrawingErrorKind;
use plotters_bitmap::BitMapBackendError;

use crate::error::input_error;

/// The panels: metrics.jsonl field and title.
const PANELS: [(&str, &str); 8] = [
    ("episode_return_mean", "episode return"),
    ("episode_length_mean", "episode length"),
    ("policy_loss", "policy loss"),
    ("value_loss", "value loss"),
    ("entropy", "entropy"),
    ("approx_kl", "approx. KL"),
    ("lr", "learning rate"),
    ("explained_variance", "explained variance"),
];

const COLORS: [RGBColor; 6] = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];

/// One run's curves: its label and `(global_step, value)` points per panel.
struct Curves {
    label: String,
    panels: Vec<Vec<(f64, f64)>>,
}

fn read_curves(run: &Path, label: &str) -> Result<Curves> {
    let file = run.join("metrics.jsonl");
    let text = std::fs::read_to_string(&file)
        .map_err(|e| input_error(format!("{}: cannot read: {e}", file.display())))?;
    let mut panels = vec![Vec::new(); PANELS.len()];
    let last = text.lines().count();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let row: serde_json::Value = match serde_json::from_str(line) {
            Ok(row) => row,
            // A run that is still training may be halfway through writing its last line.
            Err(e) if i + 1 == last && !text.ends_with('\n') && e.is_eof() => {
                eprintln!(
                    "warning: {}:{}: incomplete last line (a run still writing?); skipped",
                    file.display(),
                    i + 1
                );
                continue;
            }
            Err(e) => {
                return Err(input_error(format!(
                    "{}:{}: not a JSON object: {e}",
                    file.display(),
                    i + 1
                )))
            }
        };
        let step = row["global_step"].as_f64().ok_or_else(|| {
            let got = match &row["global_step"] {
                serde_json::Value::Null => "missing".to_string(),
                other => other.to_string(),
            };
            input_error(format!(
                "{}:{}: key 'global_step' is {got}; expected a number",
                file.display(),
                i + 1
            ))
        })?;
        for (p, (key, _)) in panels.iter_mut().zip(PANELS) {
            // Fields are null where nothing was measured (no episode finished).
            if let Some(v) = row[key].as_f64().filter(|v| v.is_finite()) {
                p.push((step, v));
            }
        }
    }
    if panels[0].is_empty() && panels[2].is_empty() {
        return Err(input_error(format!("{}: holds no metrics", file.display())));
    }
    Ok(Curves {
        label: label.to_string(),
        panels,
    })
}

fn register_font() {
    static DONE: OnceLock<()> = OnceLock::new();
    DONE.get_or_init(|| {
        // The font is compiled in, so plots need no system fonts.
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .map_err(|_| ())
            .expect("the bundled DejaVu Sans is a valid font");
    });
}

/// Values past ±this are drawn at it: plotters' tick search never ends on an axis of
/// infinite width (a curve from -1e308 to 1e308), and a point far outside the axis
/// overflows its pixel arithmetic.
const AXIS_LIMIT: f64 = 1e300;

/// The point with both coordinates within ±[`AXIS_LIMIT`].
fn on_axes((x, y): (f64, f64)) -> (f64, f64) {
    (
        x.clamp(-AXIS_LIMIT, AXIS_LIMIT),
        y.clamp(-AXIS_LIMIT, AXIS_LIMIT),
    )
}

/// Range with a margin, never empty, within ±1.1 [`AXIS_LIMIT`].
fn padded(lo: f64, hi: f64) -> std::ops::Range<f64> {
    let (lo, hi) = (
        lo.clamp(-AXIS_LIMIT, AXIS_LIMIT),
        hi.clamp(-AXIS_LIMIT, AXIS_LIMIT),
    );
    let pad = if hi > lo {
        (hi - lo) * 0.05
    } else {
        lo.abs().max(1.0) * 0.05
    };
    (lo - pad)..(hi + pad)
}

/// Draws the curves of `runs` (labelled by their folder names) into `out` (PNG).
pub fn plot_runs(runs: &[PathBuf], out: &Path) -> Result<()> {
    if runs.is_empty() {
        return Err(input_error("plot: give at least one --run RUN_DIR"));
    }
    let curves = runs
        .iter()
        .map(|r| {
            let label = r
                .file_name()
                .map_or(r.display().to_string(), |n| n.to_string_lossy().to_string());
            read_curves(r, &label)
        })
        .collect::<Result<Vec<_>>>()?;
    crate::error::check_output_folder(out)?;
    register_font();
    let partial = crate::output::Partial::new(out);
    let root = BitMapBackend::new(partial.path(), (1200, 1200)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("{}: drawing the plot: {e}", out.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    for (p, (area, (_, title))) in root.split_evenly((4, 2)).iter().zip(PANELS).enumerate() {
        let points = curves.iter().flat_map(|c| c.panels[p].iter());
        let (x0, x1, y0, y1) = points.fold(
            (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ),
            |(a, b, c, d), &(x, y)| (a.min(x), b.max(x), c.min(y), d.max(y)),
        );
        if !x0.is_finite() {
            continue;
        }
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(padded(x0, x1), padded(y0, y1))
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("env steps")
            .light_line_style(WHITE)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .draw()
            .map_err(|e| err(&e))?;
        for (i, c) in curves.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(LineSeries::new(
                    c.panels[p].iter().copied().map(on_axes),
                    color.stroke_width(1),
                ))
                .map_err(|e| err(&e))?
                .label(c.label.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
        }
        if curves.len() > 1 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| match e {
        // plotters shows the file's I/O error only in its debug form.
        DrawingAreaErrorKind::BackendError(DrawingErrorKind::DrawingError(
            BitMapBackendError::ImageError(io),
        )) => anyhow!(
            "writing {}{}: {io}",
            out.display(),
            crate::error::full_disk_note(out)
        ),
        e => err(&e),
    })?;
    drop(root);
    partial.commit()
}
