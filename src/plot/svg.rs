//! The SVG primitives under the figures: a text buffer of elements with coordinates written to
//! 0.01 px (curves are smooth, not snapped to whole pixels), axes and their ticks (decades as 10ⁿ
//! on log axes, never "−0" on linear ones), and the layout rectangle of a plot area.

use std::fmt::Write as _;

/// An axis-aligned rectangle in pixels, y downwards.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Left edge.
    pub x: f64,
    /// Top edge.
    pub y: f64,
    /// Width.
    pub w: f64,
    /// Height.
    pub h: f64,
}

impl Rect {
    /// Right edge.
    pub fn right(&self) -> f64 {
        self.x + self.w
    }
    /// Bottom edge.
    pub fn bottom(&self) -> f64 {
        self.y + self.h
    }
    /// Do the two rectangles share any interior point?
    pub fn overlaps(&self, o: &Rect) -> bool {
        self.x < o.right() && o.x < self.right() && self.y < o.bottom() && o.y < self.bottom()
    }
}

/// A number for an SVG attribute: two decimals, trailing zeros dropped.
pub(crate) fn n(v: f64) -> String {
    let s = format!("{v:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.into()
    }
}

/// Text escaped for XML.
pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// `rgb(r,g,b)`.
pub(crate) fn rgb(c: (u8, u8, u8)) -> String {
    format!("rgb({},{},{})", c.0, c.1, c.2)
}

/// An SVG document being written.
pub(crate) struct Svg {
    out: String,
    clips: usize,
}

/// Horizontal anchoring of a text.
#[derive(Clone, Copy)]
pub(crate) enum Anchor {
    Start,
    Middle,
    End,
}

impl Svg {
    pub(crate) fn new(width: f64, height: f64) -> Self {
        let mut out = String::new();
        let _ = write!(
            out,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" font-family=\"DejaVu Sans, sans-serif\">\n<rect x=\"0\" y=\"0\" width=\"{w}\" height=\"{h}\" fill=\"white\"/>\n",
            w = n(width),
            h = n(height)
        );
        Self { out, clips: 0 }
    }

    pub(crate) fn raw(&mut self, s: &str) {
        self.out.push_str(s);
        self.out.push('\n');
    }

    pub(crate) fn line(
        &mut self,
        a: (f64, f64),
        b: (f64, f64),
        stroke: &str,
        width: f64,
        dash: Option<&str>,
    ) {
        let _ = writeln!(
            self.out,
            "<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{stroke}\" stroke-width=\"{}\"{}/>",
            n(a.0),
            n(a.1),
            n(b.0),
            n(b.1),
            n(width),
            dash.map(|d| format!(" stroke-dasharray=\"{d}\"")).unwrap_or_default()
        );
    }

    pub(crate) fn polyline(
        &mut self,
        pts: &[(f64, f64)],
        stroke: &str,
        width: f64,
        dash: Option<&str>,
        opacity: f64,
    ) {
        if pts.len() < 2 {
            return;
        }
        let mut p = String::with_capacity(pts.len() * 14);
        for (i, (x, y)) in pts.iter().enumerate() {
            if i > 0 {
                p.push(' ');
            }
            let _ = write!(p, "{},{}", n(*x), n(*y));
        }
        let _ = writeln!(
            self.out,
            "<polyline fill=\"none\" stroke=\"{stroke}\" stroke-width=\"{}\" stroke-linejoin=\"round\"{}{} points=\"{p}\"/>",
            n(width),
            dash.map(|d| format!(" stroke-dasharray=\"{d}\"")).unwrap_or_default(),
            if opacity < 1.0 {
                format!(" stroke-opacity=\"{}\"", n(opacity))
            } else {
                String::new()
            }
        );
    }

    pub(crate) fn rect(&mut self, r: Rect, fill: &str, stroke: Option<&str>, class: Option<&str>) {
        let _ = writeln!(
            self.out,
            "<rect{} x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"{fill}\"{}/>",
            class.map(|c| format!(" class=\"{c}\"")).unwrap_or_default(),
            n(r.x),
            n(r.y),
            n(r.w),
            n(r.h),
            stroke
                .map(|s| format!(" stroke=\"{s}\" stroke-width=\"1\""))
                .unwrap_or_default()
        );
    }

    pub(crate) fn text(
        &mut self,
        at: (f64, f64),
        s: &str,
        size: f64,
        anchor: Anchor,
        rotate: bool,
        class: &str,
    ) {
        let a = match anchor {
            Anchor::Start => "start",
            Anchor::Middle => "middle",
            Anchor::End => "end",
        };
        let rot = if rotate {
            format!(" transform=\"rotate(-90 {} {})\"", n(at.0), n(at.1))
        } else {
            String::new()
        };
        let _ = writeln!(
            self.out,
            "<text class=\"{class}\" x=\"{}\" y=\"{}\" font-size=\"{}\" text-anchor=\"{a}\"{rot}>{}</text>",
            n(at.0),
            n(at.1),
            n(size),
            esc(s)
        );
    }

    /// Start a group clipped to `r`; close it with [`Svg::end_group`].
    pub(crate) fn clip_to(&mut self, r: Rect) {
        self.clips += 1;
        let id = format!("clip{}", self.clips);
        let _ = writeln!(
            self.out,
            "<clipPath id=\"{id}\"><rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\"/></clipPath>\n<g clip-path=\"url(#{id})\">",
            n(r.x),
            n(r.y),
            n(r.w),
            n(r.h)
        );
    }

    pub(crate) fn end_group(&mut self) {
        self.out.push_str("</g>\n");
    }

    pub(crate) fn finish(mut self) -> String {
        self.out.push_str("</svg>\n");
        self.out
    }
}

/// Approximate width of `s` in px at font size `size` (DejaVu Sans averages ~0.6 em).
pub(crate) fn text_width(s: &str, size: f64) -> f64 {
    s.chars().count() as f64 * size * 0.6
}

/// One axis: its range and scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub log: bool,
}

impl Axis {
    /// Where `v` falls, 0 at `lo` to 1 at `hi`.
    pub(crate) fn frac(&self, v: f64) -> f64 {
        if self.log {
            (v.log10() - self.lo.log10()) / (self.hi.log10() - self.lo.log10())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        }
    }

    /// Tick positions with labels (major) and without (minor).
    pub(crate) fn ticks(&self) -> (Vec<(f64, String)>, Vec<f64>) {
        if self.log {
            log_ticks(self.lo, self.hi)
        } else {
            (linear_ticks(self.lo, self.hi, 6), Vec::new())
        }
    }
}

/// `n` in Unicode superscript digits, with a superscript minus.
pub fn superscript(n: i32) -> String {
    const D: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let mut s = String::new();
    if n < 0 {
        s.push('⁻');
    }
    for c in n.unsigned_abs().to_string().chars() {
        s.push(D[c.to_digit(10).unwrap_or(0) as usize]);
    }
    s
}

/// Decade ticks 10ⁿ (every k-th decade if there are many) and minor ticks 2…9·10ⁿ.
pub(crate) fn log_ticks(lo: f64, hi: f64) -> (Vec<(f64, String)>, Vec<f64>) {
    let (a, b) = (lo.log10().ceil() as i32, hi.log10().floor() as i32);
    let decades = (b - a + 1).max(1);
    let every = (decades + 9) / 10; // at most ~10 labels
    let mut major = Vec::new();
    let mut minor = Vec::new();
    for e in (lo.log10().floor() as i32)..=(hi.log10().ceil() as i32) {
        let v = 10f64.powi(e);
        if v >= lo * (1.0 - 1e-9) && v <= hi * (1.0 + 1e-9) {
            if (e - a).rem_euclid(every) == 0 {
                major.push((v, format!("10{}", superscript(e))));
            } else {
                minor.push(v);
            }
        }
        if every == 1 {
            for m in 2..10 {
                let v = m as f64 * 10f64.powi(e);
                if v > lo && v < hi {
                    minor.push(v);
                }
            }
        }
    }
    (major, minor)
}

/// About `target` round ticks (1, 2, 5 × 10ᵏ) over [lo, hi], labelled with as many decimals as the
/// step needs; zero is written "0", negatives with a true minus sign.
pub(crate) fn linear_ticks(lo: f64, hi: f64, target: usize) -> Vec<(f64, String)> {
    let span = hi - lo;
    if !(span > 0.0 && span.is_finite()) {
        return vec![(lo, linear_label(lo, 2))];
    }
    let raw = span / target as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last)
        .map(|k| {
            let v = k as f64 * step;
            (v, linear_label(v, decimals))
        })
        .collect()
}

/// `v` with `decimals` decimals; never "−0", "−0.0" or "-0".
pub fn linear_label(v: f64, decimals: usize) -> String {
    let s = format!("{:.*}", decimals, v.abs());
    if s.chars().all(|c| c == '0' || c == '.') || v >= 0.0 {
        s
    } else {
        format!("−{s}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_never_read_minus_zero_and_decades_are_powers_of_ten() {
        for (lo, hi) in [(-1.0, 1.0), (-0.05, 0.3), (-180.0, 90.0), (-1e-3, 2e-3)] {
            for (_, l) in linear_ticks(lo, hi, 6) {
                let digits = l.trim_start_matches('−');
                let zero = digits.chars().all(|c| c == '0' || c == '.');
                assert!(!(zero && l.starts_with('−')), "{l}");
                assert!(!l.starts_with('-'), "{l}");
            }
        }
        assert_eq!(linear_label(-1e-17, 1), "0.0");
        assert_eq!(linear_label(-0.5, 1), "−0.5");
        let (major, minor) = log_ticks(1e-4, 1e4);
        let labels: Vec<&str> = major.iter().map(|m| m.1.as_str()).collect();
        assert_eq!(
            labels,
            ["10⁻⁴", "10⁻³", "10⁻²", "10⁻¹", "10⁰", "10¹", "10²", "10³", "10⁴"]
        );
        assert_eq!(minor.len(), 8 * 8);
        assert_eq!(superscript(-12), "⁻¹²");
    }

    #[test]
    fn numbers_keep_two_decimals_and_no_negative_zero() {
        assert_eq!(n(12.3456), "12.35");
        assert_eq!(n(12.0), "12");
        assert_eq!(n(-0.001), "0");
    }
}
