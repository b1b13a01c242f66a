//! Harness for the workspace integration tests.
//!
//! Owns: finding the project's built binaries and its Python virtual environment, picking free
//! loopback ports, and starting processes that are killed when the test ends. The tests
//! themselves (`tests/tests/*.rs`) start the real `sitl`, `autopilot`, `mission` and `train`
//! binaries and talk to them with real clients (pymavlink, MAVProxy) over loopback only.

pub mod fuzz;

use anyhow::{Context, Result, bail};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The repository root (the folder holding the workspace `Cargo.toml`).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// The folder the test executable was built into (`target/<profile>`), where cargo also puts
/// the workspace binaries.
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/<test>-<hash>
    exe.parent()
        .and_then(Path::parent)
        .expect("test binary lives in target/<profile>/deps")
        .to_path_buf()
}

/// Path of a workspace binary (`sitl`, `autopilot`, `mission`, `train`) of the same profile as
/// the running test. `make test` builds them before it runs the tests.
pub fn bin(name: &str) -> PathBuf {
    let p = profile_dir().join(name);
    assert!(
        p.exists(),
        "{} is not built; run `make test` (it builds the binaries first)",
        p.display()
    );
    p
}

/// The project's virtual environment's Python (`.venv/bin/python`), made by `make venv`.
pub fn python() -> PathBuf {
    let p = repo_root().join(".venv/bin/python");
    assert!(p.exists(), "{} is missing; run `make venv`", p.display());
    p
}

/// A Python test client under `tests/py/`.
pub fn py_script(name: &str) -> PathBuf {
    repo_root().join("tests/py").join(name)
}

/// A UDP port on 127.0.0.1 that was free a moment ago.
pub fn free_udp_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind an ephemeral port");
    s.local_addr().expect("local_addr").port()
}

/// `n` consecutive free UDP ports (for `--autopilot-port` bases with several vehicles).
pub fn free_udp_port_block(n: u16) -> u16 {
    for _ in 0..200 {
        let base = free_udp_port();
        if base.checked_add(n).is_none() {
            continue;
        }
        let ok = (0..n).all(|i| UdpSocket::bind(("127.0.0.1", base + i)).is_ok());
        if ok {
            return base;
        }
    }
    panic!("no block of {n} free UDP ports");
}

/// `n` consecutive free UDP ports below the kernel's ephemeral range
/// (`/proc/sys/net/ipv4/ip_local_port_range`, 32768 by default), for blocks too long for
/// [`free_udp_port_block`]: an ephemeral block of 256 ports is soon hit by another test's
/// `bind(0)` between the check and the bind (issue 19, `sitl --vehicles 255`). The block keeps
/// clear of PX4's SITL ports (14540-14800, 18570-18830) and starts at a base drawn from the
/// process id and the clock, so that tests running at once pick different ones.
pub fn free_udp_port_block_below_ephemeral(n: u16) -> u16 {
    let low: u32 = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(32768);
    let (first, last) = (20_000u32, low.saturating_sub(u32::from(n) + 1));
    assert!(last > first, "no room for {n} ports below {low}");
    let mut x = u64::from(std::process::id())
        ^ std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
    for _ in 0..200 {
        // SplitMix64's step: a fresh base each try.
        x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let base = first + (z % u64::from(last - first)) as u32;
        let Ok(base) = u16::try_from(base) else {
            continue;
        };
        let ok = (0..n).all(|i| UdpSocket::bind(("127.0.0.1", base + i)).is_ok());
        if ok {
            return base;
        }
    }
    panic!("no block of {n} free UDP ports below {low}");
}

/// A scratch folder for one test, under `target/` (removed and made anew).
pub fn scratch_dir(test: &str) -> PathBuf {
    let d = profile_dir().join("it-scratch").join(test);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create scratch dir");
    d
}

/// A child process killed (and reaped) when dropped, so that a failing test leaves nothing behind.
pub struct Proc {
    child: Option<Child>,
    name: String,
}

impl Proc {
    /// Starts `cmd` with stdout and stderr piped to files in `log_dir`.
    pub fn spawn(name: &str, mut cmd: Command, log_dir: &Path) -> Result<Proc> {
        let out = std::fs::File::create(log_dir.join(format!("{name}.stdout")))?;
        let err = std::fs::File::create(log_dir.join(format!("{name}.stderr")))?;
        cmd.stdin(Stdio::null()).stdout(out).stderr(err);
        let child = cmd.spawn().with_context(|| format!("starting {name}"))?;
        Ok(Proc {
            child: Some(child),
            name: name.to_string(),
        })
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.child.as_ref().map(|c| c.id()).unwrap_or(0)
    }

    /// Asks the process to stop as Ctrl-C would (SIGINT), and waits up to `timeout` for it.
    /// Returns its exit status, or an error if it had to be killed.
    pub fn interrupt(&mut self, timeout: Duration) -> Result<std::process::ExitStatus> {
        self.signal("INT", timeout)
    }

    /// Sends signal `sig` ("INT", "TERM") through kill(1) and waits up to `timeout` for the
    /// process to end; returns its exit status, or an error if it had to be killed.
    pub fn signal(&mut self, sig: &str, timeout: Duration) -> Result<std::process::ExitStatus> {
        let child = self.child.as_mut().context("already stopped")?;
        let _ = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(child.id().to_string())
            .status();
        let t0 = Instant::now();
        loop {
            if let Some(st) = child.try_wait()? {
                self.child = None;
                return Ok(st);
            }
            if t0.elapsed() > timeout {
                let _ = child.kill();
                let _ = child.wait();
                self.child = None;
                bail!(
                    "{} did not stop within {:?} of SIG{sig}",
                    self.name,
                    timeout
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits up to `timeout` for the process to end by itself; returns its exit status, or an
    /// error naming `what` was awaited if it is still running then (it is left running: the
    /// drop kills it).
    pub fn wait(&mut self, what: &str, timeout: Duration) -> Result<std::process::ExitStatus> {
        let child = self.child.as_mut().context("already stopped")?;
        let mut status = None;
        wait_for(&format!("{} to end ({what})", self.name), timeout, || {
            status = child.try_wait().ok().flatten();
            status.is_some()
        })?;
        self.child = None;
        status.context("exit status")
    }

    /// Whether the process is still running.
    pub fn is_running(&mut self) -> bool {
        match self.child.as_mut() {
            Some(c) => matches!(c.try_wait(), Ok(None)),
            None => false,
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Waits until `cond` holds, checking it often (every millisecond at first, then less often,
/// up to every 50 ms), for at most `timeout`; fails naming `what` was awaited if it does not
/// hold by then. Tests wait for what they need this way, never for a fixed time: a slow
/// machine only makes the wait longer.
pub fn wait_for(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) -> Result<()> {
    let t0 = Instant::now();
    let mut pause = Duration::from_millis(1);
    loop {
        if cond() {
            return Ok(());
        }
        if t0.elapsed() > timeout {
            bail!("waited {timeout:?} for {what}");
        }
        std::thread::sleep(pause);
        pause = (pause * 2).min(Duration::from_millis(50));
    }
}

/// Whether the file at `path` exists and contains `needle` (a log a process is writing).
pub fn file_contains(path: &Path, needle: &str) -> bool {
    std::fs::read_to_string(path).is_ok_and(|t| t.contains(needle))
}

/// Runs a command to completion with a time limit; returns its output (killed on timeout).
pub fn run_with_timeout(mut cmd: Command, timeout: Duration) -> Result<Output> {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().context("spawning command")?;
    let t0 = Instant::now();
    loop {
        if child.try_wait()?.is_some() {
            return Ok(child.wait_with_output()?);
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output()?;
            bail!(
                "command timed out after {:?}\nstdout:\n{}\nstderr:\n{}",
                timeout,
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs a Python client from `tests/py/` with the project's venv; fails the test with the
/// script's output when it exits non-zero. Returns its stdout.
pub fn run_py(script: &str, args: &[&str], timeout: Duration) -> Result<String> {
    let mut cmd = Command::new(python());
    cmd.arg(py_script(script)).args(args);
    let out = run_with_timeout(cmd, timeout)?;
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    if !out.status.success() {
        bail!(
            "{script} failed ({})\nstdout:\n{}\nstderr:\n{}",
            out.status,
            stdout,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(stdout)
}

/// Parses `name: value` lines (the bench and summary format) into pairs.
pub fn parse_figures(text: &str) -> Vec<(String, String)> {
    text.lines()
        .filter_map(|l| {
            let (k, v) = l.split_once(':')?;
            let k = k.trim();
            if k.is_empty() || k.contains(' ') {
                return None;
            }
            Some((k.to_string(), v.trim().to_string()))
        })
        .collect()
}

/// The value of figure `name` as a number.
pub fn figure(text: &str, name: &str) -> Option<f64> {
    parse_figures(text)
        .into_iter()
        .find(|(k, _)| k == name)
        .and_then(|(_, v)| v.split_whitespace().next()?.parse().ok())
}

/// Waits until the file at `path` exists and contains `needle`.
pub fn wait_for_text(path: &Path, needle: &str, timeout: Duration) -> Result<()> {
    wait_for(
        &format!("{:?} in {}", needle, path.display()),
        timeout,
        || file_contains(path, needle),
    )
}

/// Binds 127.0.0.1:`port` and waits for the first datagram there (a process that sends to
/// it is up and running).
pub fn wait_for_datagram(port: u16, timeout: Duration) -> Result<()> {
    let sock = UdpSocket::bind(("127.0.0.1", port)).with_context(|| format!("binding {port}"))?;
    sock.set_read_timeout(Some(timeout))?;
    let mut buf = [0u8; 512];
    sock.recv(&mut buf)
        .with_context(|| format!("no datagram on port {port} within {timeout:?}"))?;
    Ok(())
}

/// Starts the `sitl` binary for test `test` on two free loopback ports (the GCS link's and the
/// policy link's) with `extra` flags; returns the process, the GCS port, the policy port and
/// the test's scratch directory (where the process's output is).
pub fn spawn_sitl(test: &str, extra: &[&str]) -> Result<(Proc, u16, u16, PathBuf)> {
    let dir = scratch_dir(test);
    let port = free_udp_port();
    let ap = free_udp_port();
    let mut c = Command::new(bin("sitl"));
    c.args([
        "--udp",
        &port.to_string(),
        "--autopilot-port",
        &ap.to_string(),
    ]);
    c.args(extra);
    let p = Proc::spawn("sitl", c, &dir)?;
    Ok((p, port, ap, dir))
}

/// Runs the named checks of the pymavlink script `script` (`SCRIPT PORT CHECK...`, each
/// printing `check NAME: ok`) against a `sitl` started with `extra`; fails naming the first
/// check that did not pass, or if sitl did not exit cleanly. Returns the script's output.
pub fn sitl_checks(script: &str, test: &str, names: &[&str], extra: &[&str]) -> Result<String> {
    let (mut p, port, _, _) = spawn_sitl(test, extra)?;
    let port_s = port.to_string();
    let mut args = vec![port_s.as_str()];
    args.extend_from_slice(names);
    let out = run_py(script, &args, Duration::from_secs(240));
    let status = p.interrupt(Duration::from_secs(5))?;
    let out = out?;
    for n in names {
        anyhow::ensure!(
            out.contains(&format!("check {n}: ok")),
            "{n} did not pass:\n{out}"
        );
    }
    anyhow::ensure!(status.success(), "sitl exited with {status}");
    Ok(out)
}

/// What [`lockstep_flight`] left: sitl's and the autopilot's stdout, the autopilot's stderr and
/// exit code.
pub struct Flight {
    pub sitl: String,
    pub ap_out: String,
    pub ap_err: String,
    pub ap_code: Option<i32>,
}

/// Flies `sitl` (lockstep, waiting for the policy, the default mission started at once,
/// exiting when done or after `duration_s` of simulation) with `sitl_args` against one
/// `autopilot --policy POLICY --lockstep` (`policy`: a path in the repository) with
/// `ap_args`; the caller gives the ports (`--autopilot-port` to sitl, `--connect` to the
/// autopilot). Once sitl has ended the autopilot is interrupted (one that already ended, e.g.
/// after refusing the vehicle, keeps its own exit code).
pub fn lockstep_flight(
    test: &str,
    policy: &str,
    sitl_args: &[&str],
    ap_args: &[&str],
    duration_s: u32,
) -> Result<Flight> {
    let dir = scratch_dir(test);
    let mut s = Command::new(bin("sitl"));
    s.args(["--udp", &free_udp_port().to_string()])
        .args(sitl_args)
        .args([
            "--default-mission",
            "--lockstep",
            "--wait-for-policy",
            "--auto-start",
            "--exit-when-done",
        ])
        .args(["--duration-s", &duration_s.to_string()]);
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let mut a = Command::new(bin("autopilot"));
    a.arg("--policy")
        .arg(repo_root().join(policy))
        .args(["--lockstep", "--quiet"])
        .args(ap_args);
    let mut ap = Proc::spawn("autopilot", a, &dir)?;
    // A deadline for a hung flight, not a speed goal: lockstep flights take as many steps on
    // any machine, only their wall time grows with the load.
    sitl.wait(
        &format!("{test}: the end of the flight"),
        Duration::from_secs(600),
    )?;
    let ap_code = ap.interrupt(Duration::from_secs(10))?.code();
    let read = |name: &str| {
        std::fs::read_to_string(dir.join(name)).with_context(|| format!("{test}: {name}"))
    };
    Ok(Flight {
        sitl: read("sitl.stdout")?,
        ap_out: read("autopilot.stdout")?,
        ap_err: read("autopilot.stderr")?,
        ap_code,
    })
}
