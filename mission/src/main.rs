fn main() {
    eprintln!("mission: not built yet");
    std::process::exit(2);
}
