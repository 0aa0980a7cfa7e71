//! `fracaxis run`: the daemon.

use std::path::PathBuf;

use crate::output::CliResult;

/// Run the real-time controller daemon on the axis of FILE.
///
/// Brings the CiA 402 drive of `[drive]` up over SocketCAN (SDO configuration, PDO mapping,
/// heartbeats, NMT start), enables it and holds its position with the `[controller]` law in a
/// SCHED_FIFO thread at `[rt].priority`, one SYNC → TPDO1 → law → RPDO1 exchange per period.
/// Moves, stops and fault resets come over the control socket `[daemon].socket` (see `fracaxis
/// ctl`); each move is recorded in `[daemon].records`. SIGHUP re-reads FILE and hands new gains to
/// the loop if the file is valid and the loop with them is stable (Matignon); otherwise the old
/// gains stay and the log says why. SIGTERM or SIGINT: torque 0, drive disabled, NMT
/// pre-operational, records flushed, exit 0. Any fault (heartbeat, TPDO, EMCY, drive fault,
/// following error, encoder jump, overruns, bus error) sets torque 0 and disables the drive in
/// the same cycle; the axis then waits for `fracaxis ctl fault-reset`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Example, against the virtual rotor on vcan0:\n  virtual-rotor --interface vcan0 --node-id 1 --config config/piidd-h.toml &\n  fracaxis run --config config/piidd-h.toml &\n  fracaxis ctl --config config/piidd-h.toml move 80"
)]
pub struct Args {
    /// Configuration file.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
}

pub fn run(a: Args) -> CliResult {
    fracaxis::daemon::run::run(&a.config)?;
    Ok(())
}
