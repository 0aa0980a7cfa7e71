//! [`Config::from_raw`]: units, ranges and the choice of keys of every table, each error naming the
//! file, the line and the key. One function per table; no I/O.

use std::path::Path;

use super::axes::KeyLines;
use super::*;
use crate::control::filter::{FilterSpec, Notch, Width};

/// The shortest `[controller].period`, s: the SYNC period (0x1006) counts whole microseconds.
const MIN_PERIOD: f64 = 1e-6;

impl Config {
    /// Validate raw tables; `source` is used to point at the offending line. `[bus]` is checked
    /// too, though [`Config`] does not keep it ([`AxesConfig`] does).
    pub fn from_raw(raw: RawConfig, source: &str, path: &Path) -> Result<Self, ConfigError> {
        Self::validate(raw, source, path, None).map(|(config, _)| config)
    }

    /// [`Config::from_raw`] and `[bus]`; `lines`, for one axis of a file with `[[axis]]` tables,
    /// says where that axis's keys were written (else they are searched for in `source`).
    pub(super) fn validate(
        raw: RawConfig,
        source: &str,
        path: &Path,
        lines: Option<&KeyLines>,
    ) -> Result<(Self, BusConfig), ConfigError> {
        let check = Check {
            source,
            path,
            lines,
        };
        let name = check.name(raw.name.as_deref())?;
        let plant = match &raw.plant {
            Some(p) => Some(check.plant(p)?),
            None => None,
        };
        let controller = check.controller(&raw.controller)?;
        let period = controller.period;
        let plant_dynamics = match (&raw.plant, plant) {
            (Some(raw), Some(p)) => check.plant_dynamics(raw, &p, period)?,
            _ => crate::plant::dynamics::PlantDynamics::RIGID,
        };
        let rt = check.rt(&raw.rt)?;
        // The loop's period of wall time (the control period unless slowed down).
        let wall_period = period * f64::from(rt.slowdown);
        let config = Config {
            path: path.to_owned(),
            name,
            plant,
            plant_dynamics,
            controller,
            trajectory: check.trajectory(raw.trajectory.as_ref())?,
            horizon: check.horizon(&raw.sim, period)?,
            drive: check.drive(&raw.drive, period, wall_period)?,
            daemon: check.daemon(&raw.daemon)?,
            rt,
            safety: check.safety(&raw.safety)?,
            rotor: check.rotor(&raw.rotor, plant, period)?,
        };
        check.moves_within_safety(&config)?;
        let bus = check.bus(&raw.bus)?;
        Ok((config, bus))
    }
}

/// The file being checked: every error names it and the line of the key.
struct Check<'a> {
    source: &'a str,
    path: &'a Path,
    /// Where one axis's merged keys were written; `None`: search `source`.
    lines: Option<&'a KeyLines>,
}

impl Check<'_> {
    fn err(&self, section: &str, key: &str, message: String) -> ConfigError {
        ConfigError {
            path: self.path.to_owned(),
            line: match self.lines {
                Some(lines) => lines.line(section, key),
                None => locate(self.source, section, key),
            },
            message,
            key: Some(ConfigKey {
                table: section.to_string(),
                key: key.to_string(),
            }),
        }
    }

    /// `[bus]`: a CiA 301 bit rate, a load limit in (0, 1].
    fn bus(&self, b: &RawBus) -> Result<BusConfig, ConfigError> {
        if !BITRATES.contains(&b.bitrate) {
            let list: Vec<String> = BITRATES.iter().map(|r| r.to_string()).collect();
            return Err(self.err(
                "bus",
                "bitrate",
                format!(
                    "[bus].bitrate must be a CiA 301 bit rate in bit/s, one of {}, got {}",
                    list.join(", "),
                    b.bitrate
                ),
            ));
        }
        if !(b.max_load.is_finite() && b.max_load > 0.0 && b.max_load <= 1.0) {
            return Err(self.err(
                "bus",
                "max_load",
                format!(
                    "[bus].max_load is the share of the bus the cyclic traffic may take, above 0 and at most 1 (default 0.70), got {}",
                    b.max_load
                ),
            ));
        }
        Ok(BusConfig {
            bitrate: b.bitrate,
            max_load: b.max_load,
        })
    }

    fn positive(&self, section: &str, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(
                section,
                key,
                format!("[{section}].{key} must be positive and finite, got {v}"),
            ))
        }
    }

    fn non_negative(&self, section: &str, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(
                section,
                key,
                format!("[{section}].{key} must be zero or positive, got {v}"),
            ))
        }
    }

    /// The top-level `name`: non-empty, one line.
    fn name(&self, name: Option<&str>) -> Result<Option<String>, ConfigError> {
        match name {
            None => Ok(None),
            Some(n) if n.trim().is_empty() || n.contains('\n') => Err(ConfigError {
                path: self.path.to_owned(),
                line: self
                    .source
                    .lines()
                    .position(|l| l.trim_start().starts_with("name"))
                    .map(|i| i + 1),
                message: format!("name must be one non-empty line of text, got {n:?}"),
                key: None,
            }),
            Some(n) => Ok(Some(n.trim().to_string())),
        }
    }

    /// `[rotor]`: J > 0, B ≥ 0, c ≥ 0 where given; stiction ≥ c; bandwidth, lines, stiffness,
    /// load inertia > 0 and the load's below the axis's J; delay ≥ 0 and below the period.
    fn rotor(
        &self,
        r: &RawRotor,
        plant: Option<Plant>,
        period: f64,
    ) -> Result<RotorSection, ConfigError> {
        use crate::plant::real_world::{CompliantLoad, RealWorld};
        let inertia = r
            .inertia
            .map(|j| self.positive("rotor", "inertia", j))
            .transpose()?;
        let coulomb = self.non_negative("rotor", "coulomb", r.coulomb)?;
        if let Some(s) = r.stiction {
            if !(s.is_finite() && s >= coulomb) {
                return Err(self.err(
                    "rotor",
                    "stiction",
                    format!("[rotor].stiction (the breakaway torque) must be ≥ [rotor].coulomb = {coulomb} N·m, got {s}"),
                ));
            }
        }
        let delay = self.non_negative("rotor", "transport_delay", r.transport_delay)?;
        if delay >= period {
            return Err(self.err(
                "rotor",
                "transport_delay",
                format!(
                    "[rotor].transport_delay must be below the period ({period} s), got {delay} s"
                ),
            ));
        }
        if r.encoder_resolution == Some(0) {
            return Err(self.err(
                "rotor",
                "encoder_resolution",
                "[rotor].encoder_resolution must be > 0 lines per revolution".into(),
            ));
        }
        let load = match r.load {
            None => None,
            Some(l) => {
                let jl = self.positive("rotor.load", "inertia", l.inertia)?;
                let axis = inertia.or(plant.map(|p| p.inertia));
                if let Some(j) = axis.filter(|&j| jl >= j) {
                    return Err(self.err(
                        "rotor.load",
                        "inertia",
                        format!("[rotor.load].inertia ({jl} kg·m²) must be below the axis's inertia ({j} kg·m²): [rotor].inertia (else [plant].inertia) is the whole axis, motor and load"),
                    ));
                }
                Some(CompliantLoad {
                    inertia: jl,
                    stiffness: self.positive("rotor.load", "stiffness", l.stiffness)?,
                    damping: self.non_negative("rotor.load", "damping", l.damping)?,
                })
            }
        };
        Ok(RotorSection {
            inertia,
            damping: r
                .damping
                .map(|b| self.non_negative("rotor", "damping", b))
                .transpose()?,
            real_world: RealWorld {
                coulomb,
                stiction: r.stiction,
                current_bandwidth: r
                    .current_bandwidth
                    .map(|f| self.positive("rotor", "current_bandwidth", f))
                    .transpose()?,
                load,
                transport_delay: delay,
                encoder_resolution: r.encoder_resolution,
                encoder_noise: self.non_negative("rotor", "encoder_noise", r.encoder_noise)?,
                seed: r.seed,
            },
        })
    }

    /// `[plant]`.
    fn plant(&self, p: &RawPlant) -> Result<Plant, ConfigError> {
        let plant = Plant {
            inertia: self.positive("plant", "inertia", p.inertia)?,
            damping: self.non_negative("plant", "damping", p.damping)?,
        };
        Ok(plant)
    }

    /// `[plant].transport_delay` and `[plant.load]`.
    fn plant_dynamics(
        &self,
        p: &RawPlant,
        plant: &Plant,
        period: f64,
    ) -> Result<crate::plant::dynamics::PlantDynamics, ConfigError> {
        use crate::plant::real_world::CompliantLoad;
        let delay = match p.transport_delay {
            None => 0.0,
            Some(d) => self.non_negative("plant", "transport_delay", d)?,
        };
        if delay >= period {
            return Err(self.err(
                "plant",
                "transport_delay",
                format!(
                    "[plant].transport_delay must be below [controller].period ({period} s), got {delay} s (a longer delay is whole periods of [drive].torque_apply plus the rest)"
                ),
            ));
        }
        let load = match p.load {
            None => None,
            Some(l) => {
                let jl = self.positive("plant.load", "inertia", l.inertia)?;
                if jl >= plant.inertia {
                    return Err(self.err(
                        "plant.load",
                        "inertia",
                        format!("[plant.load].inertia ({jl} kg·m²) must be below [plant].inertia ({} kg·m²), the whole axis, motor and load", plant.inertia),
                    ));
                }
                Some(CompliantLoad {
                    inertia: jl,
                    stiffness: self.positive("plant.load", "stiffness", l.stiffness)?,
                    damping: self.non_negative("plant.load", "damping", l.damping)?,
                })
            }
        };
        Ok(crate::plant::dynamics::PlantDynamics {
            transport_delay: delay,
            load,
        })
    }

    /// `[controller]` and `[controller.tune]`: the law's gains (derived by the ρ rule where asked).
    fn controller(&self, c: &RawController) -> Result<ControllerConfig, ConfigError> {
        let period = self.positive("controller", "period", c.period)?;
        if period < MIN_PERIOD {
            return Err(self.err("controller", "period", format!("[controller].period is in seconds; {period} s is below {MIN_PERIOD} s (1 µs, the unit of the SYNC period 0x1006): not a control period")));
        }
        if period > 1.0 {
            return Err(self.err("controller", "period", format!("[controller].period is in seconds; {period} s is not a control period (at most 1 s)")));
        }
        if c.memory == 0 || c.memory > MAX_MEMORY {
            return Err(self.err(
                "controller",
                "memory",
                format!(
                    "[controller].memory must be 1 … {MAX_MEMORY} taps, got {}",
                    c.memory
                ),
            ));
        }
        let torque_limit = match c.torque_limit {
            Some(v) => Some(self.positive("controller", "torque_limit", v)?),
            None => None,
        };

        let all: [(&str, Option<f64>); 9] = [
            ("kp", c.kp),
            ("ki", c.ki),
            ("kd", c.kd),
            ("khi", c.khi),
            ("khd", c.khd),
            ("kfi", c.kfi),
            ("kfd", c.kfd),
            ("lambda", c.lambda),
            ("mu", c.mu),
        ];
        let (used, tunable): (&[&str], bool) = match c.law.as_str() {
            "pid" => (&["kp", "ki", "kd"], false),
            "piidd" => (&["kp", "ki", "khi", "kd", "khd"], true),
            "pilambdadmu" => (&["kp", "kfi", "kfd", "lambda", "mu"], false),
            other => {
                return Err(self.err("controller", "law", format!("[controller].law must be \"pid\", \"pilambdadmu\" or \"piidd\", got \"{other}\"")))
            }
        };
        for (name, value) in all {
            if value.is_some() && !used.contains(&name) {
                return Err(self.err(
                    "controller",
                    name,
                    format!(
                        "[controller].{name} is not a gain of law \"{}\" (it takes {})",
                        c.law,
                        used.join(", ")
                    ),
                ));
            }
            if let Some(v) = value {
                self.non_negative("controller", name, v)?;
            }
        }
        let get = |name: &str| -> Result<f64, ConfigError> {
            all.iter()
                .find(|(n, _)| *n == name)
                .and_then(|(_, v)| *v)
                .ok_or_else(|| {
                    self.err(
                        "controller",
                        name,
                        format!("[controller].{name} is required by law \"{}\"", c.law),
                    )
                })
        };

        let tune = match (&c.tune, tunable) {
            (Some(_), false) => {
                return Err(self.err(
                    "controller.tune",
                    "rho",
                    format!(
                        "[controller.tune] derives piidd gains; law \"{}\" cannot use it",
                        c.law
                    ),
                ))
            }
            (Some(t), true) => {
                if let Some((name, _)) = all[..5].iter().find(|(_, v)| v.is_some()) {
                    return Err(self.err("controller", name, format!("[controller].{name} is given while [controller.tune] derives the gains: keep one of the two")));
                }
                Some(TuneSpec {
                    pid: PidGains {
                        kp: self.positive("controller.tune", "kp", t.kp)?,
                        ki: self.positive("controller.tune", "ki", t.ki)?,
                        kd: self.positive("controller.tune", "kd", t.kd)?,
                    },
                    rho: t.rho,
                    criterion: t.criterion,
                })
            }
            (None, _) => None,
        };

        let gains = match (c.law.as_str(), tune) {
            ("piidd", Some(spec)) => {
                Gains::Piidd(crate::control::tuning::tune(&spec).map_err(|e| {
                    self.err("controller.tune", "rho", format!("[controller.tune]: {e}"))
                })?)
            }
            ("pid", _) => Gains::Pid(PidGains {
                kp: get("kp")?,
                ki: get("ki")?,
                kd: get("kd")?,
            }),
            ("piidd", None) => Gains::Piidd(PiiddGains {
                kp: get("kp")?,
                ki: get("ki")?,
                khi: get("khi")?,
                kd: get("kd")?,
                khd: get("khd")?,
            }),
            _ => {
                let g = PiLambdaDMuGains {
                    kp: get("kp")?,
                    kfi: get("kfi")?,
                    kfd: get("kfd")?,
                    lambda: get("lambda")?,
                    mu: get("mu")?,
                };
                for (name, v) in [("lambda", g.lambda), ("mu", g.mu)] {
                    if !(v > 0.0 && v <= 2.0) {
                        return Err(self.err(
                            "controller",
                            name,
                            format!("[controller].{name} is a fractional order in (0, 2], got {v}"),
                        ));
                    }
                }
                Gains::PiLambdaDMu(g)
            }
        };
        let filter = match &c.filter {
            Some(f) => self.filter(f, period)?,
            None => FilterSpec::NONE,
        };
        Ok(ControllerConfig {
            gains,
            period,
            memory: c.memory,
            torque_limit,
            tune,
            filter,
        })
    }

    /// `[controller.filter]`: every notch and the low-pass below the Nyquist frequency of
    /// `period`, positive widths, depths below 0 dB, at most
    /// [`crate::control::filter::MAX_NOTCHES`] notches.
    fn filter(&self, f: &RawFilter, period: f64) -> Result<FilterSpec, ConfigError> {
        const T: &str = "controller.filter";
        let mut notches = Vec::with_capacity(f.notch.len());
        for (i, n) in f.notch.iter().enumerate() {
            let at = format!("[controller.filter].notch[{i}]");
            let width = match (n.width, n.q) {
                (Some(w), None) => Width::Hz(w),
                (None, Some(q)) => {
                    if !(q.is_finite() && q > 0.0) {
                        return Err(self.err(
                            T,
                            "notch",
                            format!("{at}.q must be positive and finite, got {q}"),
                        ));
                    }
                    Width::Q(q)
                }
                _ => {
                    return Err(self.err(
                        T,
                        "notch",
                        format!("{at} needs exactly one of width (Hz) and q (frequency/width)"),
                    ))
                }
            };
            let notch = Notch {
                frequency: n.frequency,
                depth_db: n.depth,
                width,
            };
            FilterSpec::new(&[notch], None)
                .and_then(|s| s.check(period))
                .map_err(|e| self.err(T, "notch", format!("{at}: {e}")))?;
            notches.push(notch);
        }
        if let Some(fc) = f.lowpass {
            FilterSpec::new(&[], Some(fc))
                .and_then(|s| s.check(period))
                .map_err(|e| self.err(T, "lowpass", format!("[controller.filter].{e}")))?;
        }
        FilterSpec::new(&notches, f.lowpass)
            .map_err(|e| self.err(T, "notch", format!("[controller.filter].notch: {e}")))
    }

    /// `[trajectory]`, if given.
    fn trajectory(
        &self,
        t: Option<&RawTrajectory>,
    ) -> Result<Option<TrajectoryConfig>, ConfigError> {
        let trajectory = match t {
            None => None,
            Some(t) => {
                if t.kind != "trapezoid" {
                    return Err(self.err(
                        "trajectory",
                        "kind",
                        format!(
                            "[trajectory].kind must be \"trapezoid\", got \"{}\"",
                            t.kind
                        ),
                    ));
                }
                Some(TrajectoryConfig {
                    accel: self.positive("trajectory", "accel", t.accel)?,
                    speed: self.positive("trajectory", "speed", t.speed)?,
                    distance: {
                        if !t.distance.is_finite() {
                            return Err(self.err(
                                "trajectory",
                                "distance",
                                format!("[trajectory].distance must be finite, got {}", t.distance),
                            ));
                        }
                        t.distance
                    },
                })
            }
        };
        Ok(trajectory)
    }

    /// `[sim]`.
    fn horizon(&self, sim: &RawSim, period: f64) -> Result<f64, ConfigError> {
        let horizon = self.positive("sim", "horizon", sim.horizon)?;
        if horizon / period > 1e9 {
            return Err(self.err(
                "sim",
                "horizon",
                format!("[sim].horizon {horizon} s is more than 10⁹ periods of [controller].period = {period} s"),
            ));
        }
        Ok(horizon)
    }

    /// `[drive]`: the link to the drive, its timeouts against the control `period` and the
    /// loop's `wall_period` (s; the period times `[rt].slowdown`).
    fn drive(
        &self,
        d: &RawDrive,
        period: f64,
        wall_period: f64,
    ) -> Result<DriveConfig, ConfigError> {
        let drive = DriveConfig {
            rated_torque: self.positive("drive", "rated_torque", d.rated_torque)?,
            counts_per_rev: if d.counts_per_rev == 0 {
                return Err(self.err(
                    "drive",
                    "counts_per_rev",
                    "[drive].counts_per_rev must be positive".into(),
                ));
            } else {
                d.counts_per_rev
            },
            torque_apply: d.torque_apply,
            node_id: d.node_id,
            interface: IfName::new(&d.interface).ok_or_else(|| {
                self.err(
                    "drive",
                    "interface",
                    format!(
                        "[drive].interface must be a network interface name (1…15 letters, digits, _ - .), got {:?}",
                        d.interface
                    ),
                )
            })?,
            host_node_id: d.host_node_id,
            sdo_timeout: std::time::Duration::from_millis(d.sdo_timeout_ms),
            boot_timeout: std::time::Duration::from_millis(d.boot_timeout_ms),
            heartbeat_ms: d.heartbeat_ms,
            host_heartbeat_ms: d.host_heartbeat_ms,
            heartbeat_timeout_factor: d.heartbeat_timeout_factor,
            tpdo_timeout: match d.tpdo_timeout_us {
                Some(us) => std::time::Duration::from_micros(us),
                None => std::time::Duration::from_secs_f64(wall_period / 3.0),
            },
            tpdo_missing_limit: d.tpdo_missing_limit,
            enable_timeout: std::time::Duration::from_millis(d.enable_timeout_ms),
            lockstep: d.lockstep,
            vendor_id: d.vendor_id,
            product_code: d.product_code,
            write_cycle_period: d.write_cycle_period,
            polarity: d.polarity,
            sdo: self.sdo_writes(&d.sdo)?,
            max_torque: d
                .max_torque
                .map(|t| self.positive("drive", "max_torque", t))
                .transpose()?,
            feedback: d.feedback,
            homing_method: self.homing_method(d)?,
            homing_timeout: std::time::Duration::from_millis(d.homing_timeout_ms),
        };
        self.cycle_period_objects(d, period)?;
        if let Some(t) = drive.max_torque {
            let most = drive.rated_torque * f64::from(u16::MAX) / 1000.0;
            if t > most {
                return Err(self.err(
                    "drive",
                    "max_torque",
                    format!(
                        "[drive].max_torque {t} N·m is beyond what 0x6072 can hold: it is UNSIGNED16 per mille of the rated torque ({} N·m), at most {most} N·m",
                        drive.rated_torque
                    ),
                ));
            }
        }
        for (key, id) in [
            ("node_id", drive.node_id),
            ("host_node_id", drive.host_node_id),
        ] {
            if !(1..=127).contains(&id) {
                return Err(self.err(
                    "drive",
                    key,
                    format!("[drive].{key} must be a CANopen node ID 1…127, got {id}"),
                ));
            }
        }
        if drive.node_id == drive.host_node_id {
            return Err(self.err(
                "drive",
                "host_node_id",
                format!(
                    "[drive].host_node_id must differ from [drive].node_id ({})",
                    drive.node_id
                ),
            ));
        }
        for (key, v) in [
            ("sdo_timeout_ms", d.sdo_timeout_ms),
            ("boot_timeout_ms", d.boot_timeout_ms),
            ("enable_timeout_ms", d.enable_timeout_ms),
            ("heartbeat_ms", u64::from(d.heartbeat_ms)),
            ("host_heartbeat_ms", u64::from(d.host_heartbeat_ms)),
            (
                "heartbeat_timeout_factor",
                u64::from(d.heartbeat_timeout_factor),
            ),
            ("tpdo_missing_limit", u64::from(d.tpdo_missing_limit)),
        ] {
            if v == 0 {
                return Err(self.err("drive", key, format!("[drive].{key} must be positive")));
            }
        }
        for (key, ms) in [
            ("heartbeat_ms", d.heartbeat_ms),
            ("host_heartbeat_ms", d.host_heartbeat_ms),
        ] {
            if u32::from(ms) * u32::from(d.heartbeat_timeout_factor) > 0xFFFF {
                return Err(self.err(
                    "drive",
                    key,
                    format!(
                        "[drive].{key} × heartbeat_timeout_factor = {} ms exceeds the 65535 ms a heartbeat consumer (0x1016) holds",
                        u32::from(ms) * u32::from(d.heartbeat_timeout_factor)
                    ),
                ));
            }
        }
        if drive.lockstep {
            if drive.tpdo_timeout.is_zero()
                || drive.tpdo_timeout > std::time::Duration::from_secs(1)
            {
                return Err(self.err(
                    "drive",
                    "tpdo_timeout_us",
                    format!(
                        "[drive].tpdo_timeout_us must be positive and at most 1 s with lockstep = true, got {} µs",
                        drive.tpdo_timeout.as_micros()
                    ),
                ));
            }
        } else if drive.tpdo_timeout.is_zero() || drive.tpdo_timeout.as_secs_f64() >= wall_period {
            return Err(self.err(
                "drive",
                "tpdo_timeout_us",
                format!(
                    "[drive].tpdo_timeout_us must be positive and shorter than the loop's period ({} µs), got {} µs (only a lockstep simulation, [drive].lockstep = true, may wait longer)",
                    (wall_period * 1e6).round(),
                    drive.tpdo_timeout.as_micros()
                ),
            ));
        }
        Ok(drive)
    }

    /// `[drive].write_cycle_period`: the period must fit 0x1006 (whole µs) and 0x60C2 (value 1…255
    /// times a power of ten) exactly, else the file is refused now rather than the drive later.
    fn cycle_period_objects(&self, d: &RawDrive, period: f64) -> Result<(), ConfigError> {
        if !d.write_cycle_period {
            return Ok(());
        }
        let check = crate::canopen::commissioning::cycle_period_us(period)
            .and(crate::canopen::commissioning::interpolation_period(period));
        check.map(|_| ()).map_err(|e| {
            self.err(
                "controller",
                "period",
                format!(
                    "[controller].period {period} s cannot be written to the drive: {e} (or set [drive].write_cycle_period = false to write neither 0x1006 nor 0x60C2)"
                ),
            )
        })
    }

    /// `[drive].homing_method`: 35 or 37, the methods that home on the current position.
    fn homing_method(&self, d: &RawDrive) -> Result<Option<HomingMethod>, ConfigError> {
        let Some(code) = d.homing_method else {
            return Ok(None);
        };
        HomingMethod::from_code(code).map(Some).ok_or_else(|| {
            self.err(
                "drive",
                "homing_method",
                format!(
                    "[drive].homing_method = {code}: fracaxis runs the CiA 402 homing methods that home on the current position, 35 and 37 (the axis does not move; use the one your drive's manual lists for 0x6098). Methods that search a switch or an index pulse move the axis under the drive's own control and are not run from here; home with the drive's tool, or set the host-side zero with `fracaxis ctl home`"
                ),
            )
        })
    }

    /// `[[drive.sdo]]`: index and sub in range, a known type, the value within it; each error
    /// names the line of the offending key.
    fn sdo_writes(&self, list: &[RawSdoWrite]) -> Result<SdoWrites, ConfigError> {
        use crate::canopen::commissioning::SdoType;
        let fail = |offset: usize, message: String| ConfigError {
            path: self.path.to_owned(),
            line: Some(
                self.source.as_bytes()[..offset.min(self.source.len())]
                    .iter()
                    .filter(|&&b| b == b'\n')
                    .count()
                    + 1,
            ),
            message,
            key: None,
        };
        if list.len() > MAX_SDO_WRITES {
            return Err(fail(
                list[MAX_SDO_WRITES].index.span().start,
                format!("[[drive.sdo]]: at most {MAX_SDO_WRITES} writes per drive"),
            ));
        }
        let mut out = SdoWrites::default();
        for (n, w) in list.iter().enumerate() {
            let at = |s: &toml::Spanned<i64>| s.span().start;
            let index = u16::try_from(*w.index.get_ref()).map_err(|_| {
                fail(
                    at(&w.index),
                    format!(
                        "[[drive.sdo]] #{}: index must be an object index 0x0000…0xFFFF, got {}",
                        n + 1,
                        w.index.get_ref()
                    ),
                )
            })?;
            let sub = u8::try_from(*w.sub.get_ref()).map_err(|_| {
                fail(
                    at(&w.sub),
                    format!(
                        "[[drive.sdo]] #{} ({index:04X}): sub must be a sub-index 0…255, got {}",
                        n + 1,
                        w.sub.get_ref()
                    ),
                )
            })?;
            let kind = SdoType::from_name(w.kind.get_ref()).ok_or_else(|| {
                fail(
                    w.kind.span().start,
                    format!(
                        "[[drive.sdo]] #{} ({index:04X}:{sub:02X}): type must be one of {}, got {:?}",
                        n + 1,
                        SdoType::ALL.map(|(_, n)| format!("\"{n}\"")).join(", "),
                        w.kind.get_ref()
                    ),
                )
            })?;
            let value = *w.value.get_ref();
            let (lo, hi) = kind.range();
            let note = w.note.as_ref().map_or("", |s| s.get_ref().as_str());
            if note.len() > MAX_NOTE {
                return Err(fail(
                    w.note.as_ref().map_or(0, |s| s.span().start),
                    format!(
                        "[[drive.sdo]] #{} ({index:04X}:{sub:02X}): note is at most {MAX_NOTE} bytes, got {}",
                        n + 1,
                        note.len()
                    ),
                ));
            }
            let line = fail(at(&w.index), String::new()).line.unwrap_or(0);
            let write = SdoWrite::new(index, sub, kind, value, note, line).ok_or_else(|| {
                fail(
                    at(&w.value),
                    format!(
                        "[[drive.sdo]] #{} ({index:04X}:{sub:02X}): value {value} does not fit type {kind} ({lo} … {hi})",
                        n + 1
                    ),
                )
            })?;
            out.push(write);
        }
        Ok(out)
    }

    /// `[daemon].flight_pre` or `flight_post`: 0 … [`MAX_FLIGHT_SPAN`] s.
    fn flight_span(&self, key: &str, s: f64) -> Result<f64, ConfigError> {
        if s.is_finite() && (0.0..=MAX_FLIGHT_SPAN).contains(&s) {
            Ok(s)
        } else {
            Err(self.err(
                "daemon",
                key,
                format!("[daemon].{key} must be 0 … {MAX_FLIGHT_SPAN} s, got {s}"),
            ))
        }
    }

    /// `[daemon]`: relative paths are taken from the configuration file's directory.
    fn daemon(&self, dm: &RawDaemon) -> Result<DaemonConfig, ConfigError> {
        let base = self.path.parent().unwrap_or(Path::new(""));
        let resolve = |key: &str, p: &Path| {
            if p.as_os_str().is_empty() {
                Err(self.err("daemon", key, format!("[daemon].{key} must not be empty")))
            } else {
                Ok(base.join(p))
            }
        };
        let daemon = DaemonConfig {
            socket: resolve("socket", &dm.socket)?,
            records: resolve("records", &dm.records)?,
            state: resolve("state", &dm.state)?,
            log_level: if LOG_LEVELS.contains(&dm.log_level.as_str()) {
                dm.log_level.clone()
            } else {
                return Err(self.err(
                    "daemon",
                    "log_level",
                    format!(
                        "[daemon].log_level must be one of {}, got \"{}\"",
                        LOG_LEVELS.join(", "),
                        dm.log_level
                    ),
                ));
            },
            stop_all_on_fault: match dm.fault_policy.as_str() {
                "stop-all" => true,
                "this-axis" => false,
                other => {
                    return Err(self.err(
                        "daemon",
                        "fault_policy",
                        format!(
                            "[daemon].fault_policy must be \"stop-all\" (a fault on any axis stops every axis) or \"this-axis\" (only the faulted one stops), got \"{other}\""
                        ),
                    ))
                }
            },
            flight_pre: self.flight_span("flight_pre", dm.flight_pre)?,
            flight_post: self.flight_span("flight_post", dm.flight_post)?,
            model_drift_pct: if dm.model_drift_pct.is_finite() && dm.model_drift_pct > 0.0 {
                dm.model_drift_pct
            } else {
                return Err(self.err(
                    "daemon",
                    "model_drift_pct",
                    format!(
                        "[daemon].model_drift_pct is a deviation from the model's prediction in %, > 0, got {}",
                        dm.model_drift_pct
                    ),
                ));
            },
        };
        Ok(daemon)
    }

    /// `[rt]`.
    fn rt(&self, r: &RawRt) -> Result<RtSection, ConfigError> {
        let rt = RtSection {
            priority: if (1..=99).contains(&r.priority) {
                r.priority
            } else {
                return Err(self.err(
                    "rt",
                    "priority",
                    format!(
                        "[rt].priority is a SCHED_FIFO priority, 1 … 99, got {}",
                        r.priority
                    ),
                ));
            },
            cpu: r.cpu,
            require_realtime: r.require_realtime,
            slowdown: if (1..=100).contains(&r.slowdown) {
                r.slowdown
            } else {
                return Err(self.err(
                    "rt",
                    "slowdown",
                    format!("[rt].slowdown must be 1 … 100, got {}", r.slowdown),
                ));
            },
            cpu_dma_latency_us: match r.cpu_dma_latency_us {
                Some(us) if us > MAX_CPU_DMA_LATENCY_US => {
                    return Err(self.err(
                        "rt",
                        "cpu_dma_latency_us",
                        format!(
                        "[rt].cpu_dma_latency_us must be 0 … {MAX_CPU_DMA_LATENCY_US} µs, got {us}"
                    ),
                    ))
                }
                v => v,
            },
        };
        Ok(rt)
    }

    /// `[safety]`.
    fn safety(&self, sf: &RawSafety) -> Result<SafetySection, ConfigError> {
        let safety = SafetySection {
            following_error_limit: self.positive(
                "safety",
                "following_error_limit",
                sf.following_error_limit,
            )?,
            max_speed: self.positive("safety", "max_speed", sf.max_speed)?,
            overrun_limit: if sf.overrun_limit == 0 {
                return Err(self.err(
                    "safety",
                    "overrun_limit",
                    "[safety].overrun_limit must be at least 1".into(),
                ));
            } else {
                sf.overrun_limit
            },
            max_sensitivity: if sf.max_sensitivity.is_finite() && sf.max_sensitivity > 1.0 {
                sf.max_sensitivity
            } else {
                return Err(self.err(
                    "safety",
                    "max_sensitivity",
                    format!(
                        "[safety].max_sensitivity is a peak sensitivity M_s = max |1/(1 + L)|, which is never below 1; it must be a finite number above 1 (default 2.0, 6 dB), got {}",
                        sf.max_sensitivity
                    ),
                ));
            },
            max_accel: sf
                .max_accel
                .map(|a| self.positive("safety", "max_accel", a))
                .transpose()?,
            min_position: self.finite_opt("safety", "min_position", sf.min_position)?,
            max_position: self.finite_opt("safety", "max_position", sf.max_position)?,
        };
        if let (Some(lo), Some(hi)) = (safety.min_position, safety.max_position) {
            if lo >= hi {
                return Err(self.err(
                    "safety",
                    "max_position",
                    format!(
                        "[safety].max_position ({hi} rad) must be above [safety].min_position ({lo} rad)"
                    ),
                ));
            }
        }
        Ok(safety)
    }

    fn finite_opt(
        &self,
        section: &str,
        key: &str,
        v: Option<f64>,
    ) -> Result<Option<f64>, ConfigError> {
        match v {
            Some(x) if !x.is_finite() => Err(self.err(
                section,
                key,
                format!("[{section}].{key} must be a finite number, got {x}"),
            )),
            v => Ok(v),
        }
    }

    /// Every planned move keeps within `[safety]`: the trapezoid's speed and acceleration of
    /// `[trajectory]` (which moves, stops and time-scaled moves never exceed) at most
    /// `[safety].max_speed` and `max_accel`.
    fn moves_within_safety(&self, c: &Config) -> Result<(), ConfigError> {
        let Some(t) = c.trajectory else {
            return Ok(());
        };
        if t.speed > c.safety.max_speed {
            return Err(self.err(
                "trajectory",
                "speed",
                format!(
                    "[trajectory].speed {} rad/s exceeds [safety].max_speed {} rad/s",
                    t.speed, c.safety.max_speed
                ),
            ));
        }
        if let Some(a) = c.safety.max_accel {
            if t.accel > a {
                return Err(self.err(
                    "trajectory",
                    "accel",
                    format!(
                        "[trajectory].accel {} rad/s² exceeds [safety].max_accel {a} rad/s²",
                        t.accel
                    ),
                ));
            }
        }
        Ok(())
    }
}
