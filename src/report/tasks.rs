//! The report's task section: each task's episodes, planned subgoals and executed paths.

use super::*;

/// One task's rows of trajectories.parquet, grouped by episode in order.
pub(super) struct TaskRuns {
    episodes: Vec<Vec<(f64, f64)>>,
    planned: Vec<(f64, f64)>,
    goal: (f64, f64),
}

pub(super) fn read_trajectories(path: &Path) -> Result<BTreeMap<u32, TaskRuns>, ReportError> {
    let c = numbers(
        path,
        &[
            "task",
            "episode",
            "x",
            "y",
            "subgoal_x",
            "subgoal_y",
            "goal_x",
            "goal_y",
        ],
    )?;
    let mut aim = Vec::new();
    for b in artifact::read_batches_parallel(path, 1 << 16)? {
        table::extend_string(&b, "aim", &mut aim).map_err(column_err(path))?;
    }
    let mut out: BTreeMap<u32, TaskRuns> = BTreeMap::new();
    let mut first_episode: BTreeMap<u32, f64> = BTreeMap::new();
    for i in 0..aim.len() {
        let task = c[0][i] as u32;
        let t = out.entry(task).or_insert_with(|| TaskRuns {
            episodes: Vec::new(),
            planned: Vec::new(),
            goal: (c[6][i], c[7][i]),
        });
        let first = *first_episode.entry(task).or_insert(c[1][i]);
        if i == 0 || c[1][i] != c[1][i - 1] || c[0][i] != c[0][i - 1] {
            t.episodes.push(Vec::new());
        }
        t.episodes
            .last_mut()
            .expect("pushed")
            .push((c[2][i], c[3][i]));
        if c[1][i] == first {
            let p = match aim[i].as_str() {
                "node" if c[4][i].is_finite() => Some((c[4][i], c[5][i])),
                "goal" => Some((c[6][i], c[7][i])),
                _ => None,
            };
            if let Some(p) = p
                && t.planned.last() != Some(&p)
            {
                t.planned.push(p);
            }
        }
    }
    Ok(out)
}

pub(super) fn eval_section(
    page: &mut Page,
    summary: &Summary,
    maze: Option<&[Rect]>,
    nodes: Option<&[(f64, f64)]>,
) -> Result<(), ReportError> {
    let (id, title) = ("eval", "Evaluation");
    let Some(dir) = summary.stage_dir(Stage::Eval) else {
        page.note(
            id,
            title,
            "No evaluation yet: the eval stage has not run (it needs the policy and the environment bridge)."
                .into(),
        );
        return Ok(());
    };
    let eval_path = dir.join(crate::eval::EVAL);
    let (c, mut flags) = read_columns(&eval_path, &["task", "steps"], &["success"])?;
    let success = flags.remove(0);
    let mut by: BTreeMap<u32, (usize, usize, f64)> = BTreeMap::new();
    for ((task, steps), ok) in c[0].iter().zip(&c[1]).zip(&success) {
        let e = by.entry(*task as u32).or_default();
        e.0 += *ok as usize;
        e.1 += 1;
        e.2 += steps;
    }
    let mut html = String::from(
        "<table class=\"grid\">\n<tr><th>task</th><th>episodes</th><th>successes</th><th>success %</th><th>mean steps</th></tr>\n",
    );
    let mut sum = 0.0;
    for (task, (s, n, steps)) in &by {
        let pct = 100.0 * *s as f64 / *n as f64;
        sum += pct;
        let _ = writeln!(
            html,
            "<tr><td>{task}</td><td>{n}</td><td>{s}</td><td>{pct:.1}</td><td>{:.0}</td></tr>",
            steps / *n as f64
        );
    }
    let _ = writeln!(
        html,
        "<tr class=\"total\"><td>mean</td><td></td><td></td><td>{:.1}</td><td></td></tr>\n</table>",
        sum / by.len().max(1) as f64
    );
    let traj = dir.join(crate::eval::TRAJECTORIES);
    match (traj.is_file(), maze) {
        (false, _) => {
            html += "<p class=\"note\">No trajectories were saved (set save_trajectories = true in [eval] \
                     to see each task's path).</p>\n";
        }
        (true, None) => {
            html += "<p class=\"note\">Trajectory plots need xy positions, which only maze datasets have; \
                     the trajectories table is there for queries.</p>\n";
        }
        (true, Some(walls)) => {
            html += "<p>Each task: every episode's executed path (faint), episode 0's path (green) and the \
                     subgoals the planner gave it (orange), from its start (green dot) to the goal (red).</p>\n";
            let runs = read_trajectories(&traj)?;
            let no_nodes: Vec<(f64, f64)> = Vec::new();
            for (task, r) in &runs {
                let (s, n, _) = by.get(task).copied().unwrap_or_default();
                let cap = format!("task {task}: {s} of {n} episodes reached the goal");
                let file = format!("task-{task}.png");
                html += &format!("<h3>Task {task}</h3>\n");
                html += &page.figure(&file, &cap, |p| {
                    plot::task(
                        p,
                        MAP_WIDTH,
                        &plot::TaskFigure {
                            caption: &cap,
                            walls,
                            nodes: nodes.unwrap_or(&no_nodes),
                            episodes: &r.episodes,
                            planned: &r.planned,
                            goal: r.goal,
                        },
                    )
                })?;
            }
        }
    }
    page.section(id, title, html);
    Ok(())
}
