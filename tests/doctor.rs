//! `fracaxis doctor` on fabricated `/proc` and `/sys` trees: the cases no machine here has
//! (PREEMPT_RT, isolated CPUs, a real CAN interface with a bit rate, a bus-off, throttling, THP
//! always). Each test writes the figures into the tree and asserts the verdicts and the figures
//! the findings report, against the values written.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use fracaxis::doctor::{self, LinkDetails, Needs, Options, Report, Root, Verdict};

/// A fresh directory standing for `/`, removed on drop.
struct Tree(PathBuf);

impl Tree {
    fn new() -> Self {
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "fracaxis-doctor-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Tree(dir)
    }
    fn put(&self, abs: &str, text: &str) -> &Self {
        let p = self.0.join(abs.trim_start_matches('/'));
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
        self
    }
    fn dir(&self, abs: &str) -> &Self {
        std::fs::create_dir_all(self.0.join(abs.trim_start_matches('/'))).unwrap();
        self
    }
    fn root(&self) -> Root {
        Root::at(&self.0)
    }
}

impl Drop for Tree {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn limits(rtprio: &str, memlock: &str) -> String {
    format!(
        "Limit                     Soft Limit           Hard Limit           Units     \n\
         Max locked memory         {memlock:<20} {memlock:<20} bytes     \n\
         Max realtime priority     {rtprio:<20} {rtprio:<20}           \n"
    )
}

fn status(cap_eff: &str) -> String {
    format!("Name:\tfracaxis\nUid:\t998\t998\t998\t998\nCapEff:\t{cap_eff}\n")
}

/// A `/proc/PID/stat` line whose comm holds a space and whose rt_priority (field 40) is `prio`.
fn stat(pid: u32, comm: &str, prio: u32) -> String {
    // Fields 3 … 39 (37 of them), then 40 rt_priority, 41 policy (1 = SCHED_FIFO).
    let middle: Vec<String> = (3..40)
        .map(|i| if i == 3 { "S".into() } else { "0".into() })
        .collect();
    format!("{pid} ({comm}) {} {prio} 1 0 0 0\n", middle.join(" "))
}

/// The machine a control PC should be: PREEMPT_RT, tsc, privileges, no throttling, CPU 3
/// isolated, performance governor, shallow idle states only, THP madvise, can0 up at 1 Mbit/s
/// with restart-ms, its IRQ thread above the loop.
fn fit_machine() -> Tree {
    let t = Tree::new();
    t.put("/sys/kernel/realtime", "1\n")
        .put("/proc/sys/kernel/version", "#1 SMP PREEMPT_RT Debian 6.1.0-59\n")
        .put("/sys/devices/system/clocksource/clocksource0/current_clocksource", "tsc\n")
        .put("/sys/devices/system/clocksource/clocksource0/available_clocksource", "tsc hpet acpi_pm\n")
        .put("/proc/self/limits", &limits("99", "unlimited"))
        .put("/proc/self/status", &status("0000000000000000"))
        .put("/proc/sys/kernel/sched_rt_runtime_us", "-1\n")
        .put("/proc/sys/kernel/sched_rt_period_us", "1000000\n")
        .put("/proc/cmdline", "BOOT_IMAGE=/vmlinuz root=/dev/sda1 isolcpus=managed_irq,domain,3 nohz_full=3 rcu_nocbs=3 quiet\n")
        .put("/sys/devices/system/cpu/online", "0-3\n")
        .put("/sys/devices/system/cpu/cpu3/cpufreq/scaling_governor", "performance\n")
        .put("/sys/devices/system/cpu/cpu3/cpuidle/state0/name", "POLL\n")
        .put("/sys/devices/system/cpu/cpu3/cpuidle/state0/latency", "0\n")
        .put("/sys/devices/system/cpu/cpu3/cpuidle/state0/disable", "0\n")
        .put("/sys/devices/system/cpu/cpu3/cpuidle/state1/name", "C1\n")
        .put("/sys/devices/system/cpu/cpu3/cpuidle/state1/latency", "2\n")
        .put("/sys/devices/system/cpu/cpu3/cpuidle/state1/disable", "0\n")
        // A deep state, disabled: not counted.
        .put("/sys/devices/system/cpu/cpu3/cpuidle/state2/name", "C6\n")
        .put("/sys/devices/system/cpu/cpu3/cpuidle/state2/latency", "133\n")
        .put("/sys/devices/system/cpu/cpu3/cpuidle/state2/disable", "1\n")
        .put("/sys/kernel/mm/transparent_hugepage/enabled", "always [madvise] never\n")
        .put("/sys/class/net/can0/type", "280\n")
        .put("/sys/class/net/can0/flags", "0x40081\n")
        .put("/sys/class/net/can0/operstate", "up\n")
        .put("/sys/class/net/can0/tx_queue_len", "10\n")
        .dir("/sys/class/net/can0/device")
        .put("/proc/1/comm", "systemd\n")
        .put("/proc/1/stat", &stat(1, "systemd", 0))
        .put("/proc/417/comm", "irq/45-can0\n")
        .put("/proc/417/stat", &stat(417, "irq/45-can0", 90));
    t
}

fn can_json(bitrate: u32, restart_ms: u32, state: &str) -> String {
    format!(
        r#"[{{"ifindex":5,"ifname":"can0","flags":["NOARP","UP","LOWER_UP","ECHO"],"mtu":16,
        "operstate":"UP","txqlen":10,"link_type":"can","linkinfo":{{"info_kind":"can",
        "info_data":{{"ctrlmode":[],"state":"{state}","berr_counter":{{"tx":0,"rx":0}},
        "restart_ms":{restart_ms},"bittiming":{{"bitrate":{bitrate},"sample_point":"0.875",
        "tq":125,"prop_seg":6,"phase_seg1":7,"phase_seg2":2,"sjw":1,"brp":1}},"clock":8000000}}}}}}]"#
    )
}

fn needs(interface: &str) -> Needs {
    Needs {
        config: Some(PathBuf::from("fabricated.toml")),
        priority: 80,
        cpu: Some(3),
        require_realtime: false,
        period: 0.006,
        interfaces: vec![interface.into()],
        bitrate: Some(1_000_000),
        axes: 1,
        bus_load: None,
    }
}

fn run(root: Root, needs: &Needs, ip: Option<String>) -> Report {
    doctor::run(
        needs,
        &Options {
            root,
            link: LinkDetails::Given(ip),
            measure: None,
        },
    )
}

fn verdict(r: &Report, check: &str) -> Verdict {
    r.get(check)
        .unwrap_or_else(|| panic!("no finding {check}: {r}"))
        .verdict
}

fn seen<'a>(r: &'a Report, check: &str) -> &'a str {
    &r.get(check).unwrap().seen
}

#[test]
fn a_fit_machine_passes_every_check() {
    let t = fit_machine();
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    for f in &r.findings {
        assert_eq!(f.verdict, Verdict::Pass, "{r}");
    }
    // The figures written into the tree come back.
    assert!(seen(&r, "kernel.preempt_rt").contains("PREEMPT_RT"));
    assert!(seen(&r, "privileges.rtprio").contains("RLIMIT_RTPRIO 99"));
    assert!(seen(&r, "privileges.memlock").contains("RLIMIT_MEMLOCK unlimited"));
    assert!(seen(&r, "cpu.isolation").contains("isolcpus 3, nohz_full 3, rcu_nocbs 3; online 0-3"));
    // The unit's CPUAffinity= advice: the housekeeping CPUs, the loop's own excluded.
    assert!(r
        .get("cpu.isolation")
        .unwrap()
        .advice
        .contains("CPUAffinity=0-2"));
    assert!(seen(&r, "cpu.governor").contains("cpu3 performance"));
    // The disabled 133 µs state is not the deepest enabled one: C1 at 2 µs is.
    assert!(seen(&r, "cpu.idle_states").contains("state1 (C1), exit latency 2 µs"));
    assert!(seen(&r, "can.bitrate").contains("1000000 bit/s"));
    assert!(seen(&r, "can.restart_ms").contains("restart-ms 100"));
    assert!(seen(&r, "can.irq_thread").contains("irq/45-can0 (pid 417) SCHED_FIFO priority 90"));
    assert_eq!(r.worst(), Verdict::Pass);
}

#[test]
fn a_stock_kernel_warns_and_does_not_fail() {
    let t = fit_machine();
    std::fs::remove_file(t.0.join("sys/kernel/realtime")).unwrap();
    t.put(
        "/proc/sys/kernel/version",
        "#1 SMP PREEMPT_DYNAMIC Debian 6.1.153-1\n",
    )
    .put(
        "/sys/devices/system/clocksource/clocksource0/current_clocksource",
        "hpet\n",
    );
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "kernel.preempt_rt"), Verdict::Warn);
    assert!(seen(&r, "kernel.preempt_rt").contains("PREEMPT_DYNAMIC"));
    assert_eq!(verdict(&r, "kernel.clocksource"), Verdict::Warn);
    // Without PREEMPT_RT the interrupt is not a thread: nothing to compare.
    assert_eq!(verdict(&r, "can.irq_thread"), Verdict::Pass);
    assert!(seen(&r, "can.irq_thread").contains("not PREEMPT_RT"));
    assert_eq!(r.worst(), Verdict::Warn);
}

#[test]
fn preempt_rt_in_uname_alone_is_recognised() {
    let t = fit_machine();
    std::fs::remove_file(t.0.join("sys/kernel/realtime")).unwrap();
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "kernel.preempt_rt"), Verdict::Pass);
}

#[test]
fn missing_privileges_warn_unless_realtime_is_required() {
    let t = fit_machine();
    t.put("/proc/self/limits", &limits("50", "8388608"))
        .put("/proc/self/status", &status("0000000000000000"));
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "privileges.rtprio"), Verdict::Warn);
    assert!(seen(&r, "privileges.rtprio").contains("RLIMIT_RTPRIO 50, CAP_SYS_NICE not held"));
    assert!(seen(&r, "privileges.rtprio").contains("uid 998"));
    assert_eq!(verdict(&r, "privileges.memlock"), Verdict::Warn);
    assert!(seen(&r, "privileges.memlock").contains("8388608 bytes"));
    let strict = Needs {
        require_realtime: true,
        ..needs("can0")
    };
    let r = run(
        t.root(),
        &strict,
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "privileges.rtprio"), Verdict::Fail);
    assert_eq!(verdict(&r, "privileges.memlock"), Verdict::Fail);
    // The capabilities stand in for the limits: bits 23 (CAP_SYS_NICE) and 14 (CAP_IPC_LOCK).
    t.put(
        "/proc/self/status",
        &status(&format!("{:016x}", (1u64 << 23) | (1u64 << 14))),
    );
    let r = run(
        t.root(),
        &strict,
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "privileges.rtprio"), Verdict::Pass);
    assert_eq!(verdict(&r, "privileges.memlock"), Verdict::Pass);
}

#[test]
fn rt_throttling_at_the_default_warns_with_its_share() {
    let t = fit_machine();
    t.put("/proc/sys/kernel/sched_rt_runtime_us", "950000\n");
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "privileges.rt_throttling"), Verdict::Warn);
    assert!(seen(&r, "privileges.rt_throttling").contains("95 %"));
    // 1 s − 0.95 s of each period: 50 ms stopped.
    assert!(r
        .get("privileges.rt_throttling")
        .unwrap()
        .advice
        .contains("50 ms"));
}

#[test]
fn isolation_advice_follows_the_command_line_and_rt_cpu() {
    let t = fit_machine();
    t.put("/proc/cmdline", "root=/dev/sda1 quiet\n");
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "cpu.isolation"), Verdict::Warn);
    let advice = &r.get("cpu.isolation").unwrap().advice;
    assert!(
        advice.contains("isolcpus=3 nohz_full=3 rcu_nocbs=3"),
        "{advice}"
    );
    // [rt].cpu not set, CPU 2 isolated: the advice names it.
    t.put("/proc/cmdline", "isolcpus=2 nohz_full=2 rcu_nocbs=2\n");
    let unpinned = Needs {
        cpu: None,
        ..needs("can0")
    };
    let r = run(
        t.root(),
        &unpinned,
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "cpu.isolation"), Verdict::Warn);
    let advice = &r.get("cpu.isolation").unwrap().advice;
    assert!(advice.contains("`cpu = 2` to [rt];"), "{advice}");
    assert!(advice.contains("CPUAffinity=0-1,3"), "{advice}");
    // A CPU that is not online cannot take the loop.
    let offline = Needs {
        cpu: Some(7),
        ..needs("can0")
    };
    let r = run(
        t.root(),
        &offline,
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "cpu.isolation"), Verdict::Fail);
}

#[test]
fn deep_idle_states_governor_and_thp_always_warn() {
    let t = fit_machine();
    t.put("/sys/devices/system/cpu/cpu3/cpuidle/state2/disable", "0\n")
        .put(
            "/sys/devices/system/cpu/cpu3/cpufreq/scaling_governor",
            "powersave\n",
        )
        .put(
            "/sys/kernel/mm/transparent_hugepage/enabled",
            "[always] madvise never\n",
        );
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "cpu.idle_states"), Verdict::Warn);
    assert!(seen(&r, "cpu.idle_states").contains("state2 (C6), exit latency 133 µs"));
    let advice = &r.get("cpu.idle_states").unwrap().advice;
    assert!(advice.contains("/dev/cpu_dma_latency") && advice.contains("PrivateDevices=yes"));
    assert_eq!(verdict(&r, "cpu.governor"), Verdict::Warn);
    assert!(seen(&r, "cpu.governor").contains("cpu3 powersave"));
    assert_eq!(verdict(&r, "cpu.thp"), Verdict::Warn);
    assert!(seen(&r, "cpu.thp").contains("always"));
}

#[test]
fn a_bus_off_interface_fails_and_no_restart_ms_warns() {
    let t = fit_machine();
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 0, "BUS-OFF")),
    );
    assert_eq!(verdict(&r, "can.state"), Verdict::Fail);
    assert!(seen(&r, "can.state").contains("BUS-OFF"));
    assert_eq!(verdict(&r, "can.restart_ms"), Verdict::Warn);
    assert_eq!(r.worst(), Verdict::Fail);
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "ERROR-PASSIVE")),
    );
    assert_eq!(verdict(&r, "can.state"), Verdict::Warn);
}

#[test]
fn a_bit_rate_other_than_the_configurations_fails() {
    let t = fit_machine();
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(500_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "can.bitrate"), Verdict::Fail);
    assert!(seen(&r, "can.bitrate").contains("500000 bit/s; [bus].bitrate 1000000"));
}

#[test]
fn the_irq_thread_below_the_loop_warns() {
    let t = fit_machine();
    t.put("/proc/417/stat", &stat(417, "irq/45-can0", 50));
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "can.irq_thread"), Verdict::Warn);
    assert!(seen(&r, "can.irq_thread").contains("priority 50; [rt].priority 80"));
    assert!(r
        .get("can.irq_thread")
        .unwrap()
        .advice
        .contains("chrt -f -p 81 417"));
}

#[test]
fn a_missing_down_or_foreign_interface_fails() {
    let t = fit_machine();
    let r = run(t.root(), &needs("can1"), None);
    assert_eq!(verdict(&r, "can.interface"), Verdict::Fail);
    assert!(seen(&r, "can.interface").contains("can1: no such interface"));
    // Down: IFF_UP (bit 0) clear.
    t.put("/sys/class/net/can0/flags", "0x80\n");
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 100, "STOPPED")),
    );
    assert_eq!(verdict(&r, "can.interface"), Verdict::Fail);
    assert!(seen(&r, "can.interface").contains("down"));
    // Ethernet (ARPHRD_ETHER = 1) is no CAN interface.
    t.put("/sys/class/net/eth0/type", "1\n");
    let r = run(t.root(), &needs("eth0"), None);
    assert_eq!(verdict(&r, "can.interface"), Verdict::Fail);
    assert!(seen(&r, "can.interface").contains("type 1"));
}

#[test]
fn a_vcan_interface_needs_no_bit_rate_and_has_no_irq() {
    let t = fit_machine();
    t.put("/sys/class/net/vcan0/type", "280\n")
        .put("/sys/class/net/vcan0/flags", "0xc1\n")
        .put("/sys/class/net/vcan0/operstate", "unknown\n")
        .put("/sys/class/net/vcan0/tx_queue_len", "1000\n");
    let json = r#"[{"ifname":"vcan0","linkinfo":{"info_kind":"vcan"}}]"#;
    let r = run(t.root(), &needs("vcan0"), Some(json.into()));
    assert_eq!(verdict(&r, "can.interface"), Verdict::Pass);
    assert!(r.get("can.bitrate").is_none());
    assert_eq!(verdict(&r, "can.irq_thread"), Verdict::Pass);
    assert_eq!(verdict(&r, "can.txqueuelen"), Verdict::Pass);
}

#[test]
fn a_short_tx_queue_warns() {
    let t = fit_machine();
    t.put("/sys/class/net/can0/tx_queue_len", "3\n");
    // 8 axes: SYNC + 8 RPDOs + a heartbeat = 10 per period; two periods' worth is 20.
    let many = Needs {
        axes: 8,
        ..needs("can0")
    };
    let r = run(
        t.root(),
        &many,
        Some(can_json(1_000_000, 100, "ERROR-ACTIVE")),
    );
    assert_eq!(verdict(&r, "can.txqueuelen"), Verdict::Warn);
    assert!(r
        .get("can.txqueuelen")
        .unwrap()
        .advice
        .contains("txqueuelen 20"));
}

#[test]
fn an_empty_tree_warns_that_it_cannot_read_rather_than_guessing() {
    let t = Tree::new();
    let r = run(t.root(), &needs("can0"), None);
    for check in [
        "kernel.preempt_rt",
        "kernel.clocksource",
        "privileges.rtprio",
        "cpu.isolation",
    ] {
        assert_eq!(verdict(&r, check), Verdict::Warn, "{check}");
        assert!(seen(&r, check).contains("cannot be read"), "{check}");
    }
}

#[test]
fn the_json_has_the_documented_shape() {
    let t = fit_machine();
    let r = run(
        t.root(),
        &needs("can0"),
        Some(can_json(1_000_000, 0, "BUS-OFF")),
    );
    let v: serde_json::Value = serde_json::to_value(&r).unwrap();
    let findings = v["findings"].as_array().unwrap();
    assert_eq!(findings.len(), r.findings.len());
    let state = findings.iter().find(|f| f["check"] == "can.state").unwrap();
    assert_eq!(state["verdict"], "fail");
    assert!(state["seen"].as_str().unwrap().contains("BUS-OFF"));
    assert!(!state["advice"].as_str().unwrap().is_empty());
    assert!(v["measurement"].is_null());
}
