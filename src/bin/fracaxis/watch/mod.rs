//! `fracaxis ctl watch`: a live terminal view of the running loop, drawn with ratatui over
//! crossterm (so it works over SSH).
//!
//! One connection to the control socket: `samples` (from the last reply's `next` on) every
//! ~100 ms and `status` every ~0.5 s per axis, `gains` when the gains in force change (for the
//! margins, if the daemon reports them); keys send the same `move`, `stop` and `home` requests
//! as `ctl`. The terminal is put back (raw mode off, main screen, cursor shown) on every way out:
//! `q`, an error, a panic, SIGINT/SIGTERM/SIGHUP. This module owns the terminal and the socket;
//! what is drawn is [`view::render`], a pure function of [`state::WatchState`].

pub mod sample;
pub mod state;
pub mod view;

use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crossterm::event::{self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use crossterm::terminal::{self, EnterAlternateScreen, LeaveAlternateScreen};
use fracaxis::axis::service::AxisStatus;
use fracaxis::daemon::protocol::Request;
use ratatui::backend::CrosstermBackend;
use ratatui::Terminal;
use serde_json::Value;

use fracaxis::config::{AxesConfig, AxisSetup};
use fracaxis::control::gate::judge;
use fracaxis::control::sampled::SampledLoop;
use fracaxis::control::Gains;
use state::{AxisView, Margins, MarginsFrom, Prompt, WatchState};

/// How often samples are asked for.
const SAMPLES_EVERY: Duration = Duration::from_millis(100);
/// How often the status is asked for.
const STATUS_EVERY: Duration = Duration::from_millis(500);
/// Most samples asked for in one request.
const MAX_SAMPLES: usize = 4096;
/// The longest window accepted, s.
pub const MAX_WINDOW: f64 = 3600.0;

/// Set by the signal handler; the loop ends at its next turn.
static QUIT: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // An atomic store is async-signal-safe; the loop does the rest.
    QUIT.store(true, Ordering::Relaxed);
}

/// One connection to the control socket, one request line and one reply line at a time.
struct Client {
    writer: UnixStream,
    reader: BufReader<UnixStream>,
}

impl Client {
    fn new(stream: UnixStream) -> Result<Self, String> {
        let io = |e: std::io::Error| format!("setting up the control socket: {e}");
        let timeout = Some(Duration::from_secs(5));
        stream.set_read_timeout(timeout).map_err(io)?;
        stream.set_write_timeout(timeout).map_err(io)?;
        Ok(Self {
            reader: BufReader::new(stream.try_clone().map_err(io)?),
            writer: stream,
        })
    }

    /// Send `line` (newline included), return the reply line.
    fn ask(&mut self, line: &str) -> Result<String, String> {
        let io = |e: std::io::Error| format!("talking to the daemon: {e}");
        self.writer.write_all(line.as_bytes()).map_err(io)?;
        let mut reply = String::new();
        self.reader.read_line(&mut reply).map_err(io)?;
        if reply.is_empty() {
            return Err("the daemon closed the connection".into());
        }
        Ok(reply.trim_end().to_string())
    }

    /// Send `request`; the reply as JSON, or the daemon's refusal as an error.
    fn request(&mut self, request: &Request) -> Result<Result<Value, String>, String> {
        let line = self.ask(&request.to_line())?;
        let v: Value = serde_json::from_str(&line)
            .map_err(|e| format!("the daemon's reply is not JSON ({e}): {line}"))?;
        if v["ok"] == Value::Bool(true) {
            Ok(Ok(v))
        } else {
            Ok(Err(v["error"]
                .as_str()
                .unwrap_or("no reason given")
                .to_string()))
        }
    }
}

fn status_of(v: &Value) -> Result<AxisStatus, String> {
    serde_json::from_value(v.clone()).map_err(|e| format!("unexpected status ({e}): {v}"))
}

/// The axes to watch: `axis` alone, or every axis the daemon drives.
fn discover(client: &mut Client, axis: Option<String>) -> Result<Vec<AxisView>, String> {
    let reply = client
        .request(&Request::Status { axis: axis.clone() })?
        .map_err(|why| format!("the daemon refused: {why}"))?;
    if let Some(all) = reply.get("axes").and_then(Value::as_object) {
        let mut axes = Vec::new();
        for (name, s) in all {
            let mut a = AxisView::new(name, true);
            a.status = Some(status_of(s)?);
            axes.push(a);
        }
        return Ok(axes);
    }
    let mut a = match &axis {
        Some(n) => AxisView::new(n, true),
        None => AxisView::new("axis", false),
    };
    a.status = Some(status_of(&reply["status"])?);
    Ok(vec![a])
}

fn name_of(a: &AxisView) -> Option<String> {
    a.named.then(|| a.name.clone())
}

/// Ask for each axis' new samples.
fn poll_samples(client: &mut Client, state: &mut WatchState) -> Result<(), String> {
    let window = state.window;
    for a in &mut state.axes {
        let line = sample::request_line(name_of(a).as_deref(), a.next, MAX_SAMPLES);
        match sample::parse_reply(&client.ask(&line)?) {
            Ok(r) => a.absorb(r, window),
            Err(e) => state.message = Some(format!("axis {}: {e}", a.name)),
        }
    }
    Ok(())
}

/// Ask for each axis' status, and its gains' margins when its gains changed: from the `gains`
/// reply if the daemon reports them, else computed from `setups` (the `--config` file's axes).
fn poll_status(
    client: &mut Client,
    state: &mut WatchState,
    setups: &[AxisSetup],
) -> Result<(), String> {
    for a in &mut state.axes {
        let axis = name_of(a);
        match client.request(&Request::Status { axis: axis.clone() })? {
            Ok(v) => a.status = Some(status_of(&v["status"])?),
            Err(why) => state.message = Some(format!("status of {}: {why}", a.name)),
        }
        let gains = a.status.as_ref().map(|s| s.gains);
        if let (Some(g), true) = (gains, gains != a.margins_of) {
            a.margins = match client.request(&Request::Gains { axis })? {
                Ok(v) => v
                    .get("margins")
                    .and_then(|m| serde_json::from_value::<Margins>(m.clone()).ok()),
                Err(_) => None,
            }
            .or_else(|| local_margins(setups, &a.name, &g));
            a.margins_of = gains;
        }
    }
    Ok(())
}

/// The sampled margins of `gains` on axis `name` of the `--config` file, as the daemon's gate
/// judges them (the file's `[plant]`, period, memory and torque timing); None without a file, a
/// `[plant]`, that axis, or with gains the judge refuses.
fn local_margins(setups: &[AxisSetup], name: &str, gains: &Gains) -> Option<Margins> {
    let setup = match setups {
        [one] => one,
        many => many.iter().find(|s| s.name == name)?,
    };
    let c = &setup.config;
    let plant = c.plant?;
    let v = judge(gains, &plant, SampledLoop::timing_of(c)).ok()?;
    let s = v.sampled;
    Some(Margins {
        pm_deg: s.phase_margin_deg,
        gm_db: s.gain_margin_db,
        ms: s.ms,
        crossover: s.crossover,
        from: MarginsFrom::Config,
    })
}

/// Send a command of the selected axis and say how it went on the bottom line.
fn command(client: &mut Client, state: &mut WatchState, request: Request, done: String) {
    state.message = Some(match client.request(&request) {
        Ok(Ok(_)) => done,
        Ok(Err(why)) => format!("refused: {why}"),
        Err(e) => e,
    });
}

/// What a key does; false to quit.
fn on_key(client: &mut Client, state: &mut WatchState, key: KeyEvent) -> bool {
    if key.kind != KeyEventKind::Press {
        return true;
    }
    if key.modifiers.contains(KeyModifiers::CONTROL) && key.code == KeyCode::Char('c') {
        return false;
    }
    let Some(a) = state.axes.get(state.selected) else {
        return !matches!(key.code, KeyCode::Char('q'));
    };
    let (name, axis) = (a.name.clone(), name_of(a));
    if let Some(Prompt::MoveTarget(typed)) = &mut state.prompt {
        match key.code {
            KeyCode::Esc => state.prompt = None,
            KeyCode::Backspace => {
                typed.pop();
            }
            KeyCode::Char(c) if c.is_ascii_digit() || "+-.eE".contains(c) => typed.push(c),
            KeyCode::Enter => {
                let text = typed.clone();
                state.prompt = None;
                match text.parse::<f64>() {
                    Ok(target) if target.is_finite() => command(
                        client,
                        state,
                        Request::Move {
                            target: Some(target),
                            targets: None,
                            together: false,
                            record: None,
                            axis,
                        },
                        format!("moving {name} to {target} rad"),
                    ),
                    _ => state.message = Some(format!("{text:?} is not a number of radians")),
                }
            }
            _ => {}
        }
        return true;
    }
    match key.code {
        KeyCode::Char('q') | KeyCode::Esc => return false,
        KeyCode::Char('m') => state.prompt = Some(Prompt::MoveTarget(String::new())),
        KeyCode::Char('s') => command(
            client,
            state,
            Request::Stop { axis },
            format!("stopping {name}"),
        ),
        KeyCode::Char('h') => command(
            client,
            state,
            Request::Home { axis },
            format!("zero requested on {name} (taken if it holds)"),
        ),
        KeyCode::Tab | KeyCode::Right => state.next_axis(),
        KeyCode::BackTab | KeyCode::Left => state.previous_axis(),
        _ => {}
    }
    true
}

/// The terminal in raw mode on the alternate screen; put back when dropped.
struct Screen;

fn restore() {
    let _ = terminal::disable_raw_mode();
    let _ = crossterm::execute!(
        std::io::stdout(),
        LeaveAlternateScreen,
        crossterm::cursor::Show
    );
}

impl Screen {
    fn enter() -> Result<Self, String> {
        terminal::enable_raw_mode()
            .map_err(|e| format!("cannot put the terminal in raw mode: {e}"))?;
        let screen = Screen;
        crossterm::execute!(
            std::io::stdout(),
            EnterAlternateScreen,
            crossterm::cursor::Hide
        )
        .map_err(|e| format!("cannot set up the terminal: {e}"))?;
        Ok(screen)
    }
}

impl Drop for Screen {
    fn drop(&mut self) {
        restore();
    }
}

fn install_handlers() -> Result<(), String> {
    use nix::sys::signal::{sigaction, SaFlags, SigAction, SigHandler, SigSet, Signal};
    let action = SigAction::new(
        SigHandler::Handler(on_signal),
        SaFlags::empty(),
        SigSet::empty(),
    );
    for s in [Signal::SIGINT, Signal::SIGTERM, Signal::SIGHUP] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { sigaction(s, &action) }.map_err(|e| format!("cannot handle {s}: {e}"))?;
    }
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        restore();
        previous(info);
    }));
    Ok(())
}

/// Run the view until `q`, a signal or an error.
/// `connect` opens the control socket (after the arguments and the terminal are checked);
/// `config` is the `--config` file, for the margins when the daemon does not report them.
pub fn run(
    socket: &Path,
    connect: impl FnOnce() -> Result<UnixStream, String>,
    config: Option<&Path>,
    axis: Option<String>,
    window: f64,
) -> Result<(), String> {
    if !(window.is_finite() && window > 0.0 && window <= MAX_WINDOW) {
        return Err(format!(
            "--window must be > 0 and at most {MAX_WINDOW} s, got {window}"
        ));
    }
    if !std::io::stdout().is_terminal() {
        return Err("ctl watch draws a live view and needs a terminal on stdout; for scripts and pipes use `fracaxis ctl status --json` (numbers) or `fracaxis ctl scope` (a triggered capture)".into());
    }
    let setups = match config {
        Some(p) => AxesConfig::load(p).map_err(|e| e.to_string())?.axes,
        None => Vec::new(),
    };
    let mut client = Client::new(connect()?)?;
    let axes =
        discover(&mut client, axis).map_err(|e| format!("{e} (daemon on {})", socket.display()))?;
    let mut state = WatchState::new(axes, window);
    // The margins of the gains in force before the first frame.
    poll_status(&mut client, &mut state, &setups)?;
    install_handlers()?;
    let _screen = Screen::enter()?;
    let mut term = Terminal::new(CrosstermBackend::new(std::io::stdout()))
        .map_err(|e| format!("cannot set up the terminal: {e}"))?;
    let (mut next_samples, mut next_status) = (Instant::now(), Instant::now() + STATUS_EVERY);
    while !QUIT.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= next_samples {
            poll_samples(&mut client, &mut state)?;
            next_samples = now + SAMPLES_EVERY;
        }
        if now >= next_status {
            poll_status(&mut client, &mut state, &setups)?;
            next_status = now + STATUS_EVERY;
        }
        term.draw(|f| view::render(f, &state))
            .map_err(|e| format!("drawing: {e}"))?;
        let wait = next_samples
            .min(next_status)
            .saturating_duration_since(Instant::now());
        if event::poll(wait).map_err(|e| format!("reading the keyboard: {e}"))? {
            match event::read().map_err(|e| format!("reading the keyboard: {e}"))? {
                Event::Key(key) if !on_key(&mut client, &mut state, key) => break,
                _ => {}
            }
        }
    }
    Ok(())
}
