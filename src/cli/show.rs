//! What the verbs print: progress bars, the success table, a run's summary, the report's location.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use gas_etl::{pipeline, report};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::Value;

fn styled(len: u64, template: &str) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    pb.set_style(
        ProgressStyle::with_template(template)
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb
}

/// A progress bar over table rows.
pub fn rows_bar(what: &str) -> ProgressBar {
    let pb = styled(
        0,
        "{msg} [{bar:30}] {pos}/{len} rows ({per_sec}, eta {eta})",
    );
    pb.set_message(what.to_string());
    pb
}

/// A progress bar over training steps, showing the loss message.
pub fn steps_bar(steps: u64, what: &str) -> ProgressBar {
    styled(
        steps,
        &format!("{what} [{{bar:30}}] {{pos}}/{{len}} steps, {{msg}} (eta {{eta}})"),
    )
}

/// A progress bar over evaluation episodes.
pub fn episodes_bar() -> ProgressBar {
    styled(0, "eval [{bar:30}] {pos}/{len} episodes (eta {eta})")
}

pub fn up_to_date(p: &Path) {
    println!("{} is up to date; use --force to rewrite it", p.display());
}

/// The success table: one line per task, then the mean over tasks.
pub fn success(env: &str, episodes: u64, tasks: &[(usize, f64)], mean: f64) {
    println!("{env}: success per task ({episodes} episodes each)");
    for (t, pct) in tasks {
        println!("  task {t}: {pct:6.1} %");
    }
    println!("  overall: {mean:6.1} %");
}

/// Which of the goal's objects the failed episodes' final states missed, per task.
pub fn missed(
    by_task: &std::collections::BTreeMap<usize, std::collections::BTreeMap<&str, usize>>,
) {
    if by_task.is_empty() {
        return;
    }
    println!("failed episodes, objects not matching the goal at the end:");
    for (t, m) in by_task {
        let parts: Vec<String> = m.iter().map(|(name, n)| format!("{name} {n}")).collect();
        let parts = if parts.is_empty() {
            "none".to_string()
        } else {
            parts.join(", ")
        };
        println!("  task {t}: {parts}");
    }
}

/// Build the report of a run directory and say where it is.
pub fn write_report(dir: &Path) -> Result<()> {
    let pb = rows_bar("report");
    let r = report::build(dir, &pb)?;
    pb.finish_and_clear();
    for n in &r.notes {
        eprintln!("report: left out {n}");
    }
    println!("wrote {} ({} figures)", r.index.display(), r.figures.len());
    Ok(())
}

/// Progress of `gas-etl run`: one bar per stage, in the style of the stage's own verb.
pub struct CliReporter;

impl pipeline::Reporter for CliReporter {
    fn bar(&self, stage: pipeline::Stage) -> ProgressBar {
        use pipeline::Stage::*;
        match stage {
            TrainTdr | TrainPolicy => steps_bar(0, stage.name()),
            Eval => episodes_bar(),
            _ => rows_bar(stage.name()),
        }
    }
    fn say(&self, msg: &str) {
        eprintln!("{msg}");
    }
    fn done(&self, r: &pipeline::StageReport) {
        let wall = if r.wall_s > 0.0 {
            format!("{:.1} s", r.wall_s)
        } else {
            String::new()
        };
        eprintln!(
            "{:<13} {:<11} {:>8}  {}",
            r.stage.name(),
            r.status.to_string(),
            wall,
            figures_line(&r.figures)
        );
    }
}

/// Key figures on one line, the per-task success left to the table.
fn figures_line(f: &BTreeMap<String, Value>) -> String {
    f.iter()
        .filter(|(k, _)| k.as_str() != "success_per_task")
        .map(|(k, v)| match v {
            Value::Number(n) if n.is_f64() => {
                let x = n.as_f64().unwrap_or(f64::NAN);
                if k == "success" {
                    format!("{k} {x:.1} %")
                } else if x.abs() < 1.0 {
                    format!("{k} {x:.4}")
                } else {
                    format!("{k} {x:.2}")
                }
            }
            Value::String(s) => format!("{k} {s}"),
            other => format!("{k} {other}"),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The stages table of a finished run, then its success table.
pub fn summary(s: &pipeline::Summary) {
    let profile = s
        .profile
        .as_deref()
        .map(|p| format!(", profile {p}"))
        .unwrap_or_default();
    println!(
        "\n{} ({}{profile}): {:.1} s",
        s.dataset,
        s.pipeline.display(),
        s.wall_s
    );
    println!(
        "{:<13} {:<11} {:>9} {:>9}  figures",
        "stage", "status", "this run", "built in"
    );
    for r in &s.stages {
        println!(
            "{:<13} {:<11} {:>9} {:>9}  {}",
            r.stage.name(),
            r.status.to_string(),
            format!("{:.1} s", r.wall_s),
            r.built_s.map(|b| format!("{b:.1} s")).unwrap_or_default(),
            figures_line(&r.figures)
        );
    }
    let Some(e) = &s.eval else { return };
    let mut tasks: Vec<(usize, f64)> = e
        .get("success_per_task")
        .and_then(|v| v.as_object())
        .into_iter()
        .flatten()
        .map(|(k, v)| (k.parse().unwrap_or(0), v.as_f64().unwrap_or(f64::NAN)))
        .collect();
    tasks.sort_by_key(|x| x.0);
    success(
        e.get("env").and_then(|v| v.as_str()).unwrap_or(""),
        e.get("episodes_per_task")
            .and_then(|v| v.as_u64())
            .unwrap_or(0),
        &tasks,
        e.get("success")
            .and_then(|v| v.as_f64())
            .unwrap_or(f64::NAN),
    );
}
