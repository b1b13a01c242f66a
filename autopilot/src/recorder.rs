//! `--record FILE.csv`: the observation and action of every tick, to compare what the policy
//! sees in flight with what it saw in training.

use std::fmt::Write as _;
use std::io::Write;

/// `--record`: one CSV row per tick, `time_usec` of the answered state, the observation
/// (contract slot names as the header) and the checked action. Buffered; a write error stops
/// the recording and is reported once at the end, it never stops the control loop.
///
/// Numbers are written with Rust's `Display` (the shortest text that reads back as the same
/// `f32`, never an exponent), not with the csv crate's own float formatting (`ryu`, which
/// writes `1e-7`), so that files stay byte-identical to those of earlier versions.
pub struct Recorder<W: Write = std::fs::File> {
    out: csv::Writer<W>,
    /// One field's text, reused.
    field: String,
    path: std::path::PathBuf,
    error: Option<csv::Error>,
}

impl Recorder {
    /// Creates `path` and writes the header.
    pub fn create(path: &std::path::Path) -> std::io::Result<Self> {
        let f = std::fs::File::create(path)?;
        Recorder::new(f, path).map_err(std::io::Error::other)
    }
}

impl<W: Write> Recorder<W> {
    /// A recorder writing to `out` (`path` names it in the warning of a write error); writes
    /// the header.
    pub fn new(out: W, path: &std::path::Path) -> Result<Self, csv::Error> {
        let mut out = csv::WriterBuilder::new()
            .terminator(csv::Terminator::Any(b'\n'))
            .from_writer(out);
        out.write_field("time_usec")?;
        for n in crate::contract::OBS_SLOTS {
            out.write_field(n)?;
        }
        for i in 0..crate::contract::ACT_DIM {
            out.write_field(format!("action_{i}"))?;
        }
        out.write_record(None::<&[u8]>)?;
        Ok(Recorder {
            out,
            field: String::with_capacity(32),
            path: path.to_path_buf(),
            error: None,
        })
    }

    /// Appends one tick's row.
    pub fn row(&mut self, time_usec: u64, obs: &[f32], act: &[f32]) {
        if self.error.is_some() {
            return;
        }
        if let Err(e) = self.write_row(time_usec, obs, act) {
            self.error = Some(e);
        }
    }

    fn write_row(&mut self, time_usec: u64, obs: &[f32], act: &[f32]) -> Result<(), csv::Error> {
        self.field.clear();
        let _ = write!(self.field, "{time_usec}");
        self.out.write_field(&self.field)?;
        for v in obs.iter().chain(act) {
            self.field.clear();
            let _ = write!(self.field, "{v}");
            self.out.write_field(&self.field)?;
        }
        self.out.write_record(None::<&[u8]>)
    }
}

impl<W: Write> Drop for Recorder<W> {
    fn drop(&mut self) {
        if let Err(e) = self.out.flush() {
            self.error.get_or_insert(e.into());
        }
        if let Some(e) = &self.error {
            eprintln!("autopilot: warning: --record {}: {e}", self.path.display());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::{ACT_DIM, OBS_DIM, OBS_SLOTS};

    fn record(rows: &[(u64, [f32; OBS_DIM], [f32; ACT_DIM])]) -> String {
        let mut buf = Vec::new();
        {
            let mut r = Recorder::new(&mut buf, std::path::Path::new("test.csv")).unwrap();
            for (t, o, a) in rows {
                r.row(*t, o, a);
            }
        }
        String::from_utf8(buf).unwrap()
    }

    #[test]
    fn header_names_the_contract_slots_and_the_actions() {
        let text = record(&[]);
        let expected = format!(
            "time_usec,{},action_0,action_1,action_2,action_3\n",
            OBS_SLOTS.join(",")
        );
        assert_eq!(ACT_DIM, 4);
        assert_eq!(text, expected);
    }

    #[test]
    fn a_row_is_written_as_the_hand_written_csv_was() {
        // The values of the hand-written recorder's format, `{}` of each f32: no exponent, the
        // shortest text that reads back, `-0` kept, NaN and inf by name.
        let mut obs = [0.0f32; OBS_DIM];
        obs[..8].copy_from_slice(&[
            0.1,
            -0.0,
            1e-7,
            3.0,
            -123.456,
            f32::NAN,
            f32::INFINITY,
            1.0e20,
        ]);
        let act = [0.5, -1.0, 0.25, 1.0];
        let text = record(&[(1_234_567, obs, act)]);
        let row = text.lines().nth(1).unwrap();
        let mut expected =
            String::from("1234567,0.1,-0,0.0000001,3,-123.456,NaN,inf,100000000000000000000");
        for _ in 8..OBS_DIM {
            expected.push_str(",0");
        }
        expected.push_str(",0.5,-1,0.25,1");
        assert_eq!(row, expected);
        assert!(text.ends_with("0.25,1\n"));
    }

    #[test]
    fn a_row_matches_the_old_formatting_on_many_values() {
        // The old recorder: `{time_usec}` then `,{v}` per value, then a newline.
        let mut rows = Vec::new();
        let mut old = String::new();
        let mut x = 0x2545_f491_u32;
        for k in 0..50u64 {
            let mut obs = [0.0f32; OBS_DIM];
            let mut act = [0.0f32; ACT_DIM];
            for v in obs.iter_mut().chain(act.iter_mut()) {
                // xorshift32 bit patterns: every kind of f32, subnormals and NaN included.
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                *v = f32::from_bits(x);
            }
            old.push_str(&k.to_string());
            for v in obs.iter().chain(&act) {
                old.push_str(&format!(",{v}"));
            }
            old.push('\n');
            rows.push((k, obs, act));
        }
        let text = record(&rows);
        let body = text.split_once('\n').unwrap().1;
        assert_eq!(body, old);
    }
}
