//! The σ-plane map of the paper's Fig. 3: the regions of a commensurate-order-q system (σ = s^q)
//! as shaded sectors — unstable |arg σ| < qπ/2, under-damped qπ/2 < |arg σ| < qπ, over-damped on
//! |arg σ| = qπ, hyper-damped qπ < |arg σ| < π, ultra-damped on the negative real axis — with the
//! roots of the characteristic polynomial as markers, one colour and shape per controller.
//!
//! The regions depend on arg σ alone, and the roots of one loop spread over decades of |σ|, so the
//! map keeps every angle true and draws the radius on a log scale (rings at the decades of |σ|):
//! otherwise the small roots would sit on top of each other at the origin.

use std::f64::consts::PI;
use std::path::Path;

use super::svg::{n, superscript, text_width, Anchor, Rect, Svg};
use super::{write_file, PlotError, PALETTE};

/// The roots of one controller's loop.
#[derive(Debug, Clone, PartialEq)]
pub struct RootSet {
    /// Legend text.
    pub label: String,
    /// Index into [`PALETTE`] (wraps); it also picks the marker's shape.
    pub color: usize,
    /// (Re σ, Im σ).
    pub roots: Vec<(f64, f64)>,
}

/// A σ-plane map.
#[derive(Debug, Clone, PartialEq)]
pub struct SigmaMap {
    /// Title at the top.
    pub title: String,
    /// The commensurate order q (½ for PII½DD½ and PID with an integer-order plant).
    pub q: f64,
    /// The controllers' roots.
    pub sets: Vec<RootSet>,
}

const FILL_UNSTABLE: &str = "rgb(246,200,200)";
const FILL_UNDER: &str = "rgb(252,234,186)";
const FILL_HYPER: &str = "rgb(204,224,246)";
const LINE_OVER: &str = "rgb(0,130,70)";
const LINE_ULTRA: &str = "rgb(30,60,160)";
const LINE_BOUNDARY: &str = "rgb(170,20,20)";
const SIDE: f64 = 560.0;
const TOP: f64 = 56.0;
const LEFT: f64 = 24.0;

/// The regions in the legend: (fill or line colour, is a line, text).
fn region_entries(q: f64) -> [(&'static str, bool, String); 6] {
    let deg = |k: f64| format!("{}°", n(k * q * 90.0));
    [
        (
            FILL_UNSTABLE,
            false,
            format!("unstable, |arg σ| < {}", deg(1.0)),
        ),
        (
            LINE_BOUNDARY,
            true,
            format!("stability boundary, |arg σ| = {}", deg(1.0)),
        ),
        (
            FILL_UNDER,
            false,
            format!("under-damped, {} < |arg σ| < {}", deg(1.0), deg(2.0)),
        ),
        (
            LINE_OVER,
            true,
            format!("over-damped, |arg σ| = {}", deg(2.0)),
        ),
        (
            FILL_HYPER,
            false,
            format!("hyper-damped, {} < |arg σ| < 180°", deg(2.0)),
        ),
        (LINE_ULTRA, true, "ultra-damped, arg σ = 180°".to_string()),
    ]
}

impl SigmaMap {
    /// The plotting square and the legend box (beside it), and the figure's size.
    pub fn layout(&self) -> (Rect, Rect, f64, f64) {
        let plot = Rect {
            x: LEFT,
            y: TOP,
            w: SIDE,
            h: SIDE,
        };
        let labels = region_entries(self.q)
            .map(|e| e.2)
            .into_iter()
            .chain(
                self.sets
                    .iter()
                    .map(|s| format!("{} ({} roots)", s.label, s.roots.len())),
            )
            .map(|l| text_width(&l, 13.0))
            .fold(0.0, f64::max);
        let rows = 6 + self.sets.len();
        let legend = Rect {
            x: plot.right() + 20.0,
            y: TOP,
            w: labels + 50.0,
            h: 12.0 + 22.0 * rows as f64,
        };
        let width = legend.right() + 14.0;
        let height = plot.bottom().max(legend.bottom()) + 20.0;
        (plot, legend, width, height)
    }

    /// The decades of |σ| shown: from the smallest non-zero root's to the largest's, at least two.
    fn decades(&self) -> (i32, i32) {
        let mags: Vec<f64> = self
            .sets
            .iter()
            .flat_map(|s| s.roots.iter())
            .map(|&(re, im)| re.hypot(im))
            .filter(|m| *m > 0.0 && m.is_finite())
            .collect();
        let lo = mags.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = mags.iter().copied().fold(0.0, f64::max);
        if mags.is_empty() {
            return (-1, 1);
        }
        let (a, b) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        if b - a < 2 {
            (a, a + 2)
        } else {
            (a, b)
        }
    }

    /// The SVG text.
    pub fn to_svg(&self) -> Result<String, String> {
        if !(self.q > 0.0 && self.q <= 1.0) {
            return Err(format!(
                "the commensurate order must be in (0, 1], got {}",
                self.q
            ));
        }
        let (plot, legend, width, height) = self.layout();
        let (a, b) = self.decades();
        let c = (plot.x + plot.w / 2.0, plot.y + plot.h / 2.0);
        let r_px = plot.w / 2.0 - 18.0;
        // The centre stands for |σ| ≤ 10^(a − 0.25); |σ| = 10^b reaches r_px.
        let span = f64::from(b - a) + 0.25;
        let radius = |m: f64| {
            if m <= 0.0 {
                0.0
            } else {
                (r_px * (m.log10() - f64::from(a) + 0.25) / span).max(0.0)
            }
        };
        let at = |r: f64, th: f64| (c.0 + r * th.cos(), c.1 - r * th.sin());
        let mut svg = Svg::new(width, height);
        svg.text(
            (width / 2.0, 26.0),
            &self.title,
            16.0,
            Anchor::Middle,
            false,
            "title",
        );
        svg.text(
            (width / 2.0, 45.0),
            &format!(
                "σ = s^{}; angles true, radius on a log scale of |σ| in (rad/s)^{} (dashed rings at the decades)",
                if self.q == 0.5 {
                    "½".to_string()
                } else {
                    n(self.q)
                },
                if self.q == 0.5 {
                    "½".to_string()
                } else {
                    n(self.q)
                }
            ),
            12.0,
            Anchor::Middle,
            false,
            "subtitle",
        );
        svg.rect(plot, "white", Some("rgb(90,90,90)"), Some("plot-area"));
        svg.clip_to(plot);
        let big = plot.w * 1.5;
        let sector = |svg: &mut Svg, from: f64, to: f64, fill: &str| {
            let steps = 90;
            let mut d = format!("M{},{}", n(c.0), n(c.1));
            for k in 0..=steps {
                let th = from + (to - from) * k as f64 / steps as f64;
                let p = at(big, th);
                d.push_str(&format!(" L{},{}", n(p.0), n(p.1)));
            }
            svg.raw(&format!(
                "<path class=\"region\" d=\"{d} Z\" fill=\"{fill}\" stroke=\"none\"/>"
            ));
        };
        let (b1, b2) = (self.q * PI / 2.0, self.q * PI);
        sector(&mut svg, -b1, b1, FILL_UNSTABLE);
        sector(&mut svg, b1, b2, FILL_UNDER);
        sector(&mut svg, -b2, -b1, FILL_UNDER);
        sector(&mut svg, b2, PI, FILL_HYPER);
        sector(&mut svg, -PI, -b2, FILL_HYPER);
        for e in a..=b {
            let r = radius(10f64.powi(e));
            svg.raw(&format!(
                "<circle cx=\"{}\" cy=\"{}\" r=\"{}\" fill=\"none\" stroke=\"rgb(120,120,120)\" stroke-width=\"0.8\" stroke-dasharray=\"3 3\"/>",
                n(c.0),
                n(c.1),
                n(r)
            ));
        }
        // The axes, then the boundary and the two damping lines over them.
        svg.line(
            (plot.x, c.1),
            (plot.right(), c.1),
            "rgb(110,110,110)",
            1.0,
            None,
        );
        svg.line(
            (c.0, plot.y),
            (c.0, plot.bottom()),
            "rgb(110,110,110)",
            1.0,
            None,
        );
        for th in [b1, -b1] {
            svg.line(c, at(big, th), LINE_BOUNDARY, 1.5, Some("6 4"));
        }
        for th in [b2, -b2] {
            svg.line(c, at(big, th), LINE_OVER, 3.0, None);
        }
        svg.line(c, at(big, PI), LINE_ULTRA, 3.0, None);
        svg.end_group();
        // Ring labels just below the positive real axis, each just outside its ring (the
        // innermost ring is small: a label inside it would sit on the origin), the outermost
        // inside its ring so it stays in the plot.
        for e in a..=b {
            let r = radius(10f64.powi(e));
            let (x, anchor) = if e == b {
                (c.0 + r - 3.0, Anchor::End)
            } else {
                (c.0 + r + 3.0, Anchor::Start)
            };
            svg.text(
                (x, c.1 + 14.0),
                &format!("10{}", superscript(e)),
                11.0,
                anchor,
                false,
                "ring",
            );
        }
        svg.text(
            (plot.right() - 6.0, c.1 - 6.0),
            "Re σ",
            13.0,
            Anchor::End,
            false,
            "axis-label",
        );
        svg.text(
            (c.0 + 9.0, plot.y + 16.0),
            "Im σ",
            13.0,
            Anchor::Start,
            false,
            "axis-label",
        );
        for set in &self.sets {
            for &(re, im) in &set.roots {
                let p = at(radius(re.hypot(im)), im.atan2(re));
                svg.raw(&marker(p, set.color));
            }
        }
        svg.rect(legend, "white", Some("rgb(90,90,90)"), Some("legend"));
        let mut y = legend.y + 18.0;
        for (colour, is_line, text) in region_entries(self.q) {
            if is_line {
                svg.line(
                    (legend.x + 8.0, y - 4.0),
                    (legend.x + 34.0, y - 4.0),
                    colour,
                    3.0,
                    None,
                );
            } else {
                svg.rect(
                    Rect {
                        x: legend.x + 8.0,
                        y: y - 12.0,
                        w: 26.0,
                        h: 14.0,
                    },
                    colour,
                    Some("rgb(150,150,150)"),
                    None,
                );
            }
            svg.text(
                (legend.x + 42.0, y),
                &text,
                13.0,
                Anchor::Start,
                false,
                "legend-label",
            );
            y += 22.0;
        }
        for set in &self.sets {
            svg.raw(&marker((legend.x + 21.0, y - 4.0), set.color));
            svg.text(
                (legend.x + 42.0, y),
                &format!("{} ({} roots)", set.label, set.roots.len()),
                13.0,
                Anchor::Start,
                false,
                "legend-label",
            );
            y += 22.0;
        }
        Ok(svg.finish())
    }

    /// Write the map as an SVG file.
    pub fn write_svg(&self, path: &Path) -> Result<(), PlotError> {
        let text = self.to_svg().map_err(|message| PlotError {
            path: path.display().to_string(),
            message,
        })?;
        write_file(path, &text)
    }
}

/// A root's marker: circle, square, triangle or diamond by `color`, filled, outlined in black.
fn marker(p: (f64, f64), color: usize) -> String {
    let c = PALETTE[color % PALETTE.len()].css();
    let r = 6.0;
    let (x, y) = p;
    let style = format!("fill=\"{c}\" stroke=\"black\" stroke-width=\"1\" class=\"root\"");
    match color % 4 {
        0 => format!(
            "<circle cx=\"{}\" cy=\"{}\" r=\"{}\" {style}/>",
            n(x),
            n(y),
            n(r)
        ),
        1 => format!(
            "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" {style}/>",
            n(x - r * 0.85),
            n(y - r * 0.85),
            n(1.7 * r),
            n(1.7 * r)
        ),
        2 => format!(
            "<path d=\"M{},{} L{},{} L{},{} Z\" {style}/>",
            n(x),
            n(y - r * 1.1),
            n(x + r),
            n(y + r * 0.7),
            n(x - r),
            n(y + r * 0.7)
        ),
        _ => format!(
            "<path d=\"M{},{} L{},{} L{},{} L{},{} Z\" {style}/>",
            n(x),
            n(y - r * 1.2),
            n(x + r),
            n(y),
            n(x),
            n(y + r * 1.2),
            n(x - r),
            n(y)
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sectors_roots_and_legend_beside_the_map() {
        let map = SigmaMap {
            title: "t".into(),
            q: 0.5,
            sets: vec![RootSet {
                label: "C_H".into(),
                color: 1,
                roots: vec![(2.48, 6.88), (2.48, -6.88), (-0.0708, 0.0), (-3.2, 0.0)],
            }],
        };
        let svg = map.to_svg().unwrap();
        assert_eq!(svg.matches("class=\"region\"").count(), 5);
        assert_eq!(svg.matches("class=\"root\"").count(), 4 + 1);
        for label in [
            "unstable",
            "under-damped",
            "over-damped",
            "hyper-damped",
            "ultra-damped",
            "C_H (4 roots)",
        ] {
            assert!(svg.contains(label), "{label}");
        }
        let (plot, legend, width, _) = map.layout();
        assert!(!plot.overlaps(&legend) && legend.right() <= width);
        assert!(svg.contains(">10⁻²<") && svg.contains(">10¹<"));
        // No ring label covers the origin: each starts outside its ring (the last ends inside).
        let centre = plot.x + plot.w / 2.0;
        for t in svg.split("<text class=\"ring\"").skip(1) {
            let x: f64 = t
                .split("x=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap()
                .parse()
                .unwrap();
            let label = t.split('>').nth(1).unwrap().split('<').next().unwrap();
            let w = text_width(label, 11.0);
            let (lo, hi) = if t.contains("text-anchor=\"end\"") {
                (x - w, x)
            } else {
                (x, x + w)
            };
            assert!(
                lo > centre + 2.0 && hi <= plot.right(),
                "{label} at {lo}..{hi}"
            );
        }
    }
}
