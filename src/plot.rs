//! SVG figures: stacked panels of line series sharing one x axis, linear or logarithmic — the
//! time histories of the paper's Figs. 10 and 13 (θ, e, M) and the Bode diagrams of Figs. 5 and 6
//! (magnitude and phase).
//!
//! Offline only (it allocates and writes files); never called from the real-time loop.

use std::path::Path;

use plotters::prelude::*;
use thiserror::Error;

/// Why a figure could not be written.
#[derive(Debug, Error)]
#[error("plot {path}: {message}")]
pub struct PlotError {
    /// The file being written.
    pub path: String,
    /// What went wrong.
    pub message: String,
}

/// The paper's colours: PID blue, PII½DD½_H red, PII½DD½_L green, set-point black; then more.
pub const PALETTE: [RGBColor; 7] = [
    RGBColor(0, 90, 200),
    RGBColor(210, 30, 30),
    RGBColor(30, 150, 50),
    RGBColor(0, 0, 0),
    RGBColor(230, 150, 0),
    RGBColor(140, 60, 170),
    RGBColor(0, 160, 170),
];

/// One curve.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// (x, y) points in order of x.
    pub points: Vec<(f64, f64)>,
    /// Index into [`PALETTE`] (wraps).
    pub color: usize,
    /// Dashed (the paper's DTS against the solid ET).
    pub dashed: bool,
}

/// One panel of a figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// The y-axis caption, with its unit.
    pub y_label: String,
    /// The curves.
    pub series: Vec<Series>,
}

/// A figure of stacked panels over one x axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Title at the top.
    pub title: String,
    /// The x-axis caption, with its unit.
    pub x_label: String,
    /// Logarithmic x axis (Bode diagrams).
    pub log_x: bool,
    /// Top to bottom.
    pub panels: Vec<Panel>,
}

fn bounds(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return None;
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else {
        lo.abs().max(1.0) * 0.05
    };
    Some((lo - pad, hi + pad))
}

impl Figure {
    /// Write the figure as an SVG file.
    pub fn write_svg(&self, path: &Path) -> Result<(), PlotError> {
        let fail = |m: String| PlotError {
            path: path.display().to_string(),
            message: m,
        };
        let points = || {
            self.panels
                .iter()
                .flat_map(|p| p.series.iter())
                .flat_map(|s| s.points.iter())
        };
        let (xlo, xhi) = if self.log_x {
            let (lo, hi) = points()
                .map(|p| p.0)
                .filter(|x| *x > 0.0)
                .fold((f64::INFINITY, 0.0f64), |(lo, hi), x| {
                    (lo.min(x), hi.max(x))
                });
            if lo >= hi {
                return Err(fail("a log axis needs positive x values".into()));
            }
            (lo, hi)
        } else {
            let (lo, hi) = points()
                .map(|p| p.0)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                    (lo.min(x), hi.max(x))
                });
            if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
                return Err(fail("nothing to plot".into()));
            }
            (lo, hi)
        };
        let height = 60 + 300 * self.panels.len() as u32;
        let root = SVGBackend::new(path, (1000, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        let root = root
            .titled(&self.title, ("sans-serif", 22))
            .map_err(|e| fail(e.to_string()))?;
        let areas = root.split_evenly((self.panels.len(), 1));
        for (panel, area) in self.panels.iter().zip(areas.iter()) {
            let (ylo, yhi) = bounds(
                panel
                    .series
                    .iter()
                    .flat_map(|s| s.points.iter().map(|p| p.1)),
            )
            .unwrap_or((-1.0, 1.0));
            let mut builder = ChartBuilder::on(area);
            builder
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(70);
            macro_rules! draw {
                ($chart:expr) => {{
                    let mut chart = $chart;
                    chart
                        .configure_mesh()
                        .x_desc(&self.x_label)
                        .y_desc(&panel.y_label)
                        .label_style(("sans-serif", 14))
                        .draw()
                        .map_err(|e| fail(e.to_string()))?;
                    for s in &panel.series {
                        let color = PALETTE[s.color % PALETTE.len()];
                        let pts = s.points.iter().copied().filter(|p| {
                            p.0.is_finite() && p.1.is_finite() && (!self.log_x || p.0 > 0.0)
                        });
                        let style = color.stroke_width(2);
                        let anno = if s.dashed {
                            chart
                                .draw_series(DashedLineSeries::new(pts, 8, 5, style))
                                .map_err(|e| fail(e.to_string()))?
                        } else {
                            chart
                                .draw_series(LineSeries::new(pts, style))
                                .map_err(|e| fail(e.to_string()))?
                        };
                        let dashed = s.dashed;
                        anno.label(s.label.clone()).legend(move |(x, y)| {
                            // A dashed series shows as two dashes, a solid one as a line.
                            let style = color.stroke_width(2);
                            let (first, second) = if dashed {
                                (vec![(0, 0), (8, 0)], vec![(12, 0), (20, 0)])
                            } else {
                                (vec![(0, 0), (20, 0)], vec![])
                            };
                            EmptyElement::at((x, y))
                                + PathElement::new(first, style)
                                + PathElement::new(second, style)
                        });
                    }
                    chart
                        .configure_series_labels()
                        .background_style(WHITE.mix(0.85))
                        .border_style(BLACK)
                        .label_font(("sans-serif", 14))
                        .draw()
                        .map_err(|e| fail(e.to_string()))?;
                }};
            }
            if self.log_x {
                draw!(builder
                    .build_cartesian_2d((xlo..xhi).log_scale(), ylo..yhi)
                    .map_err(|e| fail(e.to_string()))?);
            } else {
                draw!(builder
                    .build_cartesian_2d(xlo..xhi, ylo..yhi)
                    .map_err(|e| fail(e.to_string()))?);
            }
        }
        root.present().map_err(|e| fail(e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_an_svg_with_every_legend_and_polyline() {
        let dir = std::env::temp_dir().join(format!("fracaxis-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.svg");
        let line = |label: &str, color, dashed| Series {
            label: label.into(),
            points: (1..50).map(|i| (i as f64, (i as f64).ln())).collect(),
            color,
            dashed,
        };
        let fig = Figure {
            title: "test".into(),
            x_label: "ω (rad/s)".into(),
            log_x: true,
            panels: vec![
                Panel {
                    y_label: "a".into(),
                    series: vec![line("one", 0, false), line("two", 1, true)],
                },
                Panel {
                    y_label: "b".into(),
                    series: vec![line("three", 2, false)],
                },
            ],
        };
        fig.write_svg(&path).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        for label in ["one", "two", "three", "ω (rad/s)"] {
            assert!(svg.contains(label), "{label} missing");
        }
        assert!(svg.matches("<polyline").count() >= 3);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn refuses_a_log_axis_without_positive_x() {
        let fig = Figure {
            title: "t".into(),
            x_label: "x".into(),
            log_x: true,
            panels: vec![Panel {
                y_label: "y".into(),
                series: vec![Series {
                    label: "s".into(),
                    points: vec![(-1.0, 0.0), (0.0, 1.0)],
                    color: 0,
                    dashed: false,
                }],
            }],
        };
        assert!(fig
            .write_svg(&std::env::temp_dir().join("never.svg"))
            .is_err());
    }
}
