//! `fracaxis ctl scope`: a triggered capture from the daemon's ring of an axis' last cycles,
//! written as a CSV (a column per channel, units in the header) and an SVG (stacked panels
//! sharing t, the trigger marked).

use std::path::{Path, PathBuf};
use std::time::Duration;

use fracaxis::daemon::protocol::{Request, WireSample};
use fracaxis::daemon::scope::{Trigger, DEFAULT_POST, DEFAULT_TIMEOUT};
use fracaxis::plot::{Decor, Figure, Mark, Panel, Series};
use serde_json::{json, Value};

use crate::output::CliResult;

/// A triggered capture: the daemon arms TRIGGER on the axis' last cycles and answers once the
/// PRE seconds before the triggering sample and the POST seconds after it are there.
///
/// Triggers: `move` (the first sample of the next move), `fault` (the first sample in fault),
/// `error-above=X` (the first sample with |e| > X rad), `position-cross=X` (the first sample
/// with θ on the other side of X rad, or on it, from the one before). PRE + POST is at most
/// 10 s. Writes DIR/scope.csv (t and a column per channel, units in the header: `theta [rad]`)
/// and DIR/scope.svg.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis ctl scope --trigger move --pre 0.5 --post 3 --out scope-move\n  fracaxis ctl scope --trigger error-above=0.01 --pre 1 --post 1 --channels e,m,m_law --out e\n  fracaxis ctl scope --trigger position-cross=40 --pre 0.2 --post 0.5 --out cross --json\n  fracaxis ctl --axis b scope --trigger fault --pre 2 --post 0.5 --out fault --timeout 600\n\nChannels: theta_ref theta e (rad), m (N·m commanded, after the limits), m_law (N·m the law\nasked for), torque_actual (N·m), velocity_actual (rad/s), latency_us (µs), saturated,\ndrive_limit, missed (0/1). Without a trigger within --timeout s the command fails with\n\"no trigger within S s\"."
)]
pub struct ScopeArgs {
    /// move, fault, error-above=RAD or position-cross=RAD.
    #[arg(long)]
    trigger: Trigger,
    /// Seconds before the trigger (default 0.5).
    #[arg(long, value_name = "SECONDS")]
    pre: Option<f64>,
    /// Seconds after it (default 2).
    #[arg(long, value_name = "SECONDS")]
    post: Option<f64>,
    /// The channels, comma-separated, in the CSV's order.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "theta_ref,theta,e,m"
    )]
    channels: Vec<Channel>,
    /// The directory for scope.csv and scope.svg (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Give up after this many seconds without a trigger (default 60).
    #[arg(long, value_name = "SECONDS")]
    timeout: Option<f64>,
}

/// One column of the capture.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
#[clap(rename_all = "snake_case")]
enum Channel {
    ThetaRef,
    Theta,
    E,
    M,
    MLaw,
    TorqueActual,
    VelocityActual,
    LatencyUs,
    Saturated,
    DriveLimit,
    Missed,
}

/// The panels of the figure, top first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PanelKind {
    Position,
    Error,
    Torque,
    Velocity,
    Latency,
    Flags,
}

impl PanelKind {
    fn label(self) -> &'static str {
        match self {
            PanelKind::Position => "θ (rad)",
            PanelKind::Error => "e (rad)",
            PanelKind::Torque => "M (N·m)",
            PanelKind::Velocity => "velocity (rad/s)",
            PanelKind::Latency => "latency (µs)",
            PanelKind::Flags => "flags (0/1)",
        }
    }
}

impl Channel {
    fn name(self) -> &'static str {
        match self {
            Channel::ThetaRef => "theta_ref",
            Channel::Theta => "theta",
            Channel::E => "e",
            Channel::M => "m",
            Channel::MLaw => "m_law",
            Channel::TorqueActual => "torque_actual",
            Channel::VelocityActual => "velocity_actual",
            Channel::LatencyUs => "latency_us",
            Channel::Saturated => "saturated",
            Channel::DriveLimit => "drive_limit",
            Channel::Missed => "missed",
        }
    }

    fn unit(self) -> &'static str {
        match self {
            Channel::ThetaRef | Channel::Theta | Channel::E => "rad",
            Channel::M | Channel::MLaw | Channel::TorqueActual => "N·m",
            Channel::VelocityActual => "rad/s",
            Channel::LatencyUs => "µs",
            Channel::Saturated | Channel::DriveLimit | Channel::Missed => "0/1",
        }
    }

    fn panel(self) -> PanelKind {
        match self {
            Channel::ThetaRef | Channel::Theta => PanelKind::Position,
            Channel::E => PanelKind::Error,
            Channel::M | Channel::MLaw | Channel::TorqueActual => PanelKind::Torque,
            Channel::VelocityActual => PanelKind::Velocity,
            Channel::LatencyUs => PanelKind::Latency,
            Channel::Saturated | Channel::DriveLimit | Channel::Missed => PanelKind::Flags,
        }
    }

    /// The sample's value; `None` where the drive sent none.
    fn value(self, s: &WireSample) -> Option<f64> {
        let flag = |b: bool| Some(f64::from(u8::from(b)));
        match self {
            Channel::ThetaRef => Some(s.theta_ref),
            Channel::Theta => Some(s.theta),
            Channel::E => Some(s.e),
            Channel::M => Some(s.m),
            Channel::MLaw => Some(s.m_law),
            Channel::TorqueActual => s.torque_actual,
            Channel::VelocityActual => s.velocity_actual,
            Channel::LatencyUs => Some(s.latency_us),
            Channel::Saturated => flag(s.saturated),
            Channel::DriveLimit => flag(s.drive_limit),
            Channel::Missed => flag(s.missed),
        }
    }
}

/// The CSV: `t [s]` and a column per channel.
fn csv(channels: &[Channel], samples: &[WireSample]) -> String {
    let mut out = String::from("t [s]");
    for c in channels {
        out.push_str(&format!(",{} [{}]", c.name(), c.unit()));
    }
    out.push('\n');
    for s in samples {
        out.push_str(&s.t.to_string());
        for c in channels {
            out.push(',');
            if let Some(v) = c.value(s) {
                out.push_str(&v.to_string());
            }
        }
        out.push('\n');
    }
    out
}

/// Stacked panels sharing t, in the order their first channel is given.
fn figure(title: String, channels: &[Channel], samples: &[WireSample]) -> Figure {
    let mut panels: Vec<(PanelKind, Panel)> = Vec::new();
    for (i, &c) in channels.iter().enumerate() {
        let series = Series {
            label: c.name().into(),
            points: samples
                .iter()
                .filter_map(|s| c.value(s).map(|v| (s.t, v)))
                .collect(),
            color: i,
            dashed: c == Channel::ThetaRef || c == Channel::MLaw,
        };
        match panels.iter_mut().find(|(k, _)| *k == c.panel()) {
            Some((_, p)) => p.series.push(series),
            None => panels.push((
                c.panel(),
                Panel {
                    y_label: c.panel().label().into(),
                    series: vec![series],
                },
            )),
        }
    }
    Figure {
        title,
        x_label: "t (s)".into(),
        log_x: false,
        panels: panels.into_iter().map(|(_, p)| p).collect(),
    }
}

pub fn run(socket: &Path, axis: Option<String>, json_out: bool, a: &ScopeArgs) -> CliResult {
    let request = Request::Scope {
        trigger: a.trigger,
        pre: a.pre,
        post: a.post,
        timeout: a.timeout,
        axis,
    };
    // The daemon answers once the capture is complete: wait as long as it may take.
    let wait = a.timeout.unwrap_or(DEFAULT_TIMEOUT) + a.post.unwrap_or(DEFAULT_POST) + 10.0;
    let line = crate::ctl::exchange(
        socket,
        request,
        Duration::from_secs_f64(wait.clamp(1.0, 1e6)),
    )?;
    crate::output::quiet_on_closed_stdout();
    let reply: Value = serde_json::from_str(&line)
        .map_err(|e| format!("the daemon's reply is not JSON ({e}): {line}"))?;
    if reply["ok"] != Value::Bool(true) {
        let why = reply["error"].as_str().unwrap_or("no reason given");
        return Err(format!("the daemon refused: {why}").into());
    }
    let samples: Vec<WireSample> = serde_json::from_value(reply["samples"].clone())
        .map_err(|e| format!("unexpected samples from the daemon ({e})"))?;
    let t_trigger = reply["t_trigger"].as_f64().unwrap_or(f64::NAN);
    let dropped = reply["dropped"].as_u64().unwrap_or(0);
    std::fs::create_dir_all(&a.out)
        .map_err(|e| format!("cannot create {}: {e}", a.out.display()))?;
    let csv_path = a.out.join("scope.csv");
    std::fs::write(&csv_path, csv(&a.channels, &samples))
        .map_err(|e| format!("cannot write {}: {e}", csv_path.display()))?;
    let svg_path = a.out.join("scope.svg");
    let title = format!("scope: {} at t = {t_trigger} s", a.trigger);
    let fig = figure(title, &a.channels, &samples);
    let decor = Decor {
        marks: (0..fig.panels.len())
            .map(|panel| Mark {
                panel,
                x: t_trigger,
                label: if panel == 0 {
                    "trigger".into()
                } else {
                    String::new()
                },
                color: 3,
            })
            .collect(),
        ..Decor::default()
    };
    fig.write_svg_decorated(&svg_path, &decor)?;
    if json_out {
        println!(
            "{}",
            json!({
                "trigger": a.trigger,
                "t_trigger": t_trigger,
                "samples": samples.len(),
                "dropped": dropped,
                "csv": csv_path,
                "svg": svg_path,
            })
        );
    } else {
        println!(
            "{} fired at t = {t_trigger} s: {} samples ({} dropped by the loop's queue since start) in {} and {}",
            a.trigger,
            samples.len(),
            dropped,
            csv_path.display(),
            svg_path.display()
        );
    }
    Ok(())
}
