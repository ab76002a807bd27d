//! Recall@N plots (the paper's Fig. 4): one PNG per evaluation set, one curve per method,
//! solid for recorded queries and dashed for randomly rotated ones.
//!
//! Pure Rust: plotters draws into an RGB buffer with its `ab_glyph` text renderer and the
//! bundled DejaVu Sans font (no system fonts or freetype), and `png` encodes it.

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::error::{Result, RetrievalError};
use crate::report::EvaluationReport;
use crate::rotation::QueryRotation;

/// Plot size in pixels.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlotConfig {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl Default for PlotConfig {
    fn default() -> Self {
        Self {
            width: 900,
            height: 600,
        }
    }
}

pub(crate) const FONT: &str = "sans-serif";

pub(crate) fn plot_err(e: impl std::fmt::Display) -> RetrievalError {
    RetrievalError::Plot(e.to_string())
}

/// Recall@N (N = 1..=max_n) at `radius_m` for every method of `report`, as PNG bytes.
pub fn recall_plot_png(
    report: &EvaluationReport,
    radius_m: f64,
    config: &PlotConfig,
) -> Result<Vec<u8>> {
    check_size(config)?;
    let curves: Vec<(String, QueryRotation, Vec<f64>)> = report
        .methods
        .iter()
        .filter_map(|m| {
            m.result
                .curves
                .iter()
                .find(|c| (c.radius_m - radius_m).abs() < 1e-3)
                .map(|c| (m.label(), m.rotation, c.recall.clone()))
        })
        .collect();
    if curves.is_empty() {
        return Err(RetrievalError::Report(format!(
            "set {}: no method has a Recall@N curve at {radius_m} m",
            report.set
        )));
    }
    register_font()?;

    let (w, h) = (config.width, config.height);
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let max_n = curves.iter().map(|c| c.2.len()).max().unwrap_or(1).max(2);
        let low = curves
            .iter()
            .flat_map(|c| c.2.iter().copied())
            .fold(1.0f64, f64::min);
        let y_min = ((low * 10.0).floor() / 10.0 - 0.05).clamp(0.0, 0.9);
        let title = format!(
            "{} {}: Recall@N, d = {} m",
            report.dataset, report.set, radius_m
        );
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 24))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(1f64..max_n as f64, y_min..1.0f64)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("N (number of top database candidates)")
            .y_desc("Recall@N")
            .x_labels(max_n.min(13))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.2}"))
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()
            .map_err(plot_err)?;

        let methods: Vec<&str> = report.methods.iter().map(|m| m.method.as_str()).collect();
        for (label, rotation, recall) in &curves {
            let method = label.split(" (").next().unwrap_or(label);
            let idx = methods.iter().position(|m| *m == method).unwrap_or(0);
            let colour = Palette99::pick(idx).to_rgba();
            let points: Vec<(f64, f64)> = recall
                .iter()
                .enumerate()
                .map(|(i, &r)| ((i + 1) as f64, r))
                .collect();
            let style = colour.stroke_width(3);
            let dashed = *rotation == QueryRotation::Random;
            let series = match rotation {
                QueryRotation::None => chart
                    .draw_series(LineSeries::new(points.clone(), style))
                    .map_err(plot_err)?,
                QueryRotation::Random => chart
                    .draw_series(DashedLineSeries::new(points.clone(), 10, 6, style))
                    .map_err(plot_err)?,
            };
            series.label(label.clone()).legend(move |(x, y)| {
                // Two segments (relative to the anchor): joined when solid, a gap when dashed.
                let (end, start) = if dashed { (9, 15) } else { (12, 12) };
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (end, 0)], style)
                    + PathElement::new(vec![(start, 0), (24, 0)], style)
            });
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(plot_err)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 16))
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    encode_rgb_png(&rgb, w, h)
}

/// PNG bytes of an RGB buffer.
pub(crate) fn encode_rgb_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>> {
    let mut png = Vec::new();
    let mut encoder = png::Encoder::new(&mut png, w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Balanced);
    encoder.set_filter(png::Filter::Adaptive);
    let mut writer = encoder.write_header().map_err(plot_err)?;
    writer.write_image_data(rgb).map_err(plot_err)?;
    writer.finish().map_err(plot_err)?;
    Ok(png)
}

/// Registers the bundled DejaVu Sans font under [`FONT`] (harmless when repeated).
pub(crate) fn register_font() -> Result<()> {
    plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
        .map_err(|_| RetrievalError::Plot("the bundled DejaVu Sans font did not parse".into()))
}

/// Errors for plots smaller than 200 × 150 pixels.
pub(crate) fn check_size(config: &PlotConfig) -> Result<()> {
    if config.width < 200 || config.height < 150 {
        return Err(RetrievalError::InvalidConfig {
            field: "width/height",
            reason: format!(
                "{} x {} is too small for a plot (min 200 x 150)",
                config.width, config.height
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recall::{RecallConfig, RecallCurve, RecallResult};

    fn report() -> EvaluationReport {
        let mut r = EvaluationReport::new("mulran", "Sejong", 100, 50, RecallConfig::default());
        for (method, rot, base) in [
            ("Ring key", QueryRotation::None, 0.5),
            ("ScanContext", QueryRotation::None, 0.85),
            ("ScanContext", QueryRotation::Random, 0.84),
        ] {
            let curve = |radius_m: f64| RecallCurve {
                radius_m,
                recall: (0..25).map(|i| (base + 0.02 * i as f64).min(1.0)).collect(),
            };
            let result = RecallResult {
                num_queries: 50,
                num_evaluated: 48,
                curves: vec![curve(5.0), curve(10.0)],
            };
            r.push(method, rot, result).unwrap();
        }
        r
    }

    #[test]
    fn draws_a_png_with_curves_and_text() {
        let png = recall_plot_png(&report(), 5.0, &PlotConfig::default()).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (900, 600));
        // Not blank: a good share of non-white pixels (axes, text, three curves).
        let inked = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
        assert!(inked > 5_000, "only {inked} inked pixels");
        // Two method colours present.
        let c0 = Palette99::pick(0).to_rgba();
        let c1 = Palette99::pick(1).to_rgba();
        for c in [c0, c1] {
            assert!(
                img.pixels().any(|p| p.0 == [c.0, c.1, c.2]),
                "colour {c:?} missing"
            );
        }
    }

    #[test]
    fn missing_radius_and_tiny_size_are_errors() {
        assert!(matches!(
            recall_plot_png(&report(), 7.0, &PlotConfig::default()),
            Err(RetrievalError::Report(_))
        ));
        let tiny = PlotConfig {
            width: 10,
            height: 10,
        };
        assert!(matches!(
            recall_plot_png(&report(), 5.0, &tiny),
            Err(RetrievalError::InvalidConfig { .. })
        ));
    }
}
