//! The worst-case load of the cyclic traffic on a CAN bus: a pure figure from plain inputs.
//!
//! Per control period the bus carries one SYNC (no data), and for every axis the drive's TPDO1
//! (statusword + position, [`TPDO1_BYTES`]), its TPDO2 where `[drive].feedback` maps it
//! (velocity + torque actual, [`TPDO2_BYTES`]) and the host's RPDO1 (controlword + torque,
//! [`RPDO1_BYTES`]). Heartbeats (one byte, the NMT state) are amortised over the periods: the
//! host's every `host_heartbeat`, each drive's every `heartbeat` — so frames per period are
//! fractional. SDO traffic (bring-up, gain reads) and EMCY frames are not cyclic and are not
//! counted: the limit below the full bus ([`BusLoad::max_load`]) is the room kept for them and
//! for retransmissions.
//!
//! Each frame is counted at its longest: a standard (11-bit identifier) data frame with `n` data
//! bytes and the worst-case bit stuffing is `8n + 47 + ⌊(34 + 8n − 1)/4⌋` bits, interframe space
//! included (Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN) schedulability analysis:
//! refuted, revisited and revised", Real-Time Systems 35, 2007, eq. 2 with g = 34): 55 bits for a
//! SYNC, 65 for a heartbeat, 95 for RPDO1, 115 for TPDO1, 135 for 8 bytes.
//!
//! No I/O, no allocation, no dependence on the daemon's types; times in seconds, rates in bit/s.

use std::fmt;

/// SYNC carries no data (no counter).
pub const SYNC_BYTES: u8 = 0;
/// TPDO1 of a CiA 402 axis: statusword (2) + position actual value (4).
pub const TPDO1_BYTES: u8 = 6;
/// TPDO2 of a CiA 402 axis with `[drive].feedback`: velocity actual (4) + torque actual (2).
pub const TPDO2_BYTES: u8 = 6;
/// RPDO1 of a CiA 402 axis: controlword (2) + target torque (2).
pub const RPDO1_BYTES: u8 = 4;
/// A heartbeat: the NMT state.
pub const HEARTBEAT_BYTES: u8 = 1;

/// Bits on the wire of a standard-identifier data frame with `data_bytes` bytes (0…8), worst-case
/// stuffing and the 3-bit interframe space included: `8n + 47 + ⌊(34 + 8n − 1)/4⌋`.
pub fn frame_bits(data_bytes: u8) -> u32 {
    let n = u32::from(data_bytes);
    8 * n + 47 + (34 + 8 * n - 1) / 4
}

/// The cyclic traffic of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisTraffic {
    /// Data bytes of the TPDO the drive sends each period.
    pub tpdo_bytes: u8,
    /// Data bytes of a second TPDO the drive sends each period, if it sends one.
    pub tpdo2_bytes: Option<u8>,
    /// Data bytes of the RPDO the host sends each period.
    pub rpdo_bytes: u8,
    /// The drive's heartbeat period, s (`None`, or not positive and finite: no heartbeat).
    pub heartbeat: Option<f64>,
}

impl AxisTraffic {
    /// A CiA 402 axis as fracaxis maps it: TPDO1 of [`TPDO1_BYTES`], with `feedback` TPDO2 of
    /// [`TPDO2_BYTES`], RPDO1 of [`RPDO1_BYTES`].
    pub fn cia402(heartbeat: Option<f64>, feedback: bool) -> Self {
        Self {
            tpdo_bytes: TPDO1_BYTES,
            tpdo2_bytes: feedback.then_some(TPDO2_BYTES),
            rpdo_bytes: RPDO1_BYTES,
            heartbeat,
        }
    }
}

/// The figure: what one period puts on the bus, and its share of the bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusLoad {
    /// Axes counted.
    pub axes: usize,
    /// The control period, s.
    pub period: f64,
    /// bit/s
    pub bitrate: u32,
    /// Frames per period (heartbeats amortised, hence fractional).
    pub frames_per_period: f64,
    /// Worst-case bits per period.
    pub bits_per_period: f64,
    /// bits_per_period / (bitrate × period): 1.0 is a full bus.
    pub load: f64,
    /// The share the traffic may take.
    pub max_load: f64,
    /// The shortest period at which this traffic stays within `max_load`, s (`None`: none does,
    /// the heartbeats alone exceed it).
    pub shortest_period: Option<f64>,
}

/// A bus load above its limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusOverload(pub BusLoad);

impl fmt::Display for BusOverload {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.0;
        write!(
            f,
            "the cyclic traffic takes {:.1} % of the CAN bus, above the limit of {:.1} % ([bus].max_load = {}): \
             {} axes, {:.2} frames and {:.1} bits per period of {} ms at {} kbit/s (worst-case bit stuffing); \
             use fewer axes on this bus, a longer [controller].period{} or a higher [bus].bitrate (up to 1000 kbit/s)",
            l.load * 100.0,
            l.max_load * 100.0,
            l.max_load,
            l.axes,
            l.frames_per_period,
            l.bits_per_period,
            short(l.period * 1e3),
            short(f64::from(l.bitrate) / 1e3),
            match l.shortest_period {
                Some(t) => format!(" (at least {} ms at this bit rate)", short(t * 1e3)),
                None => String::new(),
            }
        )
    }
}

impl std::error::Error for BusOverload {}

/// `x` with at most 3 decimals, trailing zeros dropped: 6, 0.5, 21.249.
fn short(x: f64) -> String {
    let s = format!("{x:.3}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

impl BusLoad {
    /// `Ok` if the load is within `max_load` (a load that is not a number is refused too).
    pub fn check(&self) -> Result<(), BusOverload> {
        if self.load <= self.max_load {
            Ok(())
        } else {
            Err(BusOverload(*self))
        }
    }
}

/// Frames per period of a heartbeat every `every` s.
fn per_period(period: f64, every: Option<f64>) -> f64 {
    match every {
        Some(t) if t.is_finite() && t > 0.0 => period / t,
        _ => 0.0,
    }
}

/// The worst-case load of one period's cyclic traffic: one SYNC, each axis's TPDOs and RPDO, the
/// heartbeats amortised. `period` in s, `bitrate` in bit/s, `host_heartbeat` in s, `max_load` a
/// share of the bus (0…1).
pub fn bus_load(
    period: f64,
    bitrate: u32,
    host_heartbeat: Option<f64>,
    axes: &[AxisTraffic],
    max_load: f64,
) -> BusLoad {
    let heartbeat_bits = f64::from(frame_bits(HEARTBEAT_BYTES));
    // Per period, independent of its length: SYNC and the PDOs.
    let mut fixed_frames = 1.0;
    let mut fixed_bits = f64::from(frame_bits(SYNC_BYTES));
    // Per second: the heartbeats.
    let mut heartbeats_per_s = per_period(1.0, host_heartbeat);
    for a in axes {
        fixed_frames += 2.0;
        fixed_bits += f64::from(frame_bits(a.tpdo_bytes)) + f64::from(frame_bits(a.rpdo_bytes));
        if let Some(n) = a.tpdo2_bytes {
            fixed_frames += 1.0;
            fixed_bits += f64::from(frame_bits(n));
        }
        heartbeats_per_s += per_period(1.0, a.heartbeat);
    }
    let frames_per_period = fixed_frames + heartbeats_per_s * period;
    let bits_per_period = fixed_bits + heartbeats_per_s * heartbeat_bits * period;
    let rate = f64::from(bitrate);
    let load = bits_per_period / (rate * period);
    // fixed/(R T) + h/R ≤ m  ⇔  T ≥ fixed / (R m − h), h the heartbeat bits per second.
    let room = rate * max_load - heartbeats_per_s * heartbeat_bits;
    let shortest_period = (room > 0.0).then(|| fixed_bits / room);
    BusLoad {
        axes: axes.len(),
        period,
        bitrate,
        frames_per_period,
        bits_per_period,
        load,
        max_load,
        shortest_period,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * b.abs().max(1.0)
    }

    #[test]
    fn frame_lengths_follow_davis_et_al() {
        // 8n + 47 + ⌊(33 + 8n)/4⌋:
        // n = 0: 0 + 47 + ⌊33/4⌋ = 47 + 8 = 55
        // n = 1: 8 + 47 + ⌊41/4⌋ = 55 + 10 = 65
        // n = 4: 32 + 47 + ⌊65/4⌋ = 79 + 16 = 95
        // n = 6: 48 + 47 + ⌊81/4⌋ = 95 + 20 = 115
        // n = 8: 64 + 47 + ⌊97/4⌋ = 111 + 24 = 135 (the figure usually quoted for 8 bytes)
        assert_eq!(frame_bits(0), 55);
        assert_eq!(frame_bits(1), 65);
        assert_eq!(frame_bits(4), 95);
        assert_eq!(frame_bits(6), 115);
        assert_eq!(frame_bits(8), 135);
    }

    #[test]
    fn one_axis_at_6_ms_on_1_mbit() {
        // SYNC 55 + TPDO1 115 + RPDO1 95 = 265 bits, 3 frames.
        // Heartbeats every 100 ms, host and drive: 2 × 6/100 = 0.12 frames × 65 bits = 7.8 bits.
        // 272.8 bits in 1e6 × 0.006 = 6000 bit times: 4.5466… %.
        // Shortest period: 265 / (0.7e6 − 2 × 10 × 65) = 265 / 698 700 s = 0.37927… ms.
        let l = bus_load(
            0.006,
            1_000_000,
            Some(0.1),
            &[AxisTraffic::cia402(Some(0.1), false)],
            0.70,
        );
        assert_eq!(l.axes, 1);
        assert!(close(l.frames_per_period, 3.12), "{l:?}");
        assert!(close(l.bits_per_period, 272.8), "{l:?}");
        assert!(close(l.load, 272.8 / 6000.0), "{l:?}");
        assert!(
            close(l.shortest_period.unwrap(), 265.0 / 698_700.0),
            "{l:?}"
        );
        assert!(l.check().is_ok());
    }

    #[test]
    fn feedback_adds_one_tpdo2_frame_per_axis_and_period() {
        // SYNC 55 + TPDO1 115 + TPDO2 115 (6 bytes) + RPDO1 95 = 380 bits, 4 frames; heartbeats
        // as above, 7.8 bits and 0.12 frames: 387.8 bits in 6000 bit times.
        // Shortest period: 380 / 698 700 s.
        let axis = AxisTraffic::cia402(Some(0.1), true);
        let l = bus_load(0.006, 1_000_000, Some(0.1), &[axis], 0.70);
        assert!(close(l.frames_per_period, 4.12), "{l:?}");
        assert!(close(l.bits_per_period, 387.8), "{l:?}");
        assert!(close(l.load, 387.8 / 6000.0), "{l:?}");
        assert!(
            close(l.shortest_period.unwrap(), 380.0 / 698_700.0),
            "{l:?}"
        );
    }

    #[test]
    fn two_axes_at_6_ms_on_1_mbit_is_the_example_file() {
        // 55 + 2 × (115 + 95) = 475 bits; heartbeats 3 × 0.06 × 65 = 11.7 bits; 486.7 / 6000.
        let axis = AxisTraffic::cia402(Some(0.1), false);
        let l = bus_load(0.006, 1_000_000, Some(0.1), &[axis, axis], 0.70);
        assert!(close(l.frames_per_period, 5.18), "{l:?}");
        assert!(close(l.bits_per_period, 486.7), "{l:?}");
        assert!(close(l.load, 486.7 / 6000.0), "{l:?}");
    }

    #[test]
    fn eight_axes_at_1_ms_on_125_kbit_are_refused_with_the_figures() {
        // 55 + 8 × 210 = 1735 bits; heartbeats 9 × (1/100) × 65 = 5.85 bits → 1740.85 bits;
        // 17 + 0.09 = 17.09 frames; 125 000 × 0.001 = 125 bit times: 1392.68 %.
        // Shortest period: 1735 / (0.7 × 125 000 − 9 × 10 × 65) = 1735 / 81 650 s = 21.249 ms.
        let axes = [AxisTraffic::cia402(Some(0.1), false); 8];
        let l = bus_load(0.001, 125_000, Some(0.1), &axes, 0.70);
        assert!(close(l.bits_per_period, 1740.85), "{l:?}");
        assert!(close(l.frames_per_period, 17.09), "{l:?}");
        assert!(close(l.load, 1740.85 / 125.0), "{l:?}");
        let e = l.check().unwrap_err().to_string();
        for part in [
            "1392.7 %",
            "70.0 %",
            "8 axes",
            "17.09 frames",
            "1740.",
            "1 ms",
            "125 kbit/s",
            "21.249 ms",
            "fewer axes",
            "longer [controller].period",
            "higher [bus].bitrate",
        ] {
            assert!(e.contains(part), "{part:?} not in {e}");
        }
    }

    #[test]
    fn without_heartbeats_and_at_the_limit() {
        // One axis, no heartbeats, 265 bits per period at 1 Mbit/s: a period of 265 µs / 0.5
        // = 530 µs is exactly 50 %.
        let axis = AxisTraffic::cia402(None, false);
        let l = bus_load(530e-6, 1_000_000, None, &[axis], 0.5);
        assert!(close(l.load, 0.5), "{l:?}");
        assert!(close(l.frames_per_period, 3.0), "{l:?}");
        // A zero heartbeat period (CiA 301: disabled) counts as none.
        let l0 = bus_load(
            530e-6,
            1_000_000,
            Some(0.0),
            &[AxisTraffic::cia402(Some(0.0), false)],
            0.5,
        );
        assert_eq!(l0.bits_per_period, 265.0);
        // A period of zero is an infinite load, refused; NaN too.
        assert!(bus_load(0.0, 1_000_000, None, &[axis], 0.7)
            .check()
            .is_err());
        assert!(bus_load(f64::NAN, 1_000_000, None, &[axis], 0.7)
            .check()
            .is_err());
        // Heartbeats alone over the limit: no period helps.
        let l = bus_load(0.001, 10_000, Some(0.001), &[axis], 0.7);
        assert_eq!(l.shortest_period, None);
    }
}
