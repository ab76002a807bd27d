//! Map plots: a map trajectory as a line and query positions as dots coloured by class
//! (e.g. top-1 hit / miss, or an error band), with a legend that counts each class.

use plotters::prelude::*;

use crate::error::{Result, RetrievalError};
use crate::plot::{check_size, encode_rgb_png, plot_err, register_font, PlotConfig, FONT};

/// One query dot: its planar position and its class (an index into the legend).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryPoint {
    /// Position in the dataset frame, metres.
    pub xy: [f64; 2],
    /// Index into the classes of [`trajectory_plot_png`].
    pub class: usize,
}

/// The map trajectory (`map`, in order, a grey line) and the `points`, each drawn in the
/// colour of its class (`classes`: legend label and RGB), as PNG bytes. Axes are metres
/// from the lower-left corner of everything drawn, with equal scales.
pub fn trajectory_plot_png(
    title: &str,
    map: &[[f64; 2]],
    points: &[TrajectoryPoint],
    classes: &[(&str, [u8; 3])],
    config: &PlotConfig,
) -> Result<Vec<u8>> {
    check_size(config)?;
    if let Some(p) = points.iter().find(|p| p.class >= classes.len()) {
        return Err(RetrievalError::Report(format!(
            "trajectory plot: class {} of {} classes",
            p.class,
            classes.len()
        )));
    }
    let all: Vec<[f64; 2]> = map
        .iter()
        .copied()
        .chain(points.iter().map(|p| p.xy))
        .filter(|p| p[0].is_finite() && p[1].is_finite())
        .collect();
    if all.is_empty() {
        return Err(RetrievalError::Report(
            "trajectory plot: no finite position to draw".into(),
        ));
    }
    let min = |i: usize| all.iter().map(|p| p[i]).fold(f64::INFINITY, f64::min);
    let max = |i: usize| all.iter().map(|p| p[i]).fold(f64::NEG_INFINITY, f64::max);
    let (x0, y0) = (min(0), min(1));
    // Equal scales: the larger extent sets both, with a 5 % margin.
    let (w, h) = (config.width, config.height);
    let plot_w = f64::from(w.saturating_sub(90)).max(1.0);
    let plot_h = f64::from(h.saturating_sub(90)).max(1.0);
    let metres_per_px = ((max(0) - x0) / plot_w)
        .max((max(1) - y0) / plot_h)
        .max(1e-3)
        * 1.05;
    let (xr, yr) = (plot_w * metres_per_px, plot_h * metres_per_px);
    register_font()?;
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 20))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(54)
            .build_cartesian_2d(-0.025 * xr..0.975 * xr, -0.025 * yr..0.975 * yr)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("m")
            .y_desc("m")
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(plot_err)?;
        let local = |p: [f64; 2]| (p[0] - x0, p[1] - y0);
        chart
            .draw_series(LineSeries::new(
                map.iter().map(|&p| local(p)),
                RGBColor(110, 110, 110).stroke_width(2),
            ))
            .map_err(plot_err)?
            .label(format!("map ({} scans)", map.len()))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RGBColor(110, 110, 110)));
        for (k, (name, c)) in classes.iter().enumerate() {
            let colour = RGBColor(c[0], c[1], c[2]);
            let n = points.iter().filter(|p| p.class == k).count();
            chart
                .draw_series(
                    points
                        .iter()
                        .filter(|p| p.class == k)
                        .map(|p| Circle::new(local(p.xy), 3, colour.filled())),
                )
                .map_err(plot_err)?
                .label(format!("{name} ({n})"))
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, colour.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 14))
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    encode_rgb_png(&rgb, w, h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_the_map_line_and_coloured_queries() {
        let map: Vec<[f64; 2]> = (0..200).map(|i| [i as f64, 0.5 * i as f64]).collect();
        let points: Vec<TrajectoryPoint> = (0..100)
            .map(|i| TrajectoryPoint {
                xy: [2.0 * i as f64, i as f64 + 3.0],
                class: usize::from(i % 4 == 0),
            })
            .collect();
        let classes = [("hit", [0, 200, 0]), ("miss", [220, 0, 0])];
        let png =
            trajectory_plot_png("t", &map, &points, &classes, &PlotConfig::default()).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (900, 600));
        let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
        // Both classes drawn, misses (a quarter) less than hits.
        let (hit, miss) = (count([0, 200, 0]), count([220, 0, 0]));
        assert!(hit > 500 && miss > 100 && miss < hit, "{hit} {miss}");
        assert!(count([110, 110, 110]) > 300);
        // A class outside the legend is refused.
        let bad = [TrajectoryPoint {
            xy: [0.0, 0.0],
            class: 2,
        }];
        assert!(trajectory_plot_png("t", &map, &bad, &classes, &PlotConfig::default()).is_err());
    }
}
