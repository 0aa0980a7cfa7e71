//! Runs `Law::step` N times for one law and memory, for instruction counting under
//! `valgrind --tool=callgrind` (a count that the machine's load does not change):
//!
//! ```sh
//! cargo build --release --example step_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null target/release/examples/step_instructions piidd 6 1000000
//! ```
//!
//! Run it twice with different N: the difference of the totals over the difference of N is the
//! instructions of one step, free of the set-up.
use std::hint::black_box;

use fracaxis::control::{Gains, Law, PidGains, PiiddGains};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: step_instructions pid|piidd MEMORY STEPS";
    let law = args.get(1).map(String::as_str).unwrap_or("piidd");
    let memory: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(6);
    let steps: u64 = args
        .get(3)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let gains = match law {
        "pid" => Gains::Pid(PidGains {
            kp: 0.25,
            ki: 0.005,
            kd: 0.035,
        }),
        "piidd" => Gains::Piidd(PiiddGains {
            kp: 0.33,
            ki: 0.005,
            khi: 0.093,
            kd: 0.035,
            khd: 0.25,
        }),
        _ => {
            eprintln!("{usage}");
            std::process::exit(2);
        }
    };
    let mut l = match Law::new(gains, 0.006, memory, Some(3.4)) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    let mut sum = 0.0;
    for k in 0..steps {
        let e = ((k & 1023) as f64) * 1e-3 - 0.5;
        sum += l.step(black_box(e));
    }
    println!("{law} {memory} taps, {steps} steps, checksum {sum:.6e}");
}
