//! A flown path as CSV, for drawing it over a mission (`mission show --track`).
//!
//! The header names the columns `t_s,x_m,y_m,z_m` (time in seconds, local NED position in
//! metres around the plan's home; what `examples/fly_mission.py --track` writes from
//! `LOCAL_POSITION_NED`). Other columns may come too, in any order; they are ignored.
//! Empty lines are skipped. Errors name the file, the line and the column.

use nalgebra::Vector3;
use std::path::Path;

/// The columns a track must have.
pub const COLUMNS: [&str; 4] = ["t_s", "x_m", "y_m", "z_m"];

/// One sample of a flown path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackPoint {
    pub t_s: f64,
    pub ned_m: Vector3<f64>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackError {
    #[error("{file}: {problem}")]
    File { file: String, problem: String },
    #[error("{file}: line {line}: {problem}")]
    Line {
        file: String,
        line: usize,
        problem: String,
    },
}

/// Read the track CSV at `path`.
pub fn read_track(path: &Path) -> Result<Vec<TrackPoint>, TrackError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| TrackError::File {
        file: file.clone(),
        problem: format!("cannot read the track: {e}"),
    })?;
    let text = String::from_utf8(bytes).map_err(|e| TrackError::File {
        file: file.clone(),
        problem: format!("not UTF-8 text ({e})"),
    })?;
    parse_track(&text, &file)
}

/// Parse a track; `file` names it in errors.
pub fn parse_track(text: &str, file: &str) -> Result<Vec<TrackPoint>, TrackError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    let Some((hline, header)) = lines.next() else {
        return Err(TrackError::File {
            file: file.to_string(),
            problem: format!("empty (expected a header line {})", COLUMNS.join(",")),
        });
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut col = [0usize; 4];
    for (k, want) in COLUMNS.iter().enumerate() {
        col[k] = names
            .iter()
            .position(|n| n == want)
            .ok_or_else(|| TrackError::Line {
                file: file.to_string(),
                line: hline,
                problem: format!(
                    "header has no column {want} (expected {}, found {header:?})",
                    COLUMNS.join(",")
                ),
            })?;
    }
    let mut out = Vec::new();
    for (line, l) in lines {
        let cells: Vec<&str> = l.split(',').map(str::trim).collect();
        let mut v = [0.0f64; 4];
        for k in 0..4 {
            let cell = cells.get(col[k]).ok_or_else(|| TrackError::Line {
                file: file.to_string(),
                line,
                problem: format!(
                    "column {}: missing ({} cells, expected {})",
                    COLUMNS[k],
                    cells.len(),
                    names.len()
                ),
            })?;
            v[k] = cell
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| TrackError::Line {
                    file: file.to_string(),
                    line,
                    problem: format!("column {}: {cell:?} is not a finite number", COLUMNS[k]),
                })?;
        }
        out.push(TrackPoint {
            t_s: v[0],
            ned_m: Vector3::new(v[1], v[2], v[3]),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_columns_by_name() {
        let t = parse_track("t_s,x_m,y_m,z_m\n0,1,2,-3\n\n0.5, 1.5 ,2.5,-3.5\n", "t.csv").unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t[1].t_s, 0.5);
        assert_eq!(t[1].ned_m, Vector3::new(1.5, 2.5, -3.5));
        let t = parse_track("z_m,extra,y_m,x_m,t_s\n-1,a,2,3,4\n", "t.csv").unwrap();
        assert_eq!(t[0].ned_m, Vector3::new(3.0, 2.0, -1.0));
        assert_eq!(t[0].t_s, 4.0);
        assert!(
            parse_track("t_s,x_m,y_m,z_m\n", "t.csv")
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let e = parse_track("t_s,x_m,y_m,z_m\n0,1,2,3\n1,1,abc,3\n", "t.csv").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.csv: line 3: column y_m: \"abc\" is not a finite number"
        );
        let e = parse_track("t,x,y,z\n", "t.csv").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("t.csv: line 1: header has no column t_s"),
            "{e}"
        );
        let e = parse_track("t_s,x_m,y_m,z_m\n0,1\n", "t.csv").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("t.csv: line 2: column y_m: missing"),
            "{e}"
        );
        let e = parse_track("t_s,x_m,y_m,z_m\n0,1,2,NaN\n", "t.csv").unwrap_err();
        assert!(e.to_string().contains("z_m"), "{e}");
        assert!(parse_track("", "t.csv").is_err());
    }
}
