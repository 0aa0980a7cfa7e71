//! SVG figures: stacked panels of line series sharing one x axis, linear or logarithmic — the
//! time histories of the paper's Figs. 10 and 13 (θ, e, M) and the Bode diagrams of Figs. 5 and 6
//! (magnitude and phase).
//!
//! The SVG is written directly (`svg.rs`): coordinates to 0.01 px so curves are smooth, decades
//! labelled 10ⁿ on log axes, no "−0" on linear ones, and every legend beside its panel, outside
//! the plotting area, so it never covers a curve. Curves that coincide on screen (the paper's Fig. 5:
//! the phases of C_H and C_L are one curve) are drawn dashed over a widened first one and named so in
//! the legend; a [`Decor`] adds vertical marks (labels that would collide take rows), labelled
//! points, notes under the title and per-series strokes. `sigma.rs` draws the σ-plane map of Fig. 3.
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

/// A labelled point inside a panel (a minimum, an operating point): a ringed dot with its text
/// beside it.
#[derive(Debug, Clone, PartialEq)]
pub struct PointMark {
    /// Index of the panel, top first.
    pub panel: usize,
    /// Where, in data units.
    pub x: f64,
    /// Where, in data units.
    pub y: f64,
    /// The text beside the dot.
    pub label: String,
    /// Index into [`PALETTE`] (wraps).
    pub color: usize,
    /// Which side of the dot the text goes.
    pub side: Side,
}

/// Where a [`PointMark`]'s text sits against its dot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// Centred above.
    Above,
    /// Centred below.
    Below,
    /// To the right.
    Right,
    /// To the left.
    Left,
}

/// How one series is stroked when the default (2 px, solid or dashed) will not do: an asymptote
/// drawn over the exact curve it approximates, say.
#[derive(Debug, Clone, PartialEq)]
pub struct SeriesStyle {
    /// Index of the panel, top first.
    pub panel: usize,
    /// Index of the series in its panel.
    pub series: usize,
    /// Stroke width, px.
    pub width: f64,
    /// SVG dash pattern ("8 5"), or none for a solid line.
    pub dash: Option<String>,
    /// Stroke opacity, 0 to 1: a wide line under others can let them show through.
    pub opacity: f64,
}

/// What a figure carries besides its curves: vertical marks, labelled points, notes under the
/// title and stroke styles.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Decor {
    /// Vertical marks across a panel, labelled above it; labels that would collide take rows.
    pub marks: Vec<Mark>,
    /// Labelled points.
    pub points: Vec<PointMark>,
    /// Lines of text under the title (what the figure shows beyond what was asked, say).
    pub notes: Vec<String>,
    /// Styles that replace the default stroke of a series.
    pub styles: Vec<SeriesStyle>,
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
const TITLE_LINE: f64 = 21.0;
const NOTE_LINE: f64 = 16.0;
const TITLE_FONT: f64 = 17.0;
const TITLE_FONT_MIN: f64 = 14.0;
const FONT: f64 = 13.0;
const MARK_FONT: f64 = 12.0;
const MARK_ROW: f64 = 16.0;
const ENTRY_H: f64 = 20.0;
/// Two curves closer than this everywhere, px, are one line to the eye: the later is drawn
/// dashed over a wider earlier one, and its legend says so.
const COINCIDENT_PX: f64 = 1.0;
const WIDE: f64 = 5.0;
const DASH_OVER: &str = "7 5";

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

/// A title in one line if it fits at a readable size, else split in two at the separator
/// (": ", "; ", ", ") nearest its middle; with the font size that fits `width`.
fn title_lines(title: &str, width: f64) -> (Vec<String>, f64) {
    let fit = |s: &str| (0.95 * width / (0.6 * s.chars().count().max(1) as f64)).min(TITLE_FONT);
    if fit(title) >= TITLE_FONT_MIN {
        return (vec![title.to_string()], fit(title));
    }
    // The separator nearest the middle, a comma counting as ten characters farther than ": "/"; ",
    // a space as twenty, and any inside parentheses as forty more.
    let mid = title.len() / 2;
    let depth =
        |i: usize| title[..i].matches('(').count() as i64 - title[..i].matches(')').count() as i64;
    let split = [(": ", 0), ("; ", 0), (", ", 10), (" ", 20)]
        .iter()
        .flat_map(|&(sep, penalty)| {
            title
                .match_indices(sep)
                .map(move |(i, _)| (i + sep.len(), penalty))
        })
        .min_by_key(|&(i, penalty)| i.abs_diff(mid) + penalty + if depth(i) > 0 { 40 } else { 0 })
        .map(|(i, _)| i)
        .filter(|i| *i > 0 && *i < title.len());
    match split {
        Some(i) => {
            let (a, b) = (title[..i].trim_end().to_string(), title[i..].to_string());
            let size = fit(&a).min(fit(&b));
            (vec![a, b], size)
        }
        None => (vec![title.to_string()], fit(title)),
    }
}

/// Per series: its pixel-free description of how to draw it.
#[derive(Debug, Clone)]
struct Stroke {
    width: f64,
    dash: Option<String>,
    opacity: f64,
    label: String,
}

/// Everything about a figure that depends on its data but not on where it sits.
struct Prepared {
    xa: Axis,
    yas: Vec<Axis>,
    strokes: Vec<Vec<Stroke>>,
    /// Per mark (in `Decor::marks` order): its label row, 0 nearest the panel.
    mark_rows: Vec<usize>,
    title: (Vec<String>, f64),
    layout: Layout,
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

    fn x_axis(&self) -> Result<Axis, String> {
        let xs = self
            .panels
            .iter()
            .flat_map(|p| p.series.iter())
            .flat_map(|s| s.points.iter())
            .map(|p| p.0)
            .filter(|x| x.is_finite() && (!self.log_x || *x > 0.0));
        let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        });
        if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
            return Err(if self.log_x {
                "a log axis needs positive x values".into()
            } else {
                "nothing to plot".into()
            });
        }
        Ok(Axis {
            lo,
            hi,
            log: self.log_x,
        })
    }

    /// The strokes of one panel: the decor's styles, then curves that coincide on screen with an
    /// earlier one drawn dashed over it (the earlier widened) and named so in the legend.
    fn strokes(&self, i: usize, panel: &Panel, ya: &Axis, decor: &Decor) -> Vec<Stroke> {
        let mut strokes: Vec<Stroke> = panel
            .series
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let style = decor.styles.iter().find(|t| t.panel == i && t.series == k);
                Stroke {
                    width: style.map_or(2.0, |t| t.width),
                    dash: style
                        .map_or_else(|| s.dashed.then(|| "8 5".to_string()), |t| t.dash.clone()),
                    opacity: style.map_or(1.0, |t| t.opacity.clamp(0.0, 1.0)),
                    label: s.label.clone(),
                }
            })
            .collect();
        let styled = |k: usize| decor.styles.iter().any(|t| t.panel == i && t.series == k);
        for j in 1..panel.series.len() {
            if styled(j) {
                continue;
            }
            let under = (0..j).find(|&k| coincide(&panel.series[k], &panel.series[j], ya));
            if let Some(k) = under {
                if !styled(k) && strokes[k].dash.is_none() {
                    strokes[k].width = strokes[k].width.max(WIDE);
                }
                strokes[j].dash = Some(DASH_OVER.into());
                strokes[j].label = format!(
                    "{} (same curve as {})",
                    panel.series[j].label, panel.series[k].label
                );
            }
        }
        strokes
    }

    fn prepare(&self, decor: &Decor) -> Result<Prepared, String> {
        let xa = self.x_axis()?;
        let yas: Vec<Axis> = self
            .panels
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let ys = p.series.iter().flat_map(|s| s.points.iter().map(|q| q.1));
                let ps = decor.points.iter().filter(|q| q.panel == i).map(|q| q.y);
                let (lo, hi) = bounds(ys.chain(ps)).unwrap_or((-1.0, 1.0));
                Axis { lo, hi, log: false }
            })
            .collect();
        let strokes: Vec<Vec<Stroke>> = self
            .panels
            .iter()
            .zip(&yas)
            .enumerate()
            .map(|(i, (p, ya))| self.strokes(i, p, ya, decor))
            .collect();
        // Mark labels, left to right per panel: each takes the lowest row where it clears the
        // label before it.
        let mut mark_rows = vec![0; decor.marks.len()];
        let mut rows = vec![0; self.panels.len()];
        for (i, n) in rows.iter_mut().enumerate() {
            let mut order: Vec<usize> = (0..decor.marks.len())
                .filter(|&m| decor.marks[m].panel == i)
                .collect();
            order.sort_by(|&a, &b| decor.marks[a].x.total_cmp(&decor.marks[b].x));
            let mut right_edges: Vec<f64> = Vec::new();
            for m in order {
                let x = xa.frac(decor.marks[m].x) * PLOT_W;
                let half = text_width(&decor.marks[m].label, MARK_FONT) / 2.0;
                let row = right_edges
                    .iter()
                    .position(|&r| r + 4.0 <= x - half)
                    .unwrap_or(right_edges.len());
                if row == right_edges.len() {
                    right_edges.push(x + half);
                } else {
                    right_edges[row] = x + half;
                }
                mark_rows[m] = row;
            }
            *n = right_edges.len();
        }
        let lw = legend_width(strokes.iter().flatten().map(|s| s.label.as_str()));
        let width = LEFT + PLOT_W + GAP + lw + RIGHT;
        let title = title_lines(&self.title, width);
        let mut y = TITLE_H
            + TITLE_LINE * (title.0.len() - 1) as f64
            + NOTE_LINE * decor.notes.len() as f64;
        let mut panels = Vec::new();
        for (i, p) in self.panels.iter().enumerate() {
            y += if rows[i] > 0 {
                8.0 + MARK_ROW * rows[i] as f64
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
        Ok(Prepared {
            xa,
            yas,
            strokes,
            mark_rows,
            title,
            layout: Layout {
                width,
                height: y + 26.0,
                panels,
            },
        })
    }

    /// Where the plotting areas and the legends go (marks need a band above their panel, notes a
    /// line each under the title).
    pub fn layout(&self, decor: &Decor) -> Result<Layout, String> {
        self.prepare(decor).map(|p| p.layout)
    }

    /// Write the figure as an SVG file.
    pub fn write_svg(&self, path: &Path) -> Result<(), PlotError> {
        self.write_svg_decorated(path, &Decor::default())
    }

    /// Write the figure with its marks, points, notes and styles as an SVG file.
    pub fn write_svg_decorated(&self, path: &Path, decor: &Decor) -> Result<(), PlotError> {
        let text = self.to_svg(decor).map_err(|message| PlotError {
            path: path.display().to_string(),
            message,
        })?;
        write_file(path, &text)
    }

    /// The SVG text.
    pub fn to_svg(&self, decor: &Decor) -> Result<String, String> {
        let Prepared {
            xa,
            yas,
            strokes,
            mark_rows,
            title,
            layout,
            ..
        } = self.prepare(decor)?;
        let mut svg = Svg::new(layout.width, layout.height);
        let (lines, size) = title;
        for (k, line) in lines.iter().enumerate() {
            svg.text(
                (layout.width / 2.0, 28.0 + TITLE_LINE * k as f64),
                line,
                size,
                Anchor::Middle,
                false,
                "title",
            );
        }
        let notes_y = 28.0 + TITLE_LINE * (lines.len() - 1) as f64 + NOTE_LINE;
        for (k, note) in decor.notes.iter().enumerate() {
            svg.text(
                (layout.width / 2.0, notes_y + NOTE_LINE * k as f64),
                note,
                MARK_FONT,
                Anchor::Middle,
                false,
                "note",
            );
        }
        let last = self.panels.len().saturating_sub(1);
        for (i, (panel, (plot, legend))) in self.panels.iter().zip(&layout.panels).enumerate() {
            let ya = yas[i];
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
            for m in decor.marks.iter().filter(|m| m.panel == i) {
                let c = PALETTE[m.color % PALETTE.len()].css();
                svg.line(
                    (px(m.x), plot.y),
                    (px(m.x), plot.bottom()),
                    &c,
                    1.0,
                    Some("2 3"),
                );
            }
            for (s, st) in panel.series.iter().zip(&strokes[i]) {
                let pts: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .filter(|p| p.0.is_finite() && p.1.is_finite() && (!self.log_x || p.0 > 0.0))
                    .map(|&(x, y)| (px(x), py(y)))
                    .collect();
                let c = PALETTE[s.color % PALETTE.len()].css();
                svg.polyline(&pts, &c, st.width, st.dash.as_deref(), st.opacity);
            }
            svg.end_group();
            for (m, row) in decor.marks.iter().zip(&mark_rows) {
                if m.panel != i {
                    continue;
                }
                let c = PALETTE[m.color % PALETTE.len()].css();
                let y = plot.y - 6.0 - MARK_ROW * *row as f64;
                svg.raw(&format!(
                    "<text class=\"mark\" x=\"{}\" y=\"{}\" font-size=\"{MARK_FONT}\" text-anchor=\"middle\" fill=\"{c}\">{}</text>",
                    svg::n(px(m.x)),
                    svg::n(y),
                    svg::esc(&m.label)
                ));
            }
            for p in decor.points.iter().filter(|p| p.panel == i) {
                let c = PALETTE[p.color % PALETTE.len()].css();
                let (x, y) = (px(p.x), py(p.y));
                svg.raw(&format!(
                    "<circle class=\"point\" cx=\"{}\" cy=\"{}\" r=\"4.5\" fill=\"{c}\" stroke=\"white\" stroke-width=\"1.5\"/>",
                    svg::n(x),
                    svg::n(y)
                ));
                let (at, anchor) = match p.side {
                    Side::Above => ((x, y - 9.0), "middle"),
                    Side::Below => ((x, y + 18.0), "middle"),
                    Side::Right => ((x + 9.0, y + 4.5), "start"),
                    Side::Left => ((x - 9.0, y + 4.5), "end"),
                };
                svg.raw(&format!(
                    "<text class=\"point-label\" x=\"{}\" y=\"{}\" font-size=\"{MARK_FONT}\" text-anchor=\"{anchor}\" fill=\"{c}\" stroke=\"white\" stroke-width=\"3\" paint-order=\"stroke\">{}</text>",
                    svg::n(at.0),
                    svg::n(at.1),
                    svg::esc(&p.label)
                ));
            }
            if !panel.series.is_empty() {
                svg.rect(*legend, "white", Some("rgb(90,90,90)"), Some("legend"));
                for (k, (s, st)) in panel.series.iter().zip(&strokes[i]).enumerate() {
                    let y = legend.y + 15.0 + ENTRY_H * k as f64;
                    let c = PALETTE[s.color % PALETTE.len()].css();
                    svg.polyline(
                        &[(legend.x + 8.0, y), (legend.x + 36.0, y)],
                        &c,
                        st.width,
                        st.dash.as_deref(),
                        st.opacity,
                    );
                    svg.text(
                        (legend.x + 42.0, y + 4.5),
                        &st.label,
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

/// Do two curves draw as one line: the same x values and everywhere within [`COINCIDENT_PX`]
/// vertically on this panel's axis?
fn coincide(a: &Series, b: &Series, ya: &Axis) -> bool {
    a.points.len() >= 2
        && a.points.len() == b.points.len()
        && a.points.iter().zip(&b.points).all(|(p, q)| {
            let same_x = p.0 == q.0 || (p.0 - q.0).abs() <= 1e-12 * p.0.abs().max(q.0.abs());
            let dy = (ya.frac(p.1) - ya.frac(q.1)).abs() * PLOT_H;
            same_x && dy.is_finite() && dy < COINCIDENT_PX
        })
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
        let layout = fig.layout(&Decor::default()).unwrap();
        for (plot, legend) in &layout.panels {
            for (other, _) in &layout.panels {
                assert!(!legend.overlaps(other), "{legend:?} over {other:?}");
            }
            assert!(legend.x >= plot.right() && legend.right() <= layout.width);
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn colliding_mark_labels_take_rows_and_coincident_curves_are_named() {
        let line = |label: &str, k: f64| Series {
            label: label.into(),
            points: (1..50).map(|i| (i as f64, k * i as f64)).collect(),
            color: 0,
            dashed: false,
        };
        let fig = Figure {
            title: "t".into(),
            x_label: "x".into(),
            log_x: true,
            panels: vec![Panel {
                y_label: "y".into(),
                series: vec![line("a", 1.0), line("b", 1.0 + 1e-6), line("c", 2.0)],
            }],
        };
        let mark = |x: f64, label: &str| Mark {
            panel: 0,
            x,
            label: label.into(),
            color: 0,
        };
        let apart = Decor {
            marks: vec![mark(2.0, "one"), mark(20.0, "two")],
            ..Decor::default()
        };
        let together = Decor {
            marks: vec![mark(2.0, "one"), mark(2.0, "two"), mark(20.0, "three")],
            ..Decor::default()
        };
        let top = |d: &Decor| fig.layout(d).unwrap().panels[0].0.y;
        assert_eq!(top(&together) - top(&apart), MARK_ROW);
        let svg = fig.to_svg(&together).unwrap();
        let ys: Vec<&str> = svg
            .split("class=\"mark\"")
            .skip(1)
            .map(|t| t.split("y=\"").nth(1).unwrap().split('"').next().unwrap())
            .collect();
        assert_eq!(ys.len(), 3);
        assert_ne!(ys[0], ys[1]);
        assert_eq!(ys[0], ys[2]);
        // b lies on a (10⁻⁶ apart): named so and dashed; c does not.
        assert!(svg.contains(">b (same curve as a)<"));
        assert!(!svg.contains(">c (same"));
        assert_eq!(svg.matches("stroke-dasharray=\"7 5\"").count(), 2);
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
