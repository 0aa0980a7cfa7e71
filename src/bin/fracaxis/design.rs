//! `fracaxis design`: a PID from the plant, placed on the sampled loop, then the ρ rule.

use std::path::PathBuf;

use fracaxis::control::design::{admitted_rho, design_pid, fractional_admitted, DesignSpec};
use fracaxis::control::filter::{FilterSpec, Notch, MAX_NOTCHES};
use fracaxis::control::notch_rule::{propose_notch, NotchProposal};
use fracaxis::control::sampled::torque_delay;
use fracaxis::control::tuning::{rho_max, tune};
use fracaxis::control::{
    gate, Criterion, Gains, GateRefusal, LoopTiming, PidGains, SampledLoop, SampledReport, TuneSpec,
};
use fracaxis::plant::Plant;

use crate::configs::write_with_gains_and_filter;
use crate::output::{ensure_dir, gains_json, gains_line, AxisChoice, CliResult};

/// Design a PID for the configuration's `[plant]` on the loop as it runs, then PII½DD½ C_H and
/// C_L from it by the ρ rule, each judged by the daemon's gain gate.
///
/// The rule: the sampled loop L(e^{jωT_s}) — the PID as discretised (integral T_s·Σe, derivative
/// (e_k − e_{k−1})/T_s), the exact zero-order-hold plant (with `[plant].transport_delay` and
/// `[plant.load]` where given), `[controller].period` and
/// `[drive].torque_apply` — crosses 0 dB at --crossover with --phase-margin, with the integral
/// corner K_i/K_p = ω_c/--corner-ratio. K_p and K_d follow exactly from that one complex equation.
/// Without --crossover: the fastest crossover whose sampled loop is stable with
/// M_s ≤ `[safety].max_sensitivity`, whose PID the ρ rule accepts (real zeros, ρ < ρ_max) and
/// whose C_H and C_L the gain gate admits — at --rho if given; without it at 4, unless the ρ it
/// falls back to (below, as at an explicit --crossover) admits a crossover more than twice as
/// fast. The design is verified by the sampled loop's own margins.
///
/// ρ: --rho if given; otherwise the paper's 4 where its C_H and C_L pass the gate, else the
/// largest ρ in (1, ρ_max) found whose C_H and C_L do (said so). Every design printed carries the
/// gate's verdict — `fracaxis run` and a SIGHUP reload admit a gain set only if the continuous
/// loop is stable, the sampled loop (with `[controller].memory` taps) is stable and its M_s ≤
/// `[safety].max_sensitivity`.
///
/// A notch for the load's resonance: when `[plant.load]` puts a resonance below 0.9 × Nyquist
/// that lifts the plant more than 3 dB above the rigid one, design adds a `[controller.filter]`
/// notch at f_r = √(k(1/J_m + 1/J_l))/2π, as deep as that lift (so |L| at the resonance is no
/// higher than the rigid loop's; within −40…−3 dB) and twice the mode's half-power band wide
/// (4ζ_r f_r, at least f_r/10), and designs the gains with it in the loop; it prints the notch
/// and each design's margins and M_s without it. A filter already in the config is kept: if one
/// of its notches covers f_r nothing is added, else the notch is added to it (said so either
/// way). --no-notch designs with the config's filter as it is.
///
/// With --out DIR: pid.toml, piidd-h.toml, piidd-l.toml (the input's other tables kept, the
/// gate's verdict in each header), ready for `fracaxis sim`, `bode`, `stability`. When the ρ rule
/// cannot give C_H and C_L, only pid.toml is written, the output says why, and the exit status
/// is 1.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis design --config config/pid.toml --crossover 35 --phase-margin 60 --out target/design\n  fracaxis design --config config/pid.toml --phase-margin 45\n  fracaxis design --config config/two-mass.toml --crossover 35 --out target/design-two-mass   (a notch for the shaft's resonance)"
)]
pub struct Args {
    /// Configuration with `[plant]` (its controller gains are ignored).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    #[command(flatten)]
    axis: AxisChoice,
    /// The sampled loop's gain crossover, rad/s (default: the fastest admissible).
    #[arg(long, value_name = "W")]
    crossover: Option<f64>,
    /// Phase margin at the crossover, degrees.
    #[arg(long, value_name = "P", default_value_t = DesignSpec::default().phase_margin_deg)]
    phase_margin: f64,
    /// r in K_i = K_p·ω_c/r: the integral corner a factor r below the crossover (100: with
    /// r = 30 the PID's zeros lie less than ρ² = 16 apart at a 60° margin and ρ = 4 cannot follow).
    #[arg(long, value_name = "R", default_value_t = DesignSpec::default().corner_ratio)]
    corner_ratio: f64,
    /// ρ of the ρ rule for C_H and C_L (default: 4 where the gate admits its C_H and C_L, else the
    /// largest ρ found that it does).
    #[arg(long, value_name = "RHO")]
    rho: Option<f64>,
    /// Do not add a notch for `[plant.load]`'s resonance (the config's filter is used as it is).
    #[arg(long)]
    no_notch: bool,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Write pid.toml, piidd-h.toml and piidd-l.toml into DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// The paper's ρ.
pub(crate) const PAPER_RHO: f64 = 4.0;

fn report_json(r: &SampledReport) -> serde_json::Value {
    serde_json::json!({
        "stable": r.stable, "ms": r.ms, "phase_margin": r.phase_margin_deg,
        "crossover": r.crossover, "gain_margin_db": r.gain_margin_db,
        "spectral_radius": r.spectral_radius,
    })
}

/// ρ for the ρ rule from `pid`: `asked` if given; else the paper's 4 where the gate admits its
/// C_H and C_L; else the largest ρ in (1, ρ_max) whose C_H and C_L it admits (with the note
/// saying so); else 4 (the rule's error is reported by the caller). Shared with `ctl autotune`.
pub(crate) fn choose_rho(
    pid: &PidGains,
    asked: Option<f64>,
    plant: &Plant,
    timing: LoopTiming,
    max_ms: f64,
) -> (f64, Option<String>) {
    match asked {
        Some(r) => (r, None),
        None if fractional_admitted(pid, PAPER_RHO, plant, timing, max_ms) => {
            (PAPER_RHO, None)
        }
        None => match admitted_rho(pid, plant, timing, max_ms) {
            Some(r) => (
                r,
                Some(format!(
                    "ρ = {r}: the paper's ρ = 4 {} for this PID; ρ = {r} is the largest found in (1, ρ_max) whose C_H and C_L the gain gate admits (give --rho to choose another)",
                    match rho_max(pid) {
                        Ok(m) if PAPER_RHO >= m => format!("is outside (1, ρ_max = {m:.3})"),
                        _ => "gives a C_H or C_L the gain gate refuses".into(),
                    }
                )),
            ),
            None => (PAPER_RHO, None),
        },
    }
}

/// One design and the gate's verdict on it.
struct Design {
    file: &'static str,
    name: String,
    gains: Gains,
    report: SampledReport,
    /// `None`: admitted; else why the daemon would refuse it.
    refusal: Option<GateRefusal>,
    /// The same gains on the loop without the notch added (`None`: no notch added).
    without: Option<SampledReport>,
}

/// What design did about a notch for the resonance.
pub enum NotchChoice {
    /// Added to the config's filter (possibly empty).
    Added(NotchProposal),
    /// Not added, and why.
    NotAdded(String),
}

pub fn notch_line(n: &Notch) -> String {
    format!(
        "notch {:.3} Hz, depth {:.2} dB, width {:.3} Hz",
        n.frequency,
        n.depth_db,
        n.width_hz()
    )
}

pub fn filter_line(f: &FilterSpec) -> String {
    let mut parts: Vec<String> = f.notches().map(notch_line).collect();
    if let Some(lp) = f.lowpass() {
        parts.push(format!("low-pass {lp} Hz"));
    }
    if parts.is_empty() {
        "none".into()
    } else {
        parts.join("; ")
    }
}

/// The filter to design with: the config's, plus the proposed notch where the rule gives one
/// and the config's filter does not already cover the resonance.
pub fn choose_filter(
    config: &fracaxis::config::Config,
    plant: &fracaxis::plant::Plant,
    no_notch: bool,
) -> Result<(FilterSpec, NotchChoice), Box<dyn std::error::Error>> {
    let c = &config.controller;
    let existing = c.filter;
    if no_notch {
        return Ok((existing, NotchChoice::NotAdded("--no-notch".into())));
    }
    let p = match propose_notch(plant, &config.plant_dynamics, c.period) {
        Ok(p) => p,
        Err(why) => return Ok((existing, NotchChoice::NotAdded(why.to_string()))),
    };
    let fr = p.notch.frequency;
    if let Some(n) = existing
        .notches()
        .find(|n| (n.frequency - fr).abs() <= 0.5 * n.width_hz())
    {
        return Ok((
            existing,
            NotchChoice::NotAdded(format!(
                "the config's {} covers the resonance at {fr:.3} Hz: kept as it is, none added",
                notch_line(n)
            )),
        ));
    }
    let mut notches: Vec<Notch> = existing.notches().copied().collect();
    if notches.len() >= MAX_NOTCHES {
        return Ok((
            existing,
            NotchChoice::NotAdded(format!(
                "the config's filter already has {MAX_NOTCHES} notches (the most): none added for the resonance at {fr:.3} Hz"
            )),
        ));
    }
    notches.push(p.notch);
    let filter = FilterSpec::new(&notches, existing.lowpass())?;
    filter.check(c.period)?;
    Ok((filter, NotchChoice::Added(p)))
}

pub fn run(a: Args) -> CliResult {
    let config = a.axis.load(&a.config)?;
    let plant = config.plant_for("design")?;
    let c = &config.controller;
    let delay = torque_delay(config.drive.torque_apply);
    let max_ms = config.safety.max_sensitivity;
    let (filter, notch) = choose_filter(&config, &plant, a.no_notch)?;
    let timing = LoopTiming {
        period: c.period,
        memory: c.memory,
        torque_delay: delay,
        filter,
        dynamics: config.plant_dynamics,
    };
    let spec = DesignSpec {
        crossover: a.crossover,
        phase_margin_deg: a.phase_margin,
        corner_ratio: a.corner_ratio,
        max_sensitivity: max_ms,
        rho: Some(a.rho.unwrap_or(PAPER_RHO)),
        memory: c.memory,
        // Without --rho the ρ falls back below (admitted_rho); the scan judges crossovers alike.
        rho_fallback: a.rho.is_none(),
        dynamics: config.plant_dynamics,
        filter,
    };
    let notch_text = match &notch {
        NotchChoice::Added(p) => format!(
            "notch added for the load's resonance (ω_r = {:.2} rad/s, ζ_r = {:.4}, {:.2} dB above the rigid plant there): {}; the filter designed with: {}{}",
            p.resonance,
            p.damping_ratio,
            p.peak_db,
            notch_line(&p.notch),
            filter_line(&filter),
            if c.filter.is_none() {
                String::new()
            } else {
                format!(" (the config's {} kept)", filter_line(&c.filter))
            }
        ),
        NotchChoice::NotAdded(why) => {
            format!("no notch added: {why}; filter: {}", filter_line(&filter))
        }
    };
    let d =
        design_pid(&plant, c.period, delay, &spec).map_err(|e| format!("{e} ({notch_text})"))?;
    let (rho, rho_choice) = choose_rho(&d.gains, a.rho, &plant, timing, max_ms);
    let sampled =
        |g: &Gains, f: &FilterSpec| -> Result<SampledReport, Box<dyn std::error::Error>> {
            Ok(SampledLoop::new(g, &plant, c.period, c.memory, delay)?
                .with_filter(f)?
                .with_dynamics(&config.plant_dynamics)?
                .report())
        };
    let judge = |file, name: String, g: Gains| -> Result<Design, Box<dyn std::error::Error>> {
        let report = sampled(&g, &filter)?;
        let without = match notch {
            NotchChoice::Added(_) => Some(sampled(&g, &c.filter)?),
            NotchChoice::NotAdded(_) => None,
        };
        let refusal = gate(&g, &plant, timing, max_ms).err();
        Ok(Design {
            file,
            name,
            gains: g,
            report,
            refusal,
            without,
        })
    };
    let mut designs = vec![judge("pid", "PID (designed)".into(), Gains::Pid(d.gains))?];
    // The ρ rule may not apply to the PID designed (complex zeros, ρ ≥ ρ_max): say why, keep the PID.
    let mut rho_error = None;
    for (file, crit, tag) in [
        ("piidd-h", Criterion::High, "C_H"),
        ("piidd-l", Criterion::Low, "C_L"),
    ] {
        match tune(&TuneSpec {
            pid: d.gains,
            rho,
            criterion: crit,
        }) {
            Ok(g) => designs.push(judge(
                file,
                format!("PII½DD½ {tag} (designed)"),
                Gains::Piidd(g),
            )?),
            Err(e) => rho_error = Some(e.to_string()),
        }
    }
    let rule = format!(
        "sampled loop (T_s = {} s, torque delay {} period(s)) crosses 0 dB at {:.6} rad/s with \
         {}° phase margin, K_i = K_p·ω_c/{}; ρ rule ρ = {rho}",
        c.period, delay, d.crossover, d.phase_margin_deg, a.corner_ratio
    );
    let verdict = |x: &Design| match &x.refusal {
        None => format!(
            "admitted by the gain gate (memory {}, M_s ≤ {max_ms})",
            c.memory
        ),
        Some(r) => format!("REFUSED by the gain gate: {r}"),
    };
    let mut written = Vec::new();
    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        for x in &designs {
            let header = vec![
                format!(
                    "{}: written by `fracaxis design` from {}",
                    x.name,
                    a.config
                        .file_name()
                        .map(|f| f.to_string_lossy().into_owned())
                        .unwrap_or_default()
                ),
                format!("rule: {rule}"),
                format!("gate: {}", verdict(x)),
            ];
            let mut header = header;
            header.push(format!("filter: {notch_text}"));
            let path = dir.join(format!("{}.toml", x.file));
            let f = match notch {
                NotchChoice::Added(_) => Some(&filter),
                NotchChoice::NotAdded(_) => None,
            };
            write_with_gains_and_filter(&config, &x.gains, f, &x.name, &header, &path)?;
            written.push(path.display().to_string());
        }
    }
    let missing: Vec<&str> = ["piidd-h", "piidd-l"]
        .into_iter()
        .filter(|f| !designs.iter().any(|x| x.file == *f))
        .collect();
    if a.json {
        let runs: Vec<_> = designs
            .iter()
            .map(|x| {
                serde_json::json!({
                    "config": x.file, "label": x.name, "gains": gains_json(&x.gains),
                    "sampled": report_json(&x.report),
                    "sampled_without_notch": x.without.as_ref().map(report_json),
                    "gate": {"admitted": x.refusal.is_none(), "refusal": x.refusal.as_ref().map(|r| r.to_string())},
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "crossover": d.crossover, "phase_margin": d.phase_margin_deg,
                "corner_ratio": a.corner_ratio, "rho": rho, "rho_choice": rho_choice,
                "runs": runs, "rho_rule_error": rho_error, "written": written,
                "notch": match &notch {
                    NotchChoice::Added(p) => serde_json::json!({
                        "added": true, "frequency": p.notch.frequency, "depth": p.notch.depth_db,
                        "width": p.notch.width_hz(), "resonance": p.resonance,
                        "damping_ratio": p.damping_ratio, "peak_db": p.peak_db,
                    }),
                    NotchChoice::NotAdded(why) => serde_json::json!({"added": false, "why": why}),
                },
            })
        );
    } else {
        println!("rule: {rule}");
        println!("{notch_text}");
        if let Some(note) = &rho_choice {
            println!("{note}");
        }
        println!(
            "{:<22} {:>10} {:>8} {:>7} {:>7} {:>7} {:>8}  gains",
            "controller", "crossover", "PM deg", "GM dB", "M_s", "stable", "gate"
        );
        let opt = |x: Option<f64>, p: usize| x.map_or("-".into(), |v| format!("{v:.p$}"));
        for x in &designs {
            let r = &x.report;
            println!(
                "{:<22} {:>10} {:>8} {:>7} {:>7.3} {:>7} {:>8}  {}",
                x.name,
                opt(r.crossover, 3),
                opt(r.phase_margin_deg, 2),
                opt(r.gain_margin_db, 1),
                r.ms,
                if r.stable { "yes" } else { "NO" },
                if x.refusal.is_none() {
                    "admits"
                } else {
                    "REFUSES"
                },
                gains_line(&x.gains)
            );
            if let Some(r) = &x.without {
                println!(
                    "{:<22} {:>10} {:>8} {:>7} {:>7.3} {:>7}",
                    "  without the notch",
                    opt(r.crossover, 3),
                    opt(r.phase_margin_deg, 2),
                    opt(r.gain_margin_db, 1),
                    r.ms,
                    if r.stable { "yes" } else { "NO" },
                );
            }
        }
        println!(
            "(the loop as it runs: crossover rad/s, margins and M_s of L(e^{{jωT_s}}); gate: the \
             daemon's verdict at memory {}, M_s ≤ {max_ms})",
            c.memory
        );
        for x in designs.iter().filter(|x| x.refusal.is_some()) {
            println!("{}: {}", x.name, verdict(x));
        }
        if let Some(e) = &rho_error {
            println!("the ρ rule does not apply to this PID: {e}");
        }
        if !written.is_empty() {
            println!("wrote {}", written.join(", "));
        }
    }
    if let (Some(dir), false) = (&a.out, missing.is_empty()) {
        let list: Vec<String> = missing
            .iter()
            .map(|f| format!("{}/{f}.toml", dir.display()))
            .collect();
        return Err(format!(
            "only pid.toml was written; {} NOT written: the ρ rule with ρ = {rho} does not apply to this PID ({}){}",
            list.join(" and "),
            rho_error.unwrap_or_default(),
            match admitted_rho(&d.gains, &plant, timing, max_ms) {
                Some(r) => format!("; --rho {r} gives a C_H and a C_L the gain gate admits"),
                None => "; ask for a larger --corner-ratio or another --crossover".into(),
            }
        )
        .into());
    }
    Ok(())
}
