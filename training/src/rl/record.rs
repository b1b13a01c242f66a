//! The training record: one CSV row per PPO update, and PNG plots of the seed paper's
//! Figures 9 (cumulative reward per episode), 10 (loss) and 11 (episode length).

use plotters::prelude::*;
use std::io::Write;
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
    /// The row as CSV.
    pub fn csv(&self) -> String {
        format!(
            "{},{},{:.3},{},{:.6},{:.3},{:.4},{:.4},{:.4},{:.6},{:.6},{:.6},{:.5},{:.6},{:.4},{:.4},{:.0},{:.4},{:.4},{:.4}",
            self.update,
            self.env_steps,
            self.wall_s,
            self.episodes,
            self.mean_return,
            self.mean_length,
            self.success_rate,
            self.crash_rate,
            self.gates_per_episode,
            self.loss,
            self.policy_loss,
            self.value_loss,
            self.entropy,
            self.approx_kl,
            self.clip_fraction,
            self.explained_variance,
            self.steps_per_s,
            self.rollout_s,
            self.update_s,
            self.miss_rate
        )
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
pub fn write_csv(path: &Path, rows: &[Row]) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "{HEADER}")?;
    for r in rows {
        writeln!(f, "{}", r.csv())?;
    }
    f.flush()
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
    fn csv_has_as_many_fields_as_the_header() {
        let r = Row {
            update: 3,
            ..Default::default()
        };
        assert_eq!(r.csv().split(',').count(), HEADER.split(',').count());
    }

    #[test]
    fn paths_sit_beside_the_model() {
        let (csv, figs) = paths(Path::new("/tmp/x/uav.onnx"));
        assert_eq!(csv, Path::new("/tmp/x/uav.csv"));
        assert_eq!(figs[1], Path::new("/tmp/x/uav_fig10_loss.png"));
    }
}
