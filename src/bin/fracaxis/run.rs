//! `fracaxis run`: the daemon.

use std::path::PathBuf;
use std::sync::LazyLock;

use fracaxis::servo::FaultKind;

use crate::output::CliResult;

/// Run the real-time controller daemon on the axis — or every `[[axis]]` — of FILE.
#[derive(clap::Args, Debug)]
#[command(
    long_about = LONG_ABOUT.as_str(),
    after_help = "Example, against the virtual rotor on vcan0:\n  virtual-rotor --interface vcan0 --node-id 1 --config config/piidd-h.toml &\n  fracaxis run --config config/piidd-h.toml &\n  fracaxis ctl --config config/piidd-h.toml move 80"
)]
pub struct Args {
    /// Configuration file: one axis, or several `[[axis]]` tables on one bus.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
}

/// Every kind of fault the loop stops on, one of each variant: the `match` makes a new variant a
/// compile error here until it is listed, so the help cannot omit it.
fn every_fault() -> Vec<FaultKind> {
    use FaultKind::*;
    let next = |k: &FaultKind| -> Option<FaultKind> {
        Some(match k {
            FollowingError => EncoderJump,
            EncoderJump => HeartbeatLost,
            HeartbeatLost => TpdoMissing,
            TpdoMissing => Emcy { code: 0 },
            Emcy { .. } => DriveFault,
            DriveFault => DriveDisabled,
            DriveDisabled => TargetIgnored { cycles: 0 },
            TargetIgnored { .. } => BusError,
            BusError => Overruns,
            Overruns => SoftLimit {
                limit: 0.0,
                position: 0.0,
            },
            SoftLimit { .. } => PeerFault { axis: 0 },
            PeerFault { .. } => return None,
        })
    };
    std::iter::successors(Some(FollowingError), next).collect()
}

static LONG_ABOUT: LazyLock<String> = LazyLock::new(|| {
    let faults: Vec<&str> = every_fault().iter().map(FaultKind::label).collect();
    format!(
        "Run the real-time controller daemon on the axis — or every `[[axis]]` — of FILE.

Brings each CiA 402 drive up over SocketCAN (SDO configuration, PDO mapping, heartbeats: the \
drive's producer 0x1017 and its consumer of the host 0x1016, NMT start), enables it and holds its \
position with its `[controller]` law in one SCHED_FIFO thread at `[rt].priority`: per period one \
SYNC → TPDO1 (statusword, position) and, with `[drive].feedback` (the default), TPDO2 (velocity \
and torque actual) → law → RPDO1 (controlword, target torque) exchange for every axis.

Moves, stops and fault resets come over the control socket `[daemon].socket` (see `fracaxis \
ctl`); each move is recorded in `[daemon].records`. The gain gate admits a gain set at start and \
at every SIGHUP only if the continuous loop is stable (Matignon), the loop as it runs is stable \
(the sampled loop: ZOH plant, the law's discretisation and memory, `[controller].period`, \
`[drive].torque_apply`) and its peak sensitivity M_s ≤ `[safety].max_sensitivity` — what \
`fracaxis stability` reports. SIGHUP re-reads FILE and hands new gains, with \
`[controller.filter]`, to the loop if the file is valid, no other key changed and the gate \
admits them with that filter; otherwise the old gains stay and the log says why.

SIGTERM or SIGINT: a moving axis is braked to a stop on its host-side ramp ([trajectory].accel) \
under its law; then torque 0 with Quick stop, Disable voltage, the drive's consumer of the host \
heartbeat disarmed (0x1016:1 = 0, so the host's exit does not fault it), NMT pre-operational, \
records flushed, exit 0.

Faults ({}) set torque 0 and disable the drive in the same cycle (a soft limit or another \
axis's fault under `[daemon].fault_policy = \"stop-all\"` brake first); the axis then waits for `fracaxis \
ctl fault-reset`.",
        faults.join(", ")
    )
});

pub fn run(a: Args) -> CliResult {
    fracaxis::daemon::run::run(&a.config)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_help_names_every_fault_once() {
        let faults = every_fault();
        for (i, f) in faults.iter().enumerate() {
            assert!(LONG_ABOUT.contains(f.label()), "{}", f.label());
            assert!(
                faults[..i]
                    .iter()
                    .all(|g| std::mem::discriminant(g) != std::mem::discriminant(f)),
                "{f:?} twice"
            );
        }
    }
}
