fn main() {
    eprintln!("autopilot: not built yet");
    std::process::exit(2);
}
