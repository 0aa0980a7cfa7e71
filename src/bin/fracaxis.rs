//! The `fracaxis` command line.
fn main() {
    eprintln!("fracaxis: commands come next");
    std::process::exit(2);
}
