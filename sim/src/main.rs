//! `virtual-rotor`: not built yet (see the CANopen issue).
fn main() {
    eprintln!("virtual-rotor: not implemented yet");
    std::process::exit(2);
}
