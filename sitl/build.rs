//! Records the git commit this `sitl` is built from, for AUTOPILOT_VERSION's
//! `flight_custom_version` (PX4 puts its build's git hash there, which QGroundControl shows).
//! Outside a git checkout (a source tarball) the hash is all zeros.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let hash = git(&["rev-parse", "HEAD"]).unwrap_or_default();
    let hex16: String = hash.chars().take(16).collect();
    let hex16 = if hex16.len() == 16 && hex16.chars().all(|c| c.is_ascii_hexdigit()) {
        hex16
    } else {
        "0".repeat(16)
    };
    println!("cargo:rustc-env=SITL_GIT_HASH16={hex16}");
    // Rebuild when the checked-out commit changes: HEAD itself (a branch switch), the branch's
    // ref (a commit) and the packed refs.
    for path in ["HEAD", "packed-refs"] {
        if let Some(p) = git(&["rev-parse", "--git-path", path]) {
            println!("cargo:rerun-if-changed={p}");
        }
    }
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"])
        && let Some(p) = git(&["rev-parse", "--git-path", &r])
    {
        println!("cargo:rerun-if-changed={p}");
    }
    println!("cargo:rerun-if-changed=build.rs");
}
