//! `--record FILE.csv`: the observation and action of every tick, to compare what the policy
//! sees in flight with what it saw in training.

/// `--record`: one CSV row per tick, `time_usec` of the answered state, the observation
/// (contract slot names as the header) and the checked action. Buffered; a write error stops
/// the recording and is reported once at the end, it never stops the control loop.
pub struct Recorder {
    out: std::io::BufWriter<std::fs::File>,
    line: String,
    path: std::path::PathBuf,
    error: Option<std::io::Error>,
}

impl Recorder {
    /// Creates `path` and writes the header.
    pub fn create(path: &std::path::Path) -> std::io::Result<Self> {
        use std::io::Write;
        let f = std::fs::File::create(path)?;
        let mut out = std::io::BufWriter::new(f);
        let mut head = String::from("time_usec");
        for n in crate::contract::OBS_SLOTS {
            head.push(',');
            head.push_str(n);
        }
        for i in 0..crate::contract::ACT_DIM {
            head.push_str(&format!(",action_{i}"));
        }
        writeln!(out, "{head}")?;
        Ok(Recorder {
            out,
            line: String::with_capacity(512),
            path: path.to_path_buf(),
            error: None,
        })
    }

    /// Appends one tick's row.
    pub fn row(&mut self, time_usec: u64, obs: &[f32], act: &[f32]) {
        use std::fmt::Write as _;
        use std::io::Write as _;
        if self.error.is_some() {
            return;
        }
        self.line.clear();
        let _ = write!(self.line, "{time_usec}");
        for v in obs.iter().chain(act) {
            let _ = write!(self.line, ",{v}");
        }
        self.line.push('\n');
        if let Err(e) = self.out.write_all(self.line.as_bytes()) {
            self.error = Some(e);
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        use std::io::Write as _;
        if let Err(e) = self.out.flush() {
            self.error.get_or_insert(e);
        }
        if let Some(e) = &self.error {
            eprintln!("autopilot: warning: --record {}: {e}", self.path.display());
        }
    }
}
