//! `tampkit report EXP|RUN` and `tampkit compare A B`: the paper's tables from a sweep's
//! `eval` and `train` artifacts (`reports`), printed and written into the store.

use std::path::{Path, PathBuf};

use pipeline::registry;
use pipeline::store::{Artifact, Lookup, Store};
use reports::tables::Table;

use crate::cli_common::{ExpArgs, plan_of, sweep_points_of};

/// What a report is made of: the experiment (and its sweep's points) behind it.
struct Source {
    title: String,
    points: Vec<ExpArgs>,
}

/// An experiment file, or a run id (`latest`, a prefix, a sweep's `sweep-…` id): the
/// experiment and overrides it ran with, every point of its sweep.
fn source(store: &Store, what: &str) -> Result<Source, (String, u8)> {
    if Path::new(what).is_file() {
        let exp = ExpArgs {
            experiment: PathBuf::from(what),
            overrides: Vec::new(),
        };
        let points = sweep_points_of(&exp).map_err(|c| (String::new(), c))?;
        return Ok(Source {
            title: what.to_string(),
            points: points
                .into_iter()
                .map(|p| ExpArgs {
                    experiment: exp.experiment.clone(),
                    overrides: p,
                })
                .collect(),
        });
    }
    let all = registry::list(store);
    let swept: Vec<&registry::RunRecord> = all
        .iter()
        .filter(|r| r.sweep.as_ref().is_some_and(|s| s.id == what))
        .collect();
    let recs: Vec<registry::RunRecord> = if swept.is_empty() {
        let r = registry::find(store, what).map_err(|e| (e, 2))?;
        match &r.sweep {
            Some(s) => all
                .iter()
                .filter(|p| p.sweep.as_ref().is_some_and(|q| q.id == s.id))
                .cloned()
                .collect(),
            None => vec![r],
        }
    } else {
        swept.into_iter().cloned().collect()
    };
    let title = match recs.first().and_then(|r| r.sweep.as_ref()) {
        Some(s) => s.id.clone(),
        None => recs.first().map_or_else(String::new, |r| r.id.clone()),
    };
    Ok(Source {
        title,
        points: recs
            .into_iter()
            .map(|r| ExpArgs {
                experiment: r.experiment,
                overrides: r.overrides,
            })
            .collect(),
    })
}

/// The complete `eval` and `train` artifacts of every point (each once).
fn artifacts(store: &Store, src: &Source) -> Result<(Vec<Artifact>, Vec<Artifact>), (String, u8)> {
    let (mut evals, mut trains): (Vec<Artifact>, Vec<Artifact>) = (Vec::new(), Vec::new());
    for p in &src.points {
        let plan = plan_of(p).map_err(|c| (String::new(), c))?;
        for s in &plan.stages {
            let list = match s.name() {
                "eval" => &mut evals,
                "train" => &mut trains,
                _ => continue,
            };
            if list.iter().any(|a| a.manifest.key == s.key) {
                continue;
            }
            match store.lookup(s.name(), &s.key, s.stage.version()) {
                Lookup::Complete(a) => list.push(a),
                _ => {
                    return Err((
                        format!(
                            "stage `{}` (key {}) of point `{}` is not complete in the store; run the experiment first",
                            s.name(),
                            s.key,
                            p.overrides.join(", ")
                        ),
                        1,
                    ));
                }
            }
        }
    }
    if evals.is_empty() {
        return Err((
            "the experiment has no `eval` stage: nothing to report".into(),
            2,
        ));
    }
    Ok((evals, trains))
}

fn print_tables(tables: &[Table]) {
    for t in tables {
        println!("\n{}", t.title);
        match reports::render::frame(t) {
            Ok(df) => println!("{df}"),
            Err(e) => println!("({e})"),
        }
    }
}

/// Polars prints every column and row, and long cells whole.
fn wide_frames() {
    // SAFETY: set before any thread that reads the environment is started.
    unsafe {
        std::env::set_var("POLARS_FMT_MAX_COLS", "-1");
        std::env::set_var("POLARS_FMT_MAX_ROWS", "-1");
        std::env::set_var("POLARS_FMT_STR_LEN", "60");
        std::env::set_var("POLARS_FMT_TABLE_HIDE_COLUMN_DATA_TYPES", "1");
        std::env::set_var("POLARS_FMT_TABLE_HIDE_DATAFRAME_SHAPE_INFORMATION", "1");
    }
}

fn build(store_root: &Path, what: &str) -> Result<reports::report::Report, (String, u8)> {
    let store = Store::at(store_root);
    let src = source(&store, what)?;
    let (evals, trains) = artifacts(&store, &src)?;
    let notes = vec![
        format!("{} point(s) of {}", src.points.len(), src.title),
        format!(
            "{} eval artifact(s), {} train artifact(s); report key {}",
            evals.len(),
            trains.len(),
            reports::report::key(&evals, &trains)
        ),
    ];
    reports::report::write(store_root, &src.title, &notes, &evals, &trains).map_err(|e| (e, 1))
}

pub(crate) fn report(store_root: &Path, what: &str) -> u8 {
    wide_frames();
    match build(store_root, what) {
        Ok(r) => {
            print_tables(&r.tables);
            println!(
                "\nreport: {}/{{report.md, report.csv, report.html}}",
                r.dir.display()
            );
            0
        }
        Err((msg, code)) => {
            if !msg.is_empty() {
                eprintln!("error: {msg}");
            }
            code
        }
    }
}

/// `tampkit compare A B`: every cell of both reports side by side, B − A, marked `*` where the
/// difference exceeds the two seeds' spreads together (or, with one seed each, where a
/// table has no spread to judge by, never).
pub(crate) fn compare(store_root: &Path, a: &str, b: &str) -> u8 {
    wide_frames();
    let (ra, rb) = match (build(store_root, a), build(store_root, b)) {
        (Ok(x), Ok(y)) => (x, y),
        (Err((m, c)), _) | (_, Err((m, c))) => {
            if !m.is_empty() {
                eprintln!("error: {m}");
            }
            return c;
        }
    };
    use polars::prelude::*;
    for ta in &ra.tables {
        let Some(tb) = rb.tables.iter().find(|t| t.id == ta.id) else {
            continue;
        };
        let (mut label, mut col, mut va, mut vb, mut d) = (vec![], vec![], vec![], vec![], vec![]);
        for (row, cells_a) in &ta.rows {
            let Some((_, cells_b)) = tb.rows.iter().find(|(r, _)| r == row) else {
                continue;
            };
            for ((c, x), y) in ta.columns.iter().zip(cells_a).zip(cells_b) {
                let diff = y.mean() - x.mean();
                let spread = x.std() + y.std();
                let mark = if diff.is_finite() && spread > 0.0 && diff.abs() > spread {
                    " *"
                } else {
                    ""
                };
                label.push(row.clone());
                col.push(c.clone());
                va.push(x.ours());
                vb.push(y.ours());
                d.push(if diff.is_finite() {
                    format!("{diff:+.1}{mark}")
                } else {
                    "—".into()
                });
            }
        }
        let df = DataFrame::new_infer_height(vec![
            Column::new("row".into(), label),
            Column::new("column".into(), col),
            Column::new(format!("A: {a}").into(), va),
            Column::new(format!("B: {b}").into(), vb),
            Column::new("B − A".into(), d),
        ]);
        println!("\n{}", ta.title);
        match df {
            Ok(df) => println!("{df}"),
            Err(e) => println!("({e})"),
        }
    }
    println!(
        "\n* : the difference exceeds the sum of the two sides' std over seeds\nreports: {} and {}",
        ra.dir.display(),
        rb.dir.display()
    );
    0
}
