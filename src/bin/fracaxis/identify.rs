//! `fracaxis identify`: J, B (and a Coulomb torque c) of the axis from a recorded move, by output
//! error ([`fracaxis::identify`]); with `--model rigid-delay | two-mass` and `--frf`, the
//! transport delay and the shaft's resonance from a measured response
//! ([`fracaxis::identify::frequency`]); printed with standard errors and as the `[plant]`
//! tables to paste.

use std::path::PathBuf;

use fracaxis::config::{Config, TorqueApply};
use fracaxis::daemon::records::CSV_COLUMNS;
use fracaxis::identify::frequency::{fit_frf, FrfData, FrfFit, FrfOptions, Model};
use fracaxis::identify::{identify, IdentifyError, IdentifyOptions, Record};

use crate::output::CliResult;

/// Identify the plant — inertia J, viscous damping B and, with --friction, a Coulomb torque c —
/// from a move the daemon recorded; with --model rigid-delay or two-mass, a transport delay and a
/// shaft's resonance from a measured frequency response (--frf).
///
/// Models (--model): rigid (the default): J θ'' + B θ' [+ c·sign θ'] = M, from a move record
/// (--record) by the time-domain fit below, or from a response. rigid-delay: the same with the
/// torque delayed by τ. two-mass: the motor J_m and a load J_l = J − J_m behind a shaft of
/// stiffness k and damping d (the encoder on the motor), with the delay: fitted as the
/// anti-resonance f_a = √(k/J_l)/2π, the resonance f_r = √(k(1/J_m + 1/J_l))/2π and the mode's
/// damping ratio ζ.
///
/// Which input determines what: a move record (a trapezoid, `ctl identify`'s multisine around the
/// crossover) determines J, B and c, but its spectrum falls as 1/ω² and holds next to nothing at a
/// shaft's resonance or where a fraction of a millisecond of delay shows, so rigid-delay and
/// two-mass are refused from a record alone. They take a measured response: run `fracaxis ctl
/// bode --excite torque --band W1:W2 --out DIR` with a band that holds the anti-resonance and the
/// resonance (up to half the Nyquist frequency, π/(2T_s) rad/s) and give --frf DIR/bode.csv (or
/// `bode --record --out DIR`'s DIR/measured.csv; --frf may be given again for a second band). The
/// response determines J and the delay and the shaft where the band holds them; B shows only near
/// ω = B/J, far below such a band, so it is held: at --damping B, or at the time-domain fit of the
/// move record given with --record (both inputs together: B from the record, the rest from the
/// response), else the fit is refused. What the data do not determine (a standard error above 5 %,
/// or a resonance outside the band) is refused with the measurement to make.
///
/// The response fit: the plant as the loop sees it, exactly (the zero-order hold of each cycle's
/// torque, the delay of any length, [drive].torque_apply's whole periods), fitted by
/// Levenberg–Marquardt to every point's complex logarithm ln(P_model/P_measured) (magnitude in
/// nepers, phase in radians), each weighted by √(γ²/(1 − γ²)) of its coherence γ²; points below
/// --min-coherence are left out. The period and torque_apply come from --config (the config the
/// loop ran with) or --period / --torque-apply.
///
/// The drive's current loop: a first-order current loop of bandwidth f_c lags the torque by
/// atan(f/f_c), which below f_c is a delay of 1/(2π f_c) (0.16 ms at 1 kHz). With
/// --current-bandwidth F the model has that lag and τ is the transport delay alone; without it
/// the fitted τ is the effective delay, transport delay plus current loop. [plant] has no current
/// loop, so the table to paste carries the effective delay either way.
///
/// Model: J θ'' + B θ' + c·sign θ' = M, with stiction at θ' = 0 (at rest the axis stays while
/// |M| ≤ c). The recorded torque M_k is held over one period (zero-order hold), from instant k
/// (--torque-apply on-receipt) or k+1 (next-sync), as the drive was configured
/// ([drive].torque_apply).
///
/// Method (move records): output error. The model's θ is simulated from the recorded M, exactly (closed-form ZOH,
/// the stops found in closed form), and Σ(θ_sim − θ_rec)² is minimised over J, B (and c) by
/// Levenberg–Marquardt, from an equation-error starting guess. The record is cut into segments of
/// --segment seconds, each simulated from its own fitted initial position and speed (multiple
/// shooting), so that no drift of the free integrator over a long record dominates the fit.
/// Equation error alone (least squares on differences of θ) is biased by the encoder's noise:
/// a few % on J; output error is not (on simulated records with ±½ count noise, J and B within
/// 10⁻⁵ relative, with friction too).
///
/// Standard errors are σ²(AᵀA)⁻¹ at the optimum (A the Jacobian of the residuals); the rms
/// residual should be near the encoder's noise (≈ 0.4 count): much more means the model does not
/// fit (friction not fitted, wrong --torque-apply, a load that changes).
///
/// The record: a CSV with a header naming at least the columns t (s), theta (rad) and M (N·m),
/// found by name; other columns are ignored and may be empty. The daemon's move records and
/// `fracaxis sim --out`'s CSVs are such records (columns listed below). The t column must be
/// uniformly spaced (a record with missing samples is refused). A record that does not excite
/// the plant (axis at rest, too short, torque constant, parameters not determined) is refused
/// with what move to make: `fracaxis ctl identify`, or a move with acceleration, a cruise of
/// about the mechanical time constant J/B, and deceleration.
#[derive(clap::Args, Debug)]
#[command(after_help = AFTER_HELP.as_str())]
pub struct Args {
    /// The move record (a CSV with at least the columns t, theta, M).
    #[arg(long, value_name = "FILE.csv", required_unless_present = "frf")]
    record: Option<PathBuf>,
    /// The model: rigid, rigid-delay (with a transport delay) or two-mass (with a shaft's
    /// resonance and the delay); the last two need --frf.
    #[arg(long, value_name = "MODEL", default_value = "rigid", value_parser = ["rigid", "rigid-delay", "two-mass"])]
    model: String,
    /// A measured response: `ctl bode`'s DIR/bode.csv or `bode --record --out`'s measured.csv
    /// (columns w_rad_s, p_db, p_deg, coherence); again for another band.
    #[arg(long, value_name = "FILE.csv")]
    frf: Vec<PathBuf>,
    /// The configuration the loop ran with: its [controller].period and [drive].torque_apply
    /// (for --frf).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Sample period, s (default: the t column's spacing; with --frf, --config's period).
    #[arg(long, value_name = "S")]
    period: Option<f64>,
    /// When the drive applied each torque: on receipt (from instant k) or at the next SYNC
    /// (from k+1); as [drive].torque_apply was when the move was recorded (default: --config's,
    /// else on-receipt).
    #[arg(long, value_name = "WHEN", value_parser = ["on-receipt", "next-sync"])]
    torque_apply: Option<String>,
    /// The drive's current-loop bandwidth, Hz, modelled as a first-order lag (--frf); without
    /// it the fitted delay is the effective one.
    #[arg(long, value_name = "HZ")]
    current_bandwidth: Option<f64>,
    /// Hold B at this value, N·m·s/rad (--frf; a response above ω = B/J does not determine it).
    #[arg(long, value_name = "B")]
    damping: Option<f64>,
    /// Leave out the measured points of lower coherence (--frf).
    #[arg(long, value_name = "G", default_value_t = 0.5)]
    min_coherence: f64,
    /// Fit a Coulomb friction torque c (with stiction) as well.
    #[arg(long)]
    friction: bool,
    /// Length of the multiple-shooting segments, s.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    segment: f64,
    /// Print one JSON object: {"inertia","damping","coulomb","stderr":{…},"rms_rad","samples"};
    /// with --frf {"model","inertia","damping","damping_held","transport_delay",
    /// "effective_delay","current_bandwidth","anti_resonance_hz","resonance_hz","zeta",
    /// "load":{"inertia","stiffness","damping"},"stderr":{…},"points","band","rms_db","rms_deg"}
    /// (null where the model has none), and "record":{…} of --record's fit.
    #[arg(long)]
    json: bool,
}

/// The examples, and the record's columns from the one list that writes them.
static AFTER_HELP: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    format!(
        "Examples:
  fracaxis sim --config config/pid.toml --out target/sim    # offline: a simulated move
  fracaxis identify --record target/sim/pid.csv             # J, B of config/pid.toml's [plant]
  fracaxis ctl move 80 --record 2                           # on the axis (or: fracaxis ctl identify)
  fracaxis identify --record move.csv --friction --torque-apply next-sync --json
  fracaxis ctl bode --excite torque --band 250:1500 --out shaft     # on the axis: the response
  fracaxis identify --model two-mass --frf shaft/bode.csv --config axis.toml --record move.csv
  fracaxis identify --model rigid-delay --frf shaft/bode.csv --config axis.toml --damping 1.45e-3 --current-bandwidth 1000

A move record's columns (the daemon's, and sim --out's): {}.
The text output ends with the [plant] table (and [plant.load], transport_delay) to paste into
the configuration.",
        CSV_COLUMNS.join(",")
    )
});

fn torque_apply_of(word: &str) -> TorqueApply {
    match word {
        "next-sync" => TorqueApply::NextSync,
        _ => TorqueApply::OnReceipt,
    }
}

pub fn run(a: Args) -> CliResult {
    let model = Model::parse(&a.model)?;
    if a.frf.is_empty() {
        if model != Model::Rigid {
            return Err(format!(
                "--model {} needs a measured response (--frf): a move record's spectrum falls as 1/ω² and does not determine a delay of a fraction of a period or a shaft's resonance; \
                 measure it with `fracaxis ctl bode --excite torque --band W1:W2 --out DIR` (a band holding the resonance, up to π/(2T_s) rad/s) and give --frf DIR/bode.csv --config FILE (and this --record for B)",
                model.word()
            )
            .into());
        }
        for (given, name) in [
            (a.config.is_some(), "--config"),
            (a.current_bandwidth.is_some(), "--current-bandwidth"),
            (a.damping.is_some(), "--damping"),
        ] {
            if given {
                return Err(format!("{name} is for a measured response (--frf); a move record's fit uses --period and --torque-apply").into());
            }
        }
        let record = a.record.clone().unwrap_or_default();
        return run_record(&a, &record);
    }
    run_frf(&a, model)
}

/// The time-domain fit of `record` (today's `identify --record`).
fn fit_record(
    a: &Args,
    record: &std::path::Path,
    torque_apply: TorqueApply,
) -> Result<fracaxis::identify::Identified, String> {
    let rec = Record::read(record).map_err(|e| e.to_string())?;
    let opts = IdentifyOptions {
        period: a.period,
        torque_apply,
        friction: a.friction,
        segment: a.segment,
    };
    identify(&rec, &opts).map_err(|e| format!("{}: {e}", record.display()))
}

fn run_record(a: &Args, record: &std::path::Path) -> CliResult {
    let torque_apply = torque_apply_of(a.torque_apply.as_deref().unwrap_or("on-receipt"));
    let r = fit_record(a, record, torque_apply)?;
    let j = r.plant.inertia;
    let b = r.plant.damping;
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "inertia": j,
                "damping": b,
                "coulomb": r.coulomb,
                "stderr": {
                    "inertia": r.stderr.inertia,
                    "damping": r.stderr.damping,
                    "coulomb": r.stderr.coulomb,
                },
                "rms_rad": r.rms_rad,
                "samples": r.samples,
            })
        );
        return Ok(());
    }
    let pct = |se: f64, v: f64| {
        if v != 0.0 {
            format!("{:.2e} %", 100.0 * se / v.abs())
        } else {
            "—".into()
        }
    };
    println!(
        "{}: {} samples at {} s ({:.3} s), torque applied {}, {} segment(s), {} iterations",
        record.display(),
        r.samples,
        r.period,
        r.samples as f64 * r.period,
        match torque_apply {
            TorqueApply::OnReceipt => "on receipt",
            TorqueApply::NextSync => "at the next SYNC",
        },
        r.segments,
        r.iterations
    );
    println!(
        "J = {j:.6e} kg·m²      ± {:.2e} ({})",
        r.stderr.inertia,
        pct(r.stderr.inertia, j)
    );
    println!(
        "B = {b:.6e} N·m·s/rad  ± {:.2e} ({})",
        r.stderr.damping,
        pct(r.stderr.damping, b)
    );
    if let (Some(c), Some(se)) = (r.coulomb, r.stderr.coulomb) {
        println!("c = {c:.6e} N·m        ± {se:.2e} ({})", pct(se, c));
    }
    if b > 0.0 {
        println!("J/B = {:.4} s (mechanical time constant)", j / b);
    }
    println!(
        "rms residual {:.3e} rad ({:.2} counts at 2^20/rev)",
        r.rms_rad,
        r.rms_rad * 1048576.0 / std::f64::consts::TAU
    );
    println!(
        "equation-error start: J = {:.4e}, B = {:.4e}{}",
        r.start.0.inertia,
        r.start.0.damping,
        r.start
            .1
            .map(|c| format!(", c = {c:.4e}"))
            .unwrap_or_default()
    );
    println!();
    println!("[plant]");
    println!(
        "inertia = {j:.6e}   # J, kg·m² (± {:.1e})",
        r.stderr.inertia
    );
    println!(
        "damping = {b:.6e}   # B, N·m·s/rad (± {:.1e})",
        r.stderr.damping
    );
    if let Some(c) = r.coulomb {
        println!("# coulomb = {c:.6e}   # c, N·m: fitted; the control tools' plant model has no Coulomb term");
    }
    Ok(())
}

/// `--frf`: the response fit, B held from --damping or --record's fit.
fn run_frf(a: &Args, model: Model) -> CliResult {
    let config = match &a.config {
        Some(p) => Some(Config::load(p).map_err(|e| format!("{}: {e}", p.display()))?),
        None => None,
    };
    let period = a
        .period
        .or(config.as_ref().map(|c| c.controller.period))
        .ok_or("--frf needs the loop's period: --config FILE (the configuration it ran with) or --period S")?;
    let torque_apply = match (&a.torque_apply, &config) {
        (Some(w), _) => torque_apply_of(w),
        (None, Some(c)) => c.drive.torque_apply,
        (None, None) => TorqueApply::OnReceipt,
    };
    let mut data = FrfData::default();
    for f in &a.frf {
        let text =
            std::fs::read_to_string(f).map_err(|e| format!("cannot read {}: {e}", f.display()))?;
        let d = FrfData::from_csv(&text).map_err(|e| format!("{}: {e}", f.display()))?;
        data.extend(&d);
    }
    // B: --damping, else the record's time-domain fit.
    let from_record = match &a.record {
        Some(r) => Some(fit_record(a, r, torque_apply)?),
        None => None,
    };
    let damping = a.damping.or(from_record.as_ref().map(|r| r.plant.damping));
    let opts = FrfOptions {
        model,
        period,
        whole_periods: match torque_apply {
            TorqueApply::OnReceipt => 0,
            TorqueApply::NextSync => 1,
        },
        current_bandwidth: a.current_bandwidth,
        damping,
        min_coherence: a.min_coherence,
    };
    let files = a
        .frf
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ");
    let f = fit_frf(&data, &opts).map_err(|e: IdentifyError| format!("{files}: {e}"))?;
    if a.json {
        let res = f.resonance;
        let se = f.stderr;
        println!(
            "{}",
            serde_json::json!({
                "model": model.word(),
                "inertia": f.plant.inertia,
                "damping": f.plant.damping,
                "damping_held": f.damping_held,
                "transport_delay": (model != Model::Rigid).then_some(f.delay),
                "effective_delay": (model != Model::Rigid).then_some(f.effective_delay),
                "current_bandwidth": f.current_bandwidth,
                "anti_resonance_hz": res.map(|r| r.anti_hz),
                "resonance_hz": res.map(|r| r.resonance_hz),
                "zeta": res.map(|r| r.zeta),
                "load": res.map(|r| serde_json::json!({
                    "inertia": r.load.inertia,
                    "stiffness": r.load.stiffness,
                    "damping": r.load.damping,
                })),
                "stderr": {
                    "inertia": se.inertia,
                    "damping": se.damping,
                    "transport_delay": se.delay,
                    "anti_resonance_hz": se.anti_hz,
                    "resonance_hz": se.resonance_hz,
                    "zeta": se.zeta,
                    "load": res.map(|_| serde_json::json!({
                        "inertia": se.load_inertia,
                        "stiffness": se.stiffness,
                        "damping": se.shaft_damping,
                    })),
                },
                "points": f.points,
                "band": f.band,
                "rms_db": f.rms_db,
                "rms_deg": f.rms_deg,
                "record": from_record.as_ref().map(|r| serde_json::json!({
                    "inertia": r.plant.inertia,
                    "damping": r.plant.damping,
                    "coulomb": r.coulomb,
                    "stderr": {"inertia": r.stderr.inertia, "damping": r.stderr.damping, "coulomb": r.stderr.coulomb},
                })),
            })
        );
        return Ok(());
    }
    print_frf(
        &f,
        &files,
        period,
        torque_apply,
        from_record.as_ref(),
        a.damping.is_some(),
    );
    Ok(())
}

fn pm(v: f64, se: f64) -> String {
    if v != 0.0 {
        format!("± {se:.2e} ({:.2} %)", 100.0 * se / v.abs())
    } else {
        format!("± {se:.2e}")
    }
}

/// A delay in ms with its standard error.
fn pm_ms(v: f64, se: f64) -> String {
    format!(
        "± {:.4} ms ({:.2} %)",
        1e3 * se,
        100.0 * se / v.abs().max(1e-300)
    )
}

fn print_frf(
    f: &FrfFit,
    files: &str,
    period: f64,
    torque_apply: TorqueApply,
    record: Option<&fracaxis::identify::Identified>,
    damping_given: bool,
) {
    let j = f.plant.inertia;
    let b = f.plant.damping;
    println!(
        "{files}: {} model fitted to {} points over {:.2} … {:.2} rad/s ({:.2} … {:.2} Hz) at T_s = {period} s, torque applied {}",
        f.model.word(),
        f.points,
        f.band[0],
        f.band[1],
        f.band[0] / std::f64::consts::TAU,
        f.band[1] / std::f64::consts::TAU,
        match torque_apply {
            TorqueApply::OnReceipt => "on receipt",
            TorqueApply::NextSync => "at the next SYNC",
        },
    );
    if let Some(r) = record {
        println!(
            "the move record's time-domain fit: J = {:.6e} kg·m² ± {:.2e}, B = {:.6e} N·m·s/rad ± {:.2e}",
            r.plant.inertia, r.stderr.inertia, r.plant.damping, r.stderr.damping
        );
    }
    println!("J = {j:.6e} kg·m²      {}", pm(j, f.stderr.inertia));
    match f.stderr.damping {
        Some(se) => println!("B = {b:.6e} N·m·s/rad  {}", pm(b, se)),
        None => println!(
            "B = {b:.6e} N·m·s/rad  held ({}: the response does not determine it)",
            if damping_given {
                "--damping"
            } else {
                "the move record's fit"
            }
        ),
    }
    if let Some(se) = f.stderr.delay {
        match f.current_bandwidth {
            Some(fc) => {
                println!(
                    "τ = {:.4} ms transport delay {}, with the current loop of {fc} Hz modelled",
                    1e3 * f.delay,
                    pm_ms(f.delay, se)
                );
                println!(
                    "effective delay τ + 1/(2π f_c) = {:.4} ms (what a model without the current loop, [plant]'s, takes)",
                    1e3 * f.effective_delay
                );
            }
            None => println!(
                "τ = {:.4} ms effective delay {} (the transport delay plus the drive's current loop, ≈ 1/(2π f_c), which is not modelled: give --current-bandwidth to separate them)",
                1e3 * f.delay,
                pm_ms(f.delay, se)
            ),
        }
    }
    if let Some(r) = f.resonance {
        let se = f.stderr;
        println!(
            "anti-resonance f_a = {:.3} Hz {}",
            r.anti_hz,
            pm(r.anti_hz, se.anti_hz.unwrap_or(0.0))
        );
        println!(
            "resonance      f_r = {:.3} Hz {}",
            r.resonance_hz,
            pm(r.resonance_hz, se.resonance_hz.unwrap_or(0.0))
        );
        println!(
            "mode damping   ζ   = {:.4} {}",
            r.zeta,
            pm(r.zeta, se.zeta.unwrap_or(0.0))
        );
        println!(
            "J_l = {:.4e} kg·m² (J_l/J = {:.3}), k = {:.4e} N·m/rad, d = {:.4e} N·m·s/rad",
            r.load.inertia,
            r.load.inertia / j,
            r.load.stiffness,
            r.load.damping
        );
    }
    println!(
        "rms misfit {:.3} dB, {:.2}° (unweighted, over the points used)",
        f.rms_db, f.rms_deg
    );
    println!();
    println!("[plant]");
    println!(
        "inertia = {j:.6e}   # J, kg·m² (± {:.1e})",
        f.stderr.inertia
    );
    match f.stderr.damping {
        Some(se) => println!("damping = {b:.6e}   # B, N·m·s/rad (± {se:.1e})"),
        None => println!("damping = {b:.6e}   # B, N·m·s/rad (held)"),
    }
    if f.stderr.delay.is_some() {
        let d = f.effective_delay;
        if d < period {
            println!(
                "transport_delay = {d:.6e}   # s{}",
                if f.current_bandwidth.is_some() {
                    " (the transport delay plus the current loop's 1/(2π f_c): [plant] has no current loop)"
                } else {
                    " (effective: transport delay and current loop)"
                }
            );
        } else {
            println!(
                "# transport_delay: the effective delay {d:.6e} s is not below the period {period} s; [plant] takes whole periods as [drive].torque_apply and the rest as transport_delay"
            );
        }
    }
    if let Some(r) = f.resonance {
        println!();
        println!("[plant.load]");
        println!(
            "inertia = {:.6e}   # J_l, kg·m² (± {:.1e})",
            r.load.inertia,
            f.stderr.load_inertia.unwrap_or(0.0)
        );
        println!(
            "stiffness = {:.6e}   # k, N·m/rad (± {:.1e})",
            r.load.stiffness,
            f.stderr.stiffness.unwrap_or(0.0)
        );
        println!(
            "damping = {:.6e}   # d, N·m·s/rad (± {:.1e})",
            r.load.damping,
            f.stderr.shaft_damping.unwrap_or(0.0)
        );
    }
}
