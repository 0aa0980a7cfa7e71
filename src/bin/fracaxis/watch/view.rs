//! The picture `ctl watch` draws, as a pure function of [`WatchState`]: per axis a panel with
//! θ_ref and θ, e, and M (commanded, and the drive's torque actual where mapped) over the
//! window, beside a column of figures (state, law and gains, margins, latency, missed
//! exchanges, limited cycles, dropped samples); the axes side by side; a bottom line with the
//! keys, the prompt or the last answer.
//!
//! It draws only: no I/O, no clock, so a test can render it into ratatui's `TestBackend` and read
//! what is drawn.

use fracaxis::axis::service::AxisState;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Borders, Chart, Dataset, GraphType, Paragraph};
use ratatui::Frame;

use super::state::{AxisView, MarginsFrom, Prompt, WatchState};

/// Width of the column of figures beside the charts.
pub const SIDE_WIDTH: u16 = 34;

/// Where one axis is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AxisAreas {
    /// The axis' whole panel (its border and title).
    pub panel: Rect,
    /// The θ_ref / θ chart.
    pub position: Rect,
    /// The e chart.
    pub error: Rect,
    /// The M chart.
    pub torque: Rect,
    /// The column of figures.
    pub side: Rect,
}

/// The panels of `n` axes side by side in `area` (the bottom line excluded), and the bottom
/// line.
pub fn layout(area: Rect, n: usize) -> (Vec<AxisAreas>, Rect) {
    let [body, bottom] = Layout::vertical([Constraint::Min(3), Constraint::Length(1)]).areas(area);
    let n = n.max(1);
    let columns = Layout::default()
        .direction(Direction::Horizontal)
        .constraints(vec![Constraint::Ratio(1, n as u32); n])
        .split(body);
    let panels = columns
        .iter()
        .map(|&panel| {
            let inner = Block::default().borders(Borders::ALL).inner(panel);
            let [charts, side] =
                Layout::horizontal([Constraint::Min(10), Constraint::Length(SIDE_WIDTH)])
                    .spacing(1)
                    .areas(inner);
            let [position, error, torque] = Layout::vertical([
                Constraint::Percentage(50),
                Constraint::Percentage(25),
                Constraint::Percentage(25),
            ])
            .areas(charts);
            AxisAreas {
                panel,
                position,
                error,
                torque,
                side,
            }
        })
        .collect();
    (panels, bottom)
}

/// Draw the whole view.
pub fn render(frame: &mut Frame, state: &WatchState) {
    let (panels, bottom) = layout(frame.area(), state.axes.len());
    for (i, (axis, areas)) in state.axes.iter().zip(&panels).enumerate() {
        render_axis(frame, axis, areas, i == state.selected, state.window);
    }
    let line = match (&state.prompt, &state.message) {
        (Some(Prompt::MoveTarget(typed)), _) => Line::from(vec![
            Span::styled(
                format!(
                    " move {} to (rad): ",
                    state.axes.get(state.selected).map_or("", |a| &a.name)
                ),
                Style::default().add_modifier(Modifier::BOLD),
            ),
            Span::raw(format!("{typed}_")),
            Span::raw("   enter: send, esc: cancel"),
        ]),
        (None, message) => {
            let keys = " q quit  m move  s stop  h home  tab/←/→ axis";
            match message {
                Some(m) => Line::from(vec![Span::raw(keys), Span::raw("   "), Span::raw(m)]),
                None => Line::from(keys),
            }
        }
    };
    frame.render_widget(Paragraph::new(line), bottom);
}

/// A number in about 4 significant digits, for axis labels.
fn short(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e4).contains(&a) {
        format!("{v:.2e}")
    } else if a >= 100.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.3}")
    } else {
        format!("{v:.4}")
    }
}

/// The y range of the series, padded by 5 % (a flat series gets a small range around it).
fn bounds<'a>(series: impl IntoIterator<Item = &'a [(f64, f64)]>) -> [f64; 2] {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for &(_, y) in s {
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    if !lo.is_finite() || !hi.is_finite() {
        return [-1.0, 1.0];
    }
    let pad = ((hi - lo) * 0.05).max(1e-6 * hi.abs().max(lo.abs()).max(1.0));
    [lo - pad, hi + pad]
}

fn chart<'a>(
    title: &'a str,
    datasets: Vec<Dataset<'a>>,
    ys: &[&[(f64, f64)]],
    x: [f64; 2],
    window: f64,
) -> Chart<'a> {
    let y = bounds(ys.iter().copied());
    Chart::new(datasets)
        .block(Block::default().title(title))
        .x_axis(
            Axis::default()
                .bounds(x)
                .labels([format!("-{window} s"), "now".to_string()]),
        )
        .y_axis(Axis::default().bounds(y).labels([short(y[0]), short(y[1])]))
        .legend_position(None)
}

fn series(a: &AxisView, f: impl Fn(&super::sample::WireSample) -> Option<f64>) -> Vec<(f64, f64)> {
    a.samples
        .iter()
        .filter_map(|s| f(s).filter(|v| v.is_finite()).map(|v| (s.t, v)))
        .collect()
}

fn dataset<'a>(name: &'a str, color: Color, data: &'a [(f64, f64)]) -> Dataset<'a> {
    Dataset::default()
        .name(name)
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(color))
        .data(data)
}

fn render_axis(frame: &mut Frame, a: &AxisView, areas: &AxisAreas, selected: bool, window: f64) {
    let title_style = if selected {
        Style::default()
            .fg(Color::Yellow)
            .add_modifier(Modifier::BOLD)
    } else {
        Style::default()
    };
    frame.render_widget(
        Block::default()
            .borders(Borders::ALL)
            .title(Span::styled(format!(" axis {} ", a.name), title_style)),
        areas.panel,
    );
    let end = a.samples.back().map_or(window, |s| s.t);
    let x = [end - window, end];
    let reference = series(a, |s| Some(s.theta_ref));
    let theta = series(a, |s| Some(s.theta));
    let error = series(a, |s| Some(s.e));
    let m = series(a, |s| Some(s.m));
    let actual = series(a, |s| s.torque_actual);
    frame.render_widget(
        chart(
            "θ_ref (grey), θ (cyan), rad",
            vec![
                dataset("θ_ref", Color::DarkGray, &reference),
                dataset("θ", Color::Cyan, &theta),
            ],
            &[&reference, &theta],
            x,
            window,
        ),
        areas.position,
    );
    frame.render_widget(
        chart(
            "e (rad)",
            vec![dataset("e", Color::Red, &error)],
            &[&error],
            x,
            window,
        ),
        areas.error,
    );
    let mut torque = vec![dataset("M", Color::Green, &m)];
    if !actual.is_empty() {
        torque.push(dataset("actual", Color::Magenta, &actual));
    }
    frame.render_widget(
        chart(
            "M (green), actual (magenta), N·m",
            torque,
            &[&m, &actual],
            x,
            window,
        ),
        areas.torque,
    );
    frame.render_widget(Paragraph::new(side_lines(a)), areas.side);
}

fn side_lines(a: &AxisView) -> Vec<Line<'static>> {
    let bold = Style::default().add_modifier(Modifier::BOLD);
    let row =
        |k: &str, v: String| Line::from(vec![Span::styled(format!("{k:<10}"), bold), Span::raw(v)]);
    let mut out = Vec::new();
    let (word, reason) = match (&a.status, a.samples.back()) {
        (Some(s), _) => (
            s.state.word(),
            match &s.state {
                AxisState::Fault { reason } => Some(reason.clone()),
                _ => None,
            },
        ),
        (None, Some(s)) => (s.state.word(), None),
        (None, None) => ("—", None),
    };
    out.push(row("state", word.to_string()));
    if let Some(r) = reason {
        out.push(Line::from(format!("  {r}")));
    }
    if let Some(s) = a.samples.back() {
        out.push(row("θ", format!("{:.6} rad", s.theta)));
        let e = if (1e-3..1e3).contains(&s.e.abs()) {
            format!("{:.5} rad", s.e)
        } else {
            format!("{:.3e} rad", s.e)
        };
        out.push(row("e", e));
        out.push(row("M", format!("{:.4} N·m", s.m)));
    }
    if let Some(t) = a.status.as_ref().and_then(|s| s.target) {
        out.push(row("target", format!("{t:.6} rad")));
    }
    match &a.status {
        Some(s) => {
            out.push(row("law", s.gains.law_name().to_string()));
            for (k, v) in s.gains.named() {
                out.push(row(&format!("  {k}"), format!("{v:.4e}")));
            }
        }
        None => out.push(row("law", "—".into())),
    }
    let margins_current = a.status.as_ref().map(|s| s.gains) == a.margins_of;
    match a.margins.filter(|_| margins_current) {
        Some(m) => {
            let or_none = |v: Option<f64>, f: &dyn Fn(f64) -> String| v.map_or("none".into(), f);
            out.push(row(
                "margins",
                match m.from {
                    MarginsFrom::Daemon => "(the daemon's gate)".into(),
                    MarginsFrom::Config => "(from --config)".into(),
                },
            ));
            out.push(row("  PM", or_none(m.pm_deg, &|v| format!("{v:.1}°"))));
            out.push(row("  GM", or_none(m.gm_db, &|v| format!("{v:.1} dB"))));
            out.push(row("  M_s", format!("{:.3}", m.ms)));
            out.push(row(
                "  ω_c",
                or_none(m.crossover, &|v| format!("{v:.2} rad/s")),
            ));
        }
        None => out.push(row("margins", "— (see --config)".into())),
    }
    out.push(Line::from(Span::styled(
        format!("over the last {} samples", a.samples.len()),
        bold,
    )));
    match a.latency() {
        Some(l) => {
            out.push(row("  p50", format!("{:.1} µs", l.p50)));
            out.push(row("  p99", format!("{:.1} µs", l.p99)));
            out.push(row("  max", format!("{:.1} µs", l.max)));
        }
        None => out.push(row("latency", "—".into())),
    }
    out.push(row("  missed", a.missed().to_string()));
    out.push(row(
        "  limited",
        format!("{} host, {} drive", a.saturated(), a.drive_limited()),
    ));
    out.push(Line::from(Span::styled("since start", bold)));
    if let Some(s) = &a.status {
        out.push(row("  missed", s.missed.to_string()));
        out.push(row(
            "  limited",
            format!(
                "{} host, {} drive",
                s.saturated_cycles, s.drive_limit_cycles
            ),
        ));
    }
    out.push(row("  dropped", format!("{} samples", a.dropped)));
    out
}
