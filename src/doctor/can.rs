//! The CAN interface of the configuration: present, up, a CAN interface (ARPHRD_CAN), for real
//! CAN its bit rate against `[bus].bitrate`, `restart-ms` and bus state (from
//! `ip -details -json link show`), `txqueuelen`, on PREEMPT_RT its IRQ thread's priority against
//! `[rt].priority`; and the bus load of the configured axes at the period.
//!
//! Reads `/sys/class/net/IF`, `/proc/*/comm`, `/proc/PID/stat`; runs `ip` (read-only) when the
//! link details come from it. Changes nothing.

use serde_json::Value;

use super::{Finding, LinkDetails, Needs, Root, Verdict};

/// `/sys/class/net/IF/type` of a CAN interface (ARPHRD_CAN, linux/if_arp.h).
pub const ARPHRD_CAN: u32 = 280;
/// IFF_UP in `/sys/class/net/IF/flags`.
const IFF_UP: u32 = 0x1;

/// What `ip -details -json link show IF` says of a CAN link.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CanLink {
    /// `linkinfo.info_kind`: `can`, `vcan`, …
    pub kind: Option<String>,
    /// `linkinfo.info_data.state`: ERROR-ACTIVE, ERROR-WARNING, ERROR-PASSIVE, BUS-OFF, STOPPED.
    pub state: Option<String>,
    /// `linkinfo.info_data.restart_ms`.
    pub restart_ms: Option<u64>,
    /// `linkinfo.info_data.bittiming.bitrate`, bit/s.
    pub bitrate: Option<u64>,
}

/// Reads a [`CanLink`] from the JSON `ip -details -json link show IF` prints (an array of one
/// link); `None` if it is not that.
pub fn parse_ip_details(json: &str) -> Option<CanLink> {
    let v: Value = serde_json::from_str(json).ok()?;
    let link = v.as_array()?.first()?;
    let info = link.get("linkinfo");
    let data = info.and_then(|i| i.get("info_data"));
    Some(CanLink {
        kind: info
            .and_then(|i| i.get("info_kind"))
            .and_then(Value::as_str)
            .map(str::to_string),
        state: data
            .and_then(|d| d.get("state"))
            .and_then(Value::as_str)
            .map(str::to_string),
        restart_ms: data
            .and_then(|d| d.get("restart_ms"))
            .and_then(Value::as_u64),
        bitrate: data
            .and_then(|d| d.get("bittiming"))
            .and_then(|b| b.get("bitrate"))
            .and_then(Value::as_u64),
    })
}

fn ip_details(interface: &str, source: &LinkDetails) -> Option<String> {
    match source {
        LinkDetails::Given(text) => text.clone(),
        LinkDetails::Ip => std::process::Command::new("ip")
            .args(["-details", "-json", "link", "show", "dev", interface])
            .stderr(std::process::Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .and_then(|o| String::from_utf8(o.stdout).ok()),
    }
}

/// The `rt_priority` (field 40) of the text of `/proc/PID/stat`, whose comm (field 2, in
/// parentheses) may hold spaces.
pub fn stat_rt_priority(stat: &str) -> Option<u32> {
    let after = &stat[stat.rfind(')')? + 1..];
    // Fields from 3 (state) on: rt_priority is field 40.
    after.split_whitespace().nth(40 - 3)?.parse().ok()
}

/// The checks of every interface of `needs`, then the bus load.
pub fn check(root: &Root, needs: &Needs, source: &LinkDetails, realtime: bool) -> Vec<Finding> {
    let mut out = Vec::new();
    if needs.config.is_none() {
        out.push(Finding::new(
            "can.interface",
            Verdict::Warn,
            "no configuration given",
            "give --config FILE (the daemon's) to check its CAN interface, bit rate, bus load \
             and [rt] settings; without it the real-time thread's defaults are assumed",
        ));
        return out;
    }
    for interface in &needs.interfaces {
        out.extend(interface_checks(root, needs, interface, source, realtime));
    }
    if let Some(load) = &needs.bus_load {
        let seen = format!(
            "{:.1} % of {} kbit/s ({:.2} frames, {:.0} bits per period of {} ms, {} axes); \
             [bus].max_load {:.0} %",
            load.load * 100.0,
            load.bitrate / 1000,
            load.frames_per_period,
            load.bits_per_period,
            load.period * 1e3,
            load.axes,
            load.max_load * 100.0
        );
        out.push(match load.check() {
            Ok(()) => Finding::pass("can.bus_load", seen),
            Err(e) => Finding::new("can.bus_load", Verdict::Fail, seen, e.to_string()),
        });
    }
    out
}

fn interface_checks(
    root: &Root,
    needs: &Needs,
    name: &str,
    source: &LinkDetails,
    realtime: bool,
) -> Vec<Finding> {
    let dir = format!("/sys/class/net/{name}");
    if !root.exists(&dir) {
        return vec![Finding::new(
            "can.interface",
            Verdict::Fail,
            format!("{name}: no such interface ({dir} absent)"),
            format!(
                "the daemon cannot open {name}. A real bus: load the adapter's driver and \
                 `ip link set {name} up type can bitrate {} restart-ms 100`; a test bench: \
                 `modprobe vcan; ip link add dev {name} type vcan; ip link set up {name}`",
                needs.bitrate.unwrap_or(1_000_000)
            ),
        )];
    }
    let mut out = Vec::new();
    let ty: Option<u32> = root
        .read(&format!("{dir}/type"))
        .and_then(|t| t.parse().ok());
    if ty != Some(ARPHRD_CAN) {
        out.push(Finding::new(
            "can.interface",
            Verdict::Fail,
            format!(
                "{name}: type {} (a CAN interface is {ARPHRD_CAN}, ARPHRD_CAN)",
                ty.map_or("unknown".into(), |t| t.to_string())
            ),
            format!("[drive].interface = \"{name}\" must name a CAN interface"),
        ));
        return out;
    }
    let details = ip_details(name, source).and_then(|j| parse_ip_details(&j));
    // A virtual interface has no device behind it; ip names the kind when it is available.
    let hardware = root.exists(&format!("{dir}/device"));
    let kind = details
        .as_ref()
        .and_then(|d| d.kind.clone())
        .unwrap_or_else(|| if hardware { "can" } else { "vcan" }.to_string());
    let is_virtual = kind == "vcan" || kind == "vxcan";
    let flags = root
        .read(&format!("{dir}/flags"))
        .and_then(|f| u32::from_str_radix(f.trim_start_matches("0x"), 16).ok());
    let operstate = root.read(&format!("{dir}/operstate")).unwrap_or_default();
    let up = flags.is_some_and(|f| f & IFF_UP != 0);
    let seen = format!(
        "{name}: {kind}, {} (operstate {operstate}, flags {})",
        if up { "up" } else { "down" },
        flags.map_or("unknown".into(), |f| format!("{f:#x}"))
    );
    out.push(if up {
        Finding::pass("can.interface", seen)
    } else {
        Finding::new(
            "can.interface",
            Verdict::Fail,
            seen,
            if is_virtual {
                format!("ip link set up {name}")
            } else {
                format!(
                    "ip link set {name} up type can bitrate {} restart-ms 100",
                    needs.bitrate.unwrap_or(1_000_000)
                )
            },
        )
    });

    if !is_virtual {
        out.extend(link_checks(name, needs, details.as_ref(), source));
    }

    const TXQ: &str = "can.txqueuelen";
    // Per period the host queues one SYNC and an RPDO per axis, and now and then a heartbeat.
    let per_period = 1 + needs.axes as u64 + 1;
    match root
        .read(&format!("{dir}/tx_queue_len"))
        .and_then(|t| t.parse::<u64>().ok())
    {
        None => out.push(Finding::unreadable(TXQ, &format!("{dir}/tx_queue_len"))),
        Some(q) => {
            let seen = format!(
                "{name}: txqueuelen {q}; the host queues up to {per_period} frames per period"
            );
            out.push(if q >= 2 * per_period {
                Finding::pass(TXQ, seen)
            } else {
                Finding::new(
                    TXQ,
                    Verdict::Warn,
                    seen,
                    format!(
                        "a queue shorter than two periods' frames overflows (ENOBUFS, a bus \
                         error) when a period's frames wait behind a retransmission: \
                         `ip link set {name} txqueuelen {}`",
                        2 * per_period
                    ),
                )
            });
        }
    }

    out.push(irq_thread(root, needs, name, is_virtual, realtime));
    out
}

fn link_checks(
    name: &str,
    needs: &Needs,
    details: Option<&CanLink>,
    source: &LinkDetails,
) -> Vec<Finding> {
    let Some(d) = details else {
        let why = match source {
            LinkDetails::Ip => "`ip -details -json link show` gave nothing (iproute2 missing?)",
            LinkDetails::Given(_) => "no link details given",
        };
        return vec![Finding::new(
            "can.bitrate",
            Verdict::Warn,
            format!("{name}: bit rate, restart-ms and state unknown: {why}"),
            "install iproute2 (ip) to check them",
        )];
    };
    let mut out = Vec::new();
    let want = needs.bitrate;
    let seen = format!(
        "{name}: {} bit/s; [bus].bitrate {}",
        d.bitrate.map_or("no bit timing".into(), |b| b.to_string()),
        want.map_or("not set".into(), |b| b.to_string())
    );
    out.push(match (d.bitrate, want) {
        (Some(b), Some(w)) if b == u64::from(w) => Finding::pass("can.bitrate", seen),
        (got, w) => Finding::new(
            "can.bitrate",
            Verdict::Fail,
            seen,
            format!(
                "{}: `ip link set {name} down; ip link set {name} up type can bitrate {} \
                 restart-ms 100` (every node of the bus must use the same)",
                if got.is_none() {
                    "the interface has no bit timing"
                } else {
                    "the interface's bit rate is not the configuration's"
                },
                w.unwrap_or(1_000_000)
            ),
        ),
    });
    let restart = d.restart_ms.unwrap_or(0);
    let seen = format!("{name}: restart-ms {restart}");
    out.push(if restart > 0 {
        Finding::pass("can.restart_ms", seen)
    } else {
        Finding::new(
            "can.restart_ms",
            Verdict::Warn,
            seen,
            format!(
                "after a bus-off the controller stays off the bus until restarted by hand \
                 (`ip link set {name} type can restart`): set automatic recovery with \
                 `ip link set {name} type can restart-ms 100` (the interface down first)"
            ),
        )
    });
    let state = d.state.clone().unwrap_or_else(|| "unknown".into());
    let seen = format!("{name}: {state}");
    out.push(match state.as_str() {
        "ERROR-ACTIVE" => Finding::pass("can.state", seen),
        "ERROR-WARNING" | "ERROR-PASSIVE" => Finding::new(
            "can.state",
            Verdict::Warn,
            seen,
            "the controller's error counters are high: check the wiring, the 120 Ω terminations \
             at both ends, and that every node runs the same bit rate (ip -details -statistics \
             link show)",
        ),
        "BUS-OFF" => Finding::new(
            "can.state",
            Verdict::Fail,
            seen,
            format!(
                "the controller is off the bus after too many errors: fix the cause (wiring, \
                 terminations, bit rate, a node missing), then `ip link set {name} type can \
                 restart` or set restart-ms"
            ),
        ),
        _ => Finding::new(
            "can.state",
            Verdict::Fail,
            seen,
            format!("the controller is not on the bus: ip link set {name} up"),
        ),
    });
    out
}

fn irq_thread(root: &Root, needs: &Needs, name: &str, is_virtual: bool, realtime: bool) -> Finding {
    const CHECK: &str = "can.irq_thread";
    if is_virtual {
        return Finding::pass(CHECK, format!("{name}: virtual, no interrupt"));
    }
    if !realtime {
        return Finding::pass(
            CHECK,
            format!("{name}: not PREEMPT_RT, the interrupt is handled in hard IRQ context"),
        );
    }
    // PREEMPT_RT threads each handler as irq/N-NAME (comm is cut at 15 bytes).
    let thread = root.list("/proc").into_iter().find_map(|pid| {
        if !pid.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        let comm = root.read(&format!("/proc/{pid}/comm"))?;
        let (_, dev) = comm.strip_prefix("irq/")?.split_once('-')?;
        (dev == name || (comm.len() == 15 && name.starts_with(dev))).then_some((pid, comm))
    });
    let Some((pid, comm)) = thread else {
        return Finding::new(
            CHECK,
            Verdict::Warn,
            format!("{name}: no irq/N-{name} thread in /proc"),
            "a USB adapter's frames arrive through its host controller's interrupt \
             (irq/N-xhci_hcd): give that thread a priority above [rt].priority with chrt",
        );
    };
    let Some(prio) = root
        .read(&format!("/proc/{pid}/stat"))
        .and_then(|s| stat_rt_priority(&s))
    else {
        return Finding::unreadable(CHECK, &format!("/proc/{pid}/stat"));
    };
    let seen = format!(
        "{name}: {comm} (pid {pid}) SCHED_FIFO priority {prio}; [rt].priority {}",
        needs.priority
    );
    if prio > needs.priority as u32 {
        Finding::pass(CHECK, seen)
    } else {
        Finding::new(
            CHECK,
            Verdict::Warn,
            seen,
            format!(
                "the thread that receives the drives' TPDOs runs below the loop, so any \
                 real-time thread between the two delays them: `chrt -f -p {} {pid}` (at boot: a \
                 udev rule or a oneshot unit running chrt on `pgrep -x {comm}`)",
                (needs.priority + 1).min(99)
            ),
        )
    }
}
