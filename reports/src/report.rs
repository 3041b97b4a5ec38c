//! A report from a sweep's artifacts: the `eval` artifacts' episodes and predictions, the
//! `train` artifacts' learning curves, written as `<store>/report/<key>/` (`report.md`,
//! `report.csv`, `report.html`), the key a hash of the inputs' keys, so that the same
//! artifacts give the same report and a report is never stale.

use std::path::{Path, PathBuf};

use pipeline::store::Artifact;

use crate::render::{self, Curve};
use crate::tables::{self, EvalRun, Table};

/// Bump when the same artifacts give another report.
pub const VERSION: u32 = 2;
pub const DIR: &str = "report";
pub const FILES: [&str; 3] = ["report.md", "report.csv", "report.html"];

/// Every eval artifact's rows, labelled by what its episodes say they are.
pub fn load_runs(evals: &[Artifact]) -> Result<Vec<EvalRun>, String> {
    let mut out = Vec::new();
    for a in evals {
        let episodes = pipeline::stage::read_table(
            a,
            &schemas::episodes::schema(),
            schemas::episodes::from_batch,
        )
        .map_err(|e| e.to_string())?;
        let predictions = if a
            .table_files(schemas::episodes::PREDICTIONS_NAME)
            .is_empty()
        {
            Vec::new()
        } else {
            pipeline::stage::read_table(
                a,
                &schemas::episodes::predictions_schema(),
                schemas::episodes::predictions_from_batch,
            )
            .map_err(|e| e.to_string())?
        };
        let Some(first) = episodes.first() else {
            return Err(format!(
                "{}: an eval artifact without episodes",
                a.dir.display()
            ));
        };
        out.push(EvalRun {
            variant: first.variant.clone(),
            seed: first.train_seed,
            mode: first.mode.clone(),
            disturbance: first.disturbance,
            episodes,
            predictions,
        });
    }
    Ok(out)
}

/// The validation loss per epoch of each training run.
pub fn curves(trains: &[Artifact]) -> Result<Vec<Curve>, String> {
    let mut out = Vec::new();
    for a in trains {
        let rows = pipeline::stage::read_table(
            a,
            &schemas::training::schema(),
            schemas::training::from_batch,
        )
        .map_err(|e| e.to_string())?;
        let Some(first) = rows.first() else { continue };
        out.push(Curve {
            label: format!("{} seed {}", first.variant, first.seed),
            points: rows
                .iter()
                .filter(|r| r.split == "val")
                .map(|r| (f64::from(r.epoch), r.loss))
                .collect(),
        });
    }
    Ok(out)
}

/// Fig. 3: the cost-to-go Ṽ of every candidate over time in the first `switching` episode
/// that switched (or the first one), read back from the eval artifact's MCAP file.
pub fn switching_figure(
    evals: &[Artifact],
    runs: &[EvalRun],
) -> Result<Option<(String, String)>, String> {
    let Some((a, r)) = evals.iter().zip(runs).find(|(_, r)| r.mode == "switching") else {
        return Ok(None);
    };
    let Some(e) = r
        .episodes
        .iter()
        .find(|e| e.switches > 0)
        .or_else(|| r.episodes.first())
    else {
        return Ok(None);
    };
    let id = format!("{}-{:05}", e.split, e.scene);
    let mut curves: std::collections::BTreeMap<String, Curve> = Default::default();
    for f in a.files_ending(".mcap") {
        let path = pipeline::stage::verified_input(a, f).map_err(|e| e.to_string())?;
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut current = String::new();
        let mut t0 = None;
        let stream =
            mcap::MessageStream::new(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        for m in stream {
            let m = m.map_err(|e| format!("{}: {e}", path.display()))?;
            let topic = m.channel.topic.as_str();
            if topic != "/episode" && topic != "/cost_to_go" {
                continue;
            }
            let v: serde_json::Value =
                serde_json::from_slice(&m.data).map_err(|e| format!("{}: {e}", path.display()))?;
            if topic == "/episode" {
                current = v["episode"].as_str().unwrap_or_default().to_string();
                t0 = Some(m.log_time);
                continue;
            }
            if current != id {
                continue;
            }
            let t = (m.log_time - t0.unwrap_or(m.log_time)) as f64 * 1e-9;
            for c in v["candidates"].as_array().into_iter().flatten() {
                let label = format!(
                    "sk{:02} {}",
                    c["skeleton"].as_u64().unwrap_or(0),
                    c["actions"].as_str().unwrap_or("")
                );
                curves
                    .entry(label.clone())
                    .or_insert_with(|| Curve {
                        label,
                        points: Vec::new(),
                    })
                    .points
                    .push((t, c["v"].as_f64().unwrap_or(f64::NAN)));
            }
        }
    }
    if curves.is_empty() {
        return Ok(None);
    }
    let curves: Vec<Curve> = curves.into_values().collect();
    Ok(Some((
        format!(
            "Switching (Fig. 3): Ṽ of every candidate over time, {id}, {} switch(es), ended with {}",
            e.switches, e.actions
        ),
        render::lines_svg(&curves, "sim time (s)", "Ṽ = E + v̄"),
    )))
}

/// The key of a report over these artifacts.
pub fn key(evals: &[Artifact], trains: &[Artifact]) -> String {
    let mut keys: Vec<String> = evals
        .iter()
        .map(|a| format!("eval:{}", a.manifest.key))
        .chain(trains.iter().map(|a| format!("train:{}", a.manifest.key)))
        .collect();
    keys.sort();
    keys.dedup();
    let text = format!("report v{VERSION}\n{}", keys.join("\n"));
    blake3::hash(text.as_bytes()).to_hex()[..pipeline::plan::KEY_HEX_LEN].to_string()
}

/// A finished report.
pub struct Report {
    pub dir: PathBuf,
    pub tables: Vec<Table>,
}

/// Computes the tables and writes the three files under `<store>/report/<key>/` (written in a
/// temporary folder, then renamed into place).
pub fn write(
    store: &Path,
    title: &str,
    notes: &[String],
    evals: &[Artifact],
    trains: &[Artifact],
) -> Result<Report, String> {
    let runs = load_runs(evals)?;
    let curves = curves(trains)?;
    let tables = tables::all(&runs);
    let mut figures = Vec::new();
    if let Some(t) = tables.iter().find(|t| t.id == "data") {
        figures.push((t.title.clone(), render::bars_svg(t)));
    }
    figures.extend(switching_figure(evals, &runs)?);
    let dir = store.join(DIR).join(key(evals, trains));
    let tmp = store.join(DIR).join(format!(".tmp-{}", std::process::id()));
    let io = |p: &Path, e: std::io::Error| format!("{}: {e}", p.display());
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
    let files = [
        render::markdown(title, notes, &tables),
        render::csv(&tables),
        render::html(title, notes, &tables, &curves, &figures),
    ];
    for (name, text) in FILES.iter().zip(&files) {
        let p = tmp.join(name);
        std::fs::write(&p, text).map_err(|e| io(&p, e))?;
    }
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| io(&dir, e))?;
    }
    std::fs::rename(&tmp, &dir).map_err(|e| io(&dir, e))?;
    Ok(Report { dir, tables })
}
