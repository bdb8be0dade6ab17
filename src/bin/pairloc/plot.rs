//! Cumulative error curves per scene (the paper's supplementary figure):
//! the fraction of test images localized within each translation error, and
//! within each rotation error, side by side.

use pairloc::eval::Report;
use pairloc::{Error, Result};
use plotters::prelude::*;
use std::path::Path;

/// DejaVu Sans (free license, `assets/DejaVuSans.LICENSE`), bundled so that
/// plots have text on machines without fonts.
static FONT: &[u8] = include_bytes!("../../../assets/DejaVuSans.ttf");

/// The empirical distribution as a step curve from (0, 0).
fn cumulative(mut values: Vec<f64>) -> Vec<(f64, f64)> {
    values.sort_by(f64::total_cmp);
    let n = values.len() as f64;
    let mut points = vec![(0.0, 0.0)];
    for (i, v) in values.iter().enumerate() {
        points.push((*v, i as f64 / n));
        points.push((*v, (i + 1) as f64 / n));
    }
    points
}

/// Writes a PNG with translation (left) and rotation (right) curves.
pub fn cumulative_errors(report: &Report, path: &Path) -> Result<()> {
    let fail = |e: &dyn std::fmt::Display| Error::Invalid(format!("plot {}: {e}", path.display()));
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    let root = BitMapBackend::new(path, (1200, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let (left, right) = root.split_horizontally(600);
    let max_t = report.scenes.iter().flat_map(|s| s.errors.iter().map(|e| e.0)).fold(0.5f64, f64::max).min(5.0);
    let max_r = report.scenes.iter().flat_map(|s| s.errors.iter().map(|e| e.1)).fold(20.0f64, f64::max).min(90.0);
    for (area, label, max, pick) in [
        (&left, "translation error (m)", max_t, 0usize),
        (&right, "rotation error (deg)", max_r, 1usize),
    ] {
        let mut chart = ChartBuilder::on(area)
            .caption(format!("cumulative {label}"), ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..max, 0.0..1.0)
            .map_err(|e| fail(&e))?;
        chart.configure_mesh().x_desc(label).y_desc("fraction of images").draw().map_err(|e| fail(&e))?;
        for (i, scene) in report.scenes.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let values = scene.errors.iter().map(|e| if pick == 0 { e.0 } else { e.1 }).collect();
            let points = cumulative(values);
            chart
                .draw_series(LineSeries::new(points, color.stroke_width(2)))
                .map_err(|e| fail(&e))?
                .label(scene.scene.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(|e| fail(&e))?;
    }
    root.present().map_err(|e| fail(&e))
}
