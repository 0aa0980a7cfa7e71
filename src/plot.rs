//! SVG figures: stacked panels of line series sharing one x axis, linear or logarithmic — the
//! time histories of the paper's Figs. 10 and 13 (θ, e, M) and the Bode diagrams of Figs. 5 and 6
//! (magnitude and phase).
//!
//! The SVG is written directly (`svg.rs`): coordinates to 0.01 px so curves are smooth, decades
//! labelled 10ⁿ on log axes, no "−0" on linear ones, and every legend beside its panel, outside
//! the plotting area, so it never covers a curve. `sigma.rs` draws the σ-plane map of Fig. 3.
//!
//! Offline only (it allocates and writes files); never called from the real-time loop.

use std::path::Path;

use thiserror::Error;

pub mod sigma;
pub mod svg;

use svg::{rgb, text_width, Anchor, Axis, Rect, Svg};

/// A colour, (r, g, b).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RGBColor(pub u8, pub u8, pub u8);

impl RGBColor {
    fn css(self) -> String {
        rgb((self.0, self.1, self.2))
    }
}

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

/// A vertical mark across one panel at `x`, labelled above it (a corner frequency).
#[derive(Debug, Clone, PartialEq)]
pub struct Mark {
    /// Index of the panel, top first.
    pub panel: usize,
    /// Where, in x units.
    pub x: f64,
    /// Text above the panel.
    pub label: String,
    /// Index into [`PALETTE`] (wraps).
    pub color: usize,
}

/// Where each panel's plotting area and legend sit, px.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Whole figure.
    pub width: f64,
    /// Whole figure.
    pub height: f64,
    /// Per panel: the plotting area (curves are clipped to it) and the legend box, beside it.
    pub panels: Vec<(Rect, Rect)>,
}

const LEFT: f64 = 86.0;
const PLOT_W: f64 = 720.0;
const PLOT_H: f64 = 230.0;
const GAP: f64 = 18.0;
const RIGHT: f64 = 14.0;
const TITLE_H: f64 = 46.0;
const FONT: f64 = 13.0;
const ENTRY_H: f64 = 20.0;

pub(crate) fn bounds(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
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

/// The legend's width for these labels.
fn legend_width<'a>(labels: impl Iterator<Item = &'a str>) -> f64 {
    let widest = labels.map(|l| text_width(l, FONT)).fold(0.0, f64::max);
    (widest + 52.0).max(110.0)
}

fn write_file(path: &Path, text: &str) -> Result<(), PlotError> {
    std::fs::write(path, text).map_err(|e| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

impl Figure {
    /// A Bode diagram: magnitude (dB) over phase (deg) on a logarithmic ω axis.
    pub fn bode(title: impl Into<String>, magnitude: Vec<Series>, phase: Vec<Series>) -> Self {
        Self {
            title: title.into(),
            x_label: "ω (rad/s)".into(),
            log_x: true,
            panels: vec![
                Panel {
                    y_label: "magnitude (dB)".into(),
                    series: magnitude,
                },
                Panel {
                    y_label: "phase (deg)".into(),
                    series: phase,
                },
            ],
        }
    }

    /// A move's time history, as the paper's Figs. 10 and 13: θ, e and M over t.
    pub fn time_history(
        title: impl Into<String>,
        theta: Vec<Series>,
        error: Vec<Series>,
        torque: Vec<Series>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: "t (s)".into(),
            log_x: false,
            panels: vec![
                Panel {
                    y_label: "θ (rad)".into(),
                    series: theta,
                },
                Panel {
                    y_label: "e (rad)".into(),
                    series: error,
                },
                Panel {
                    y_label: "M (N·m)".into(),
                    series: torque,
                },
            ],
        }
    }

    /// Where the plotting areas and the legends go (marks need a band above their panel).
    pub fn layout(&self, marks: &[Mark]) -> Layout {
        let lw = legend_width(
            self.panels
                .iter()
                .flat_map(|p| p.series.iter().map(|s| s.label.as_str())),
        );
        let width = LEFT + PLOT_W + GAP + lw + RIGHT;
        let mut y = TITLE_H;
        let mut panels = Vec::new();
        for (i, p) in self.panels.iter().enumerate() {
            y += if marks.iter().any(|m| m.panel == i) {
                24.0
            } else {
                8.0
            };
            let plot = Rect {
                x: LEFT,
                y,
                w: PLOT_W,
                h: PLOT_H,
            };
            let legend = Rect {
                x: plot.right() + GAP,
                y,
                w: lw,
                h: 10.0 + ENTRY_H * p.series.len() as f64,
            };
            panels.push((plot, legend));
            y += PLOT_H + 30.0;
        }
        Layout {
            width,
            height: y + 26.0,
            panels,
        }
    }

    /// Write the figure as an SVG file.
    pub fn write_svg(&self, path: &Path) -> Result<(), PlotError> {
        self.write_svg_marked(path, &[])
    }

    /// Write the figure with vertical marks (e.g. corner frequencies) as an SVG file.
    pub fn write_svg_marked(&self, path: &Path, marks: &[Mark]) -> Result<(), PlotError> {
        let text = self.to_svg(marks).map_err(|message| PlotError {
            path: path.display().to_string(),
            message,
        })?;
        write_file(path, &text)
    }

    /// The SVG text.
    pub fn to_svg(&self, marks: &[Mark]) -> Result<String, String> {
        let points = || {
            self.panels
                .iter()
                .flat_map(|p| p.series.iter())
                .flat_map(|s| s.points.iter())
        };
        let xs = points()
            .map(|p| p.0)
            .filter(|x| x.is_finite() && (!self.log_x || *x > 0.0));
        let (xlo, xhi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        });
        if xlo.partial_cmp(&xhi) != Some(std::cmp::Ordering::Less) {
            return Err(if self.log_x {
                "a log axis needs positive x values".into()
            } else {
                "nothing to plot".into()
            });
        }
        let xa = Axis {
            lo: xlo,
            hi: xhi,
            log: self.log_x,
        };
        let layout = self.layout(marks);
        let mut svg = Svg::new(layout.width, layout.height);
        // The title shrinks to fit the width rather than run off it.
        let chars = self.title.chars().count().max(1) as f64;
        svg.text(
            (layout.width / 2.0, 28.0),
            &self.title,
            (0.95 * layout.width / (0.6 * chars)).min(17.0),
            Anchor::Middle,
            false,
            "title",
        );
        let last = self.panels.len().saturating_sub(1);
        for (i, (panel, (plot, legend))) in self.panels.iter().zip(&layout.panels).enumerate() {
            let (ylo, yhi) = bounds(
                panel
                    .series
                    .iter()
                    .flat_map(|s| s.points.iter().map(|p| p.1)),
            )
            .unwrap_or((-1.0, 1.0));
            let ya = Axis {
                lo: ylo,
                hi: yhi,
                log: false,
            };
            let px = |x: f64| plot.x + xa.frac(x) * plot.w;
            let py = |y: f64| plot.bottom() - ya.frac(y) * plot.h;
            svg.rect(*plot, "white", Some("rgb(90,90,90)"), Some("plot-area"));
            let (xmaj, xmin) = xa.ticks();
            for x in xmin {
                svg.line(
                    (px(x), plot.y),
                    (px(x), plot.bottom()),
                    "rgb(238,238,238)",
                    1.0,
                    None,
                );
            }
            for (x, label) in &xmaj {
                svg.line(
                    (px(*x), plot.y),
                    (px(*x), plot.bottom()),
                    "rgb(210,210,210)",
                    1.0,
                    None,
                );
                svg.text(
                    (px(*x), plot.bottom() + 17.0),
                    label,
                    FONT,
                    Anchor::Middle,
                    false,
                    "tick",
                );
            }
            for (y, label) in ya.ticks().0 {
                svg.line(
                    (plot.x, py(y)),
                    (plot.right(), py(y)),
                    "rgb(210,210,210)",
                    1.0,
                    None,
                );
                svg.text(
                    (plot.x - 6.0, py(y) + 4.5),
                    &label,
                    FONT,
                    Anchor::End,
                    false,
                    "tick",
                );
            }
            svg.text(
                (plot.x - 64.0, plot.y + plot.h / 2.0),
                &panel.y_label,
                14.0,
                Anchor::Middle,
                true,
                "axis-label",
            );
            if i == last {
                svg.text(
                    (plot.x + plot.w / 2.0, plot.bottom() + 38.0),
                    &self.x_label,
                    14.0,
                    Anchor::Middle,
                    false,
                    "axis-label",
                );
            }
            svg.clip_to(*plot);
            for m in marks.iter().filter(|m| m.panel == i) {
                let c = PALETTE[m.color % PALETTE.len()].css();
                svg.line(
                    (px(m.x), plot.y),
                    (px(m.x), plot.bottom()),
                    &c,
                    1.0,
                    Some("2 3"),
                );
            }
            for s in &panel.series {
                let pts: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .filter(|p| p.0.is_finite() && p.1.is_finite() && (!self.log_x || p.0 > 0.0))
                    .map(|&(x, y)| (px(x), py(y)))
                    .collect();
                let c = PALETTE[s.color % PALETTE.len()].css();
                svg.polyline(&pts, &c, 2.0, s.dashed.then_some("8 5"));
            }
            svg.end_group();
            for m in marks.iter().filter(|m| m.panel == i) {
                let c = PALETTE[m.color % PALETTE.len()].css();
                svg.raw(&format!(
                    "<text class=\"mark\" x=\"{}\" y=\"{}\" font-size=\"12\" text-anchor=\"middle\" fill=\"{c}\">{}</text>",
                    svg::n(px(m.x)),
                    svg::n(plot.y - 6.0),
                    svg::esc(&m.label)
                ));
            }
            if !panel.series.is_empty() {
                svg.rect(*legend, "white", Some("rgb(90,90,90)"), Some("legend"));
                for (k, s) in panel.series.iter().enumerate() {
                    let y = legend.y + 15.0 + ENTRY_H * k as f64;
                    let c = PALETTE[s.color % PALETTE.len()].css();
                    svg.line(
                        (legend.x + 8.0, y),
                        (legend.x + 36.0, y),
                        &c,
                        2.0,
                        s.dashed.then_some("8 5"),
                    );
                    svg.text(
                        (legend.x + 42.0, y + 4.5),
                        &s.label,
                        FONT,
                        Anchor::Start,
                        false,
                        "legend-label",
                    );
                }
            }
        }
        Ok(svg.finish())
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
        // Smooth: the curves' coordinates are not whole pixels.
        let fractional = svg
            .split("points=\"")
            .skip(1)
            .flat_map(|p| p.split('"').next().unwrap_or("").split([' ', ',']))
            .filter(|v| v.contains('.'))
            .count();
        assert!(fractional > 100, "{fractional} fractional coordinates");
        // Decades as 10ⁿ.
        assert!(svg.contains(">10⁰<") && svg.contains(">10¹<"));
        // Legends beside their panels, clear of the plotting areas.
        let layout = fig.layout(&[]);
        for (plot, legend) in &layout.panels {
            for (other, _) in &layout.panels {
                assert!(!legend.overlaps(other), "{legend:?} over {other:?}");
            }
            assert!(legend.x >= plot.right() && legend.right() <= layout.width);
        }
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
