//! `ctl watch`'s view, drawn from real samples: the daemon's cycle on the hardware-free simulated
//! bus against the virtual rotor (tests/support/axis_rig.rs) enables the axis of config/pid.toml
//! and starts a move, its `Telemetry::Sample`s become the client's `WireSample`s, and the view is
//! rendered into ratatui's `TestBackend`. The checks read what is drawn: the axis label, the state
//! word, a gain from the preset file, the window's p99 latency computed here by another method,
//! and the θ trace rising across the chart. The client's reply parser is checked against the
//! documented JSON shape, and must refuse an unknown key.

#[path = "support/axis_rig.rs"]
mod rig;

#[allow(dead_code)]
#[path = "../src/bin/fracaxis/watch/sample.rs"]
mod sample;
#[allow(dead_code)]
#[path = "../src/bin/fracaxis/watch/state.rs"]
mod state;
#[allow(dead_code)]
#[path = "../src/bin/fracaxis/watch/view.rs"]
mod view;

use std::sync::atomic::AtomicU64;
use std::sync::Arc;
use std::time::Duration;

use fracaxis::axis::handle::AxisHandle;
use fracaxis::axis::service::Axis;
use fracaxis::axis::{AxisEvent, AxisRequest, CycleSample, Retune, Telemetry};
use fracaxis::control::{judge, LiveTuning, SampledLoop};
use fracaxis::daemon::protocol::WireState;
use fracaxis::rotor::FaultInjection;
use fracaxis::rt::handoff::mailbox;
use fracaxis::rt::{CycleInfo, RtStats};
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::Terminal;
use rig::{preset, rig};
use sample::{parse_reply, SamplesError, WireSample};
use state::{AxisView, Margins, MarginsFrom, WatchState};

/// The axis of config/pid.toml enabled, then 60 cycles into a move to 40 rad, each of them woken
/// late by a varying 0 … 1.5 ms (as on a loaded host), so that the latencies differ. The view of
/// it (status from the services' own handle fed the same telemetry) and the samples.
fn watched_move() -> (AxisView, Vec<WireSample>) {
    let c = preset("pid.toml");
    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    let handle = AxisHandle::new(
        0,
        r.requests.0.clone(),
        mailbox(Retune {
            seq: 0,
            tuning: LiveTuning {
                gains: c.controller.gains,
                filter: c.controller.filter,
            },
        })
        .0,
        Arc::new(RtStats::default()),
        LiveTuning {
            gains: c.controller.gains,
            filter: c.controller.filter,
        },
        c.controller.period,
        Arc::new(AtomicU64::new(1)),
    );
    let mut samples = Vec::new();
    let mut missed_at = Vec::new();
    let mut take = |tel: Vec<Telemetry>, samples: &mut Vec<CycleSample>| {
        for t in tel {
            handle.absorb(&t);
            match t {
                Telemetry::Sample(s) => samples.push(s),
                Telemetry::Event {
                    k,
                    event: AxisEvent::TpdoMissed { .. },
                    ..
                } => missed_at.push(k),
                Telemetry::Event {
                    event: AxisEvent::Fault(f),
                    ..
                } => panic!("fault {f}"),
                _ => {}
            }
        }
    };
    let mut enabled = false;
    for _ in 0..300 {
        r.step();
        let tel: Vec<Telemetry> = r.telemetry.drain().collect();
        enabled |= tel.iter().any(rig::is_enabled);
        take(tel, &mut samples);
        if enabled && samples.len() >= 40 {
            break;
        }
    }
    assert!(enabled, "the drive enabled");
    assert!(r.requests.push(AxisRequest::Move {
        target: 40.0,
        id: 1,
        record_samples: 0,
    }));
    // From here the test is the RT thread's timer: each cycle wakes `late` after its deadline
    // on the period's grid, and the cycle is told so, as `PeriodicTimer` tells it.
    let mut deadline_ns = r.next_deadline_ns();
    for i in 0..60u64 {
        let late = Duration::from_micros((i * 7919 + 311) % 1500).as_nanos() as u64;
        r.sim.run_until_ns(deadline_ns + late);
        let info = CycleInfo {
            index: r.k,
            deadline_ns,
            wake_ns: r.now_ns(),
            latency_ns: r.now_ns() - deadline_ns,
            missed_phases: 0,
            period_ns: r.period_ns,
        };
        r.k += 1;
        deadline_ns += r.period_ns;
        r.cycle.step(&info);
        let tel: Vec<Telemetry> = r.telemetry.drain().collect();
        take(tel, &mut samples);
    }
    let wires: Vec<WireSample> = samples
        .iter()
        .map(|s| {
            // The daemon's own conversion (what the `samples` reply sends); its missed flag is
            // the loop's TpdoMissed event of that cycle.
            let w = WireSample::from(s);
            assert_eq!(w.missed, missed_at.contains(&s.k), "cycle {}", s.k);
            w
        })
        .collect();
    let mut view = AxisView::new("a0", true);
    view.push(wires.iter().copied(), WINDOW);
    view.status = Some(handle.status());
    (view, wires)
}

/// The window the tests watch, s: the 100 cycles of [`watched_move`] (0.6 s) fill most of it.
const WINDOW: f64 = 0.8;

fn draw(state: &WatchState, width: u16, height: u16) -> Buffer {
    let mut term = Terminal::new(TestBackend::new(width, height)).unwrap();
    term.draw(|f| view::render(f, state)).unwrap();
    term.backend().buffer().clone()
}

/// The text of `area` of `buffer`, row by row.
fn rows(buffer: &Buffer, area: Rect) -> Vec<String> {
    (area.top()..area.bottom())
        .map(|y| {
            (area.left()..area.right())
                .map(|x| buffer[(x, y)].symbol())
                .collect()
        })
        .collect()
}

fn is_dot(s: &str) -> bool {
    s.chars()
        .next()
        .is_some_and(|c| ('\u{2801}'..='\u{28ff}').contains(&c))
}

#[test]
fn the_view_draws_a_real_move() {
    let (mut axis, wires) = watched_move();
    // The margins as `ctl watch --config config/pid.toml` computes them: the daemon's judge of
    // the gains in force with the file's [plant] and timing.
    let c = preset("pid.toml");
    let gains = axis.status.as_ref().unwrap().gains;
    assert_eq!(gains, c.controller.gains);
    let v = judge(&gains, &c.plant.unwrap(), SampledLoop::timing_of(&c)).unwrap();
    axis.margins = Some(Margins {
        pm_deg: v.sampled.phase_margin_deg,
        gm_db: v.sampled.gain_margin_db,
        ms: v.sampled.ms,
        crossover: v.sampled.crossover,
        from: MarginsFrom::Config,
    });
    axis.margins_of = Some(gains);
    let state = WatchState::new(vec![axis], WINDOW);
    let (w, h) = (120, 34);
    let buffer = draw(&state, w, h);
    let all = rows(&buffer, buffer.area);
    println!("{}", all.join("\n"));
    let (areas, _) = view::layout(buffer.area, 1);
    let a = areas[0];

    // The axis label, in the panel's top border.
    assert!(all[a.panel.y as usize].contains("axis a0"), "{}", all[0]);

    // The state word: 60 cycles into a 40 rad trapezoid (0.6 s) the axis is moving.
    assert_eq!(wires.last().unwrap().state, WireState::Moving);
    let side = rows(&buffer, a.side);
    let line = |key: &str| -> String {
        side.iter()
            .find(|l| l.trim_start().starts_with(key))
            .unwrap_or_else(|| panic!("no {key:?} in\n{}", side.join("\n")))
            .clone()
    };
    assert!(line("state").contains("moving"), "{}", side.join("\n"));

    assert!(line("margins").contains("from --config"));
    let pm = v.sampled.phase_margin_deg.unwrap();
    assert!(line("PM").contains(&format!("{pm:.1}°")), "{}", line("PM"));

    // A gain, as config/pid.toml writes it: kp = 0.25.
    assert!(line("law").contains("pid"));
    assert!(line("kp").contains("2.5000e-1"), "{}", line("kp"));

    // The window's p99 wake latency, computed here by counting: the smallest sampled latency at
    // or above which lie no more than 1 % of the samples.
    let lat: Vec<f64> = wires.iter().map(|s| s.latency_us).collect();
    let n = lat.len() as f64;
    let p99 = lat
        .iter()
        .copied()
        .filter(|&l| lat.iter().filter(|&&x| x <= l).count() as f64 >= 0.99 * n)
        .fold(f64::INFINITY, f64::min);
    let max = lat.iter().copied().fold(0.0, f64::max);
    assert!(
        p99 > 100.0 && max > p99 * 0.9,
        "latencies vary: p99 {p99}, max {max}"
    );
    assert!(
        line("p99").contains(&format!("{p99:.1} µs")),
        "{} against {p99:.1}",
        line("p99")
    );
    assert!(
        line("max").contains(&format!("{max:.1} µs")),
        "{}",
        line("max")
    );

    // θ rises across the position chart: the highest dot of its right-most plotted column is
    // above the lowest dot of its left-most one, and by most of the chart's height (0 → ~5 rad).
    let plot = rows(&buffer, a.position);
    let columns: Vec<(usize, usize, usize)> = (0..a.position.width as usize)
        .filter_map(|x| {
            let ys: Vec<usize> = plot
                .iter()
                .enumerate()
                .filter(|(_, r)| r.chars().nth(x).is_some_and(|c| is_dot(&c.to_string())))
                .map(|(y, _)| y)
                .collect();
            Some((x, *ys.iter().min()?, *ys.iter().max()?))
        })
        .collect();
    assert!(columns.len() > 20, "a trace is drawn:\n{}", plot.join("\n"));
    let (first, last) = (columns[0], columns[columns.len() - 1]);
    assert!(
        last.1 + (a.position.height as usize) / 2 < first.2,
        "θ rises: left column rows {first:?}, right column {last:?}\n{}",
        plot.join("\n")
    );
    let rise = wires.last().unwrap().theta - wires[0].theta;
    assert!(rise > 2.0, "the move advanced θ by {rise} rad");
}

#[test]
fn several_axes_are_drawn_side_by_side() {
    let (a0, _) = watched_move();
    let mut a1 = a0.clone();
    a1.name = "a1".into();
    // a1 with margins as a daemon's `gains` reply would carry them (for the gains in force).
    let reply = r#"{"pm_deg":47.25,"gm_db":null,"ms":1.375,"crossover":31.5}"#;
    a1.margins = Some(serde_json::from_str(reply).unwrap());
    a1.margins_of = a1.status.as_ref().map(|s| s.gains);
    let buffer = draw(&WatchState::new(vec![a0, a1], WINDOW), 170, 36);
    let all = rows(&buffer, buffer.area);
    let (l, r) = (all[0].find("axis a0"), all[0].find("axis a1"));
    assert!(matches!((l, r), (Some(l), Some(r)) if l < r), "{}", all[0]);
    let (areas, _) = view::layout(buffer.area, 2);
    let side = |i: usize| rows(&buffer, areas[i].side).join("\n");
    assert!(side(0).contains("— (see --config)"), "{}", side(0));
    for figure in ["47.2°", "none", "1.375", "31.50 rad/s"] {
        assert!(side(1).contains(figure), "{figure} in\n{}", side(1));
    }
}

const REPLY: &str = r#"{"ok":true,"samples":[
 {"k":120,"t":0.72,"theta_ref":1.5,"theta":1.49,"e":0.01,"m":0.3,"m_law":0.42,
  "torque_actual":0.29,"velocity_actual":null,"latency_us":41,"saturated":true,
  "drive_limit":false,"missed":false,"state":"moving"},
 {"k":121,"t":0.726,"theta_ref":1.6,"theta":1.58,"e":0.02,"m":0.3,"m_law":0.31,
  "torque_actual":null,"velocity_actual":12.5,"latency_us":38.5,"saturated":false,
  "drive_limit":true,"missed":true,"state":"fault"}],
 "next":122,"dropped":7,"oldest":3}"#;

#[test]
fn the_client_parses_the_documented_reply() {
    let r = parse_reply(&REPLY.replace('\n', "")).unwrap();
    assert_eq!(
        (r.next, r.dropped, r.oldest, r.samples.len()),
        (122, 7, 3, 2)
    );
    let (a, b) = (r.samples[0], r.samples[1]);
    assert_eq!((a.k, a.t, a.m, a.m_law), (120, 0.72, 0.3, 0.42));
    assert_eq!((a.torque_actual, a.velocity_actual), (Some(0.29), None));
    assert_eq!((a.latency_us, b.latency_us), (41.0, 38.5));
    assert_eq!((a.saturated, b.drive_limit, b.missed), (true, true, true));
    assert_eq!((a.state, b.state), (WireState::Moving, WireState::Fault));

    let mut view = AxisView::new("x", false);
    view.absorb(r, 5.0);
    assert_eq!(
        (view.next, view.dropped, view.missed(), view.saturated()),
        (122, 7, 1, 1)
    );

    // The request, as JSON (key order is the serialiser's).
    let line = sample::request_line(Some("a"), 122, 50);
    assert!(line.ends_with('\n'));
    let v: serde_json::Value = serde_json::from_str(&line).unwrap();
    assert_eq!(
        v,
        serde_json::json!({"cmd": "samples", "axis": "a", "since": 122, "max": 50})
    );
}

#[test]
fn the_client_refuses_unknown_keys_and_reports_a_refusal() {
    let one = REPLY.replace('\n', "");
    let in_sample = one.replacen("\"k\":120", "\"k\":120,\"jerk\":1", 1);
    assert!(matches!(
        parse_reply(&in_sample),
        Err(SamplesError::Shape(_))
    ));
    let at_top = one.replacen("\"next\"", "\"more\":1,\"next\"", 1);
    assert!(matches!(parse_reply(&at_top), Err(SamplesError::Shape(_))));
    let missing = one.replacen("\"m_law\":0.42,", "", 1);
    assert!(matches!(parse_reply(&missing), Err(SamplesError::Shape(_))));
    assert_eq!(
        parse_reply(r#"{"ok":false,"error":"no axis \"z\""}"#),
        Err(SamplesError::Refused("no axis \"z\"".into()))
    );
}

#[test]
fn watch_refuses_without_a_terminal_before_connecting() {
    // stdout is a pipe here; the socket does not exist: the terminal is what is refused.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(["ctl", "--socket", "/nonexistent/fracaxis.sock", "watch"])
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "nothing drawn on a pipe");
    assert!(
        err.contains("needs a terminal") && err.contains("ctl status --json"),
        "{err}"
    );
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(["ctl", "watch", "--window", "-1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--window"));
}
