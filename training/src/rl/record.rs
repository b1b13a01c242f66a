//! The training record: one CSV row per PPO update, and PNG plots of the seed paper's
//! Figures 9 (cumulative reward per episode), 10 (loss) and 11 (episode length).

use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// One row of the record (one PPO update).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Row {
    /// Update index (1-based).
    pub update: u64,
    /// Environment steps so far (all agents).
    pub env_steps: u64,
    /// Wall-clock time so far, s.
    pub wall_s: f64,
    /// Episodes that ended during this update's rollout.
    pub episodes: u64,
    /// Their mean cumulative reward (Figure 9).
    pub mean_return: f64,
    /// Their mean length, steps (Figure 11).
    pub mean_length: f64,
    /// Fraction that succeeded.
    pub success_rate: f64,
    /// Fraction that crashed.
    pub crash_rate: f64,
    /// Mean checkpoints passed.
    pub gates_per_episode: f64,
    /// PPO's total loss (Figure 10).
    pub loss: f64,
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value loss.
    pub value_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Approximate KL.
    pub approx_kl: f64,
    /// Clip fraction.
    pub clip_fraction: f64,
    /// Explained variance of the value function.
    pub explained_variance: f64,
    /// Throughput over this update (rollout and update), env steps/s.
    pub steps_per_s: f64,
    /// Wall time of this iteration's rollout (environment and sampling), s.
    pub rollout_s: f64,
    /// Wall time of this iteration's PPO update, s.
    pub update_s: f64,
    /// Episodes of this rollout that ended by missing the gate (shaped `miss_radius_m`).
    pub miss_rate: f64,
}

/// CSV header, matching [`Row::csv`].
pub const HEADER: &str = "update,env_steps,wall_s,episodes,mean_return,mean_length,success_rate,crash_rate,gates_per_episode,loss,policy_loss,value_loss,entropy,approx_kl,clip_fraction,explained_variance,steps_per_s,rollout_s,update_s,miss_rate";

impl Row {
    /// The row's fields, in [`HEADER`]'s order, as the record writes them.
    pub fn fields(&self) -> [String; 20] {
        [
            self.update.to_string(),
            self.env_steps.to_string(),
            format!("{:.3}", self.wall_s),
            self.episodes.to_string(),
            format!("{:.6}", self.mean_return),
            format!("{:.3}", self.mean_length),
            format!("{:.4}", self.success_rate),
            format!("{:.4}", self.crash_rate),
            format!("{:.4}", self.gates_per_episode),
            format!("{:.6}", self.loss),
            format!("{:.6}", self.policy_loss),
            format!("{:.6}", self.value_loss),
            format!("{:.5}", self.entropy),
            format!("{:.6}", self.approx_kl),
            format!("{:.4}", self.clip_fraction),
            format!("{:.4}", self.explained_variance),
            format!("{:.0}", self.steps_per_s),
            format!("{:.4}", self.rollout_s),
            format!("{:.4}", self.update_s),
            format!("{:.4}", self.miss_rate),
        ]
    }
}

/// Paths of the record files beside an output model `out` (`uav.onnx` -> `uav.csv`,
/// `uav_fig9_reward.png`, `uav_fig10_loss.png`, `uav_fig11_episode_length.png`).
pub fn paths(out: &Path) -> (PathBuf, [PathBuf; 3]) {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "policy".into());
    let dir = out.parent().unwrap_or(Path::new("."));
    (
        dir.join(format!("{stem}.csv")),
        [
            dir.join(format!("{stem}_fig9_reward.png")),
            dir.join(format!("{stem}_fig10_loss.png")),
            dir.join(format!("{stem}_fig11_episode_length.png")),
        ],
    )
}

/// Writes the CSV.
pub fn write_csv(path: &Path, rows: &[Row]) -> csv::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(HEADER.split(','))?;
    for r in rows {
        w.write_record(r.fields())?;
    }
    w.flush()?;
    Ok(())
}

fn plot(
    path: &Path,
    title: &str,
    y_label: &str,
    pts: &[(f64, f64)],
) -> Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let pts: Vec<(f64, f64)> = pts
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    let (x0, x1) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.0), b.max(p.0))
        });
    let (y0, y1) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    let (x0, x1) = if x0 < x1 { (x0, x1) } else { (0.0, 1.0) };
    let (y0, y1) = if y0 < y1 {
        let m = 0.05 * (y1 - y0);
        (y0 - m, y1 + m)
    } else if y0.is_finite() {
        (y0 - 1.0, y0 + 1.0)
    } else {
        (0.0, 1.0)
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("environment steps (millions)")
        .y_desc(y_label)
        .draw()?;
    chart.draw_series(LineSeries::new(pts, &BLUE))?;
    root.present()?;
    Ok(())
}

/// Draws Figures 9-11 from the record. Errors are returned as text (a missing font must not
/// lose a finished training run: the caller reports it and keeps the model and CSV).
pub fn write_plots(paths: &[PathBuf; 3], rows: &[Row], name: &str) -> Result<(), String> {
    let m = |r: &Row| r.env_steps as f64 / 1e6;
    let with_eps: Vec<&Row> = rows.iter().filter(|r| r.episodes > 0).collect();
    let fig9: Vec<(f64, f64)> = with_eps.iter().map(|r| (m(r), r.mean_return)).collect();
    let fig10: Vec<(f64, f64)> = rows.iter().map(|r| (m(r), r.loss)).collect();
    let fig11: Vec<(f64, f64)> = with_eps.iter().map(|r| (m(r), r.mean_length)).collect();
    plot(
        &paths[0],
        &format!("{name}: cumulative reward per episode (cf. paper Fig. 9)"),
        "mean episode reward",
        &fig9,
    )
    .map_err(|e| format!("{}: {e}", paths[0].display()))?;
    plot(
        &paths[1],
        &format!("{name}: PPO loss (cf. paper Fig. 10)"),
        "loss",
        &fig10,
    )
    .map_err(|e| format!("{}: {e}", paths[1].display()))?;
    plot(
        &paths[2],
        &format!("{name}: episode length (cf. paper Fig. 11)"),
        "mean episode length (steps)",
        &fig11,
    )
    .map_err(|e| format!("{}: {e}", paths[2].display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_csv_is_the_header_and_one_plain_line_per_row() {
        let r = Row {
            update: 3,
            env_steps: 2048,
            wall_s: 1.23456,
            episodes: 7,
            mean_return: -10.0664123,
            mean_length: 51.5,
            success_rate: 0.25,
            crash_rate: 0.5,
            gates_per_episode: 1.125,
            loss: 0.1234567,
            policy_loss: -0.01,
            value_loss: 2.5,
            entropy: 5.678901,
            approx_kl: 0.00125,
            clip_fraction: 0.1,
            explained_variance: -0.5,
            steps_per_s: 71458.4,
            rollout_s: 0.5,
            update_s: 0.25,
            miss_rate: f64::NAN,
        };
        assert_eq!(r.fields().len(), HEADER.split(',').count());
        let dir = std::env::temp_dir().join(format!("training-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("r.csv");
        write_csv(&path, &[r, Row::default()]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        // Unquoted, `\n`-terminated: the bytes the record has always had.
        let want = format!(
            "{HEADER}\n\
             3,2048,1.235,7,-10.066412,51.500,0.2500,0.5000,1.1250,0.123457,-0.010000,2.500000,\
             5.67890,0.001250,0.1000,-0.5000,71458,0.5000,0.2500,NaN\n\
             0,0,0.000,0,0.000000,0.000,0.0000,0.0000,0.0000,0.000000,0.000000,0.000000,\
             0.00000,0.000000,0.0000,0.0000,0,0.0000,0.0000,0.0000\n"
        );
        assert_eq!(text, want);
    }

    #[test]
    fn paths_sit_beside_the_model() {
        let (csv, figs) = paths(Path::new("/tmp/x/uav.onnx"));
        assert_eq!(csv, Path::new("/tmp/x/uav.csv"));
        assert_eq!(figs[1], Path::new("/tmp/x/uav_fig10_loss.png"));
    }
}
