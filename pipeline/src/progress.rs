//! Progress reporting: bars with rate and ETA on a terminal, plain log lines elsewhere.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// What the executor tells the user while it works.
pub trait Progress: Sync {
    fn stage_cached(&self, stage: &str, key: &str);
    fn stage_started(
        &self,
        stage: &str,
        key: &str,
        total_items: u64,
        resumed_items: u64,
        resumed_shards: usize,
    );
    fn shard_done(&self, stage: &str, items: u64);
    /// Where a long shard stands (a training run's epoch and batch), shown beside its bar.
    fn shard_note(&self, stage: &str, note: &str);
    fn stage_finished(&self, stage: &str, ok: bool);
    fn message(&self, text: &str);
}

/// Bars if stderr is a terminal, log lines otherwise.
pub fn for_stderr() -> Box<dyn Progress> {
    if std::io::stderr().is_terminal() {
        Box::new(Bars::default())
    } else {
        Box::new(Lines::default())
    }
}

#[derive(Default)]
pub struct Bars {
    multi: MultiProgress,
    bars: Mutex<BTreeMap<String, ProgressBar>>,
}

impl Progress for Bars {
    fn stage_cached(&self, stage: &str, key: &str) {
        self.message(&format!("{stage:<10} cached ({key})"));
    }
    fn stage_started(
        &self,
        stage: &str,
        key: &str,
        total: u64,
        resumed: u64,
        resumed_shards: usize,
    ) {
        let bar = self.multi.add(ProgressBar::new(total));
        bar.set_draw_target(ProgressDrawTarget::stderr());
        let style = ProgressStyle::with_template(
            "{prefix:<10} [{bar:30}] {pos}/{len} {per_sec} ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
        bar.set_style(style);
        bar.set_prefix(stage.to_string());
        bar.set_position(resumed);
        bar.reset_eta();
        if resumed_shards > 0 {
            bar.set_message(format!("(resumed {resumed_shards} shards, key {key})"));
        } else {
            bar.set_message(format!("(key {key})"));
        }
        if let Ok(mut b) = self.bars.lock() {
            b.insert(stage.to_string(), bar);
        }
    }
    fn shard_done(&self, stage: &str, items: u64) {
        if let Some(bar) = self.bars.lock().ok().and_then(|b| b.get(stage).cloned()) {
            bar.inc(items);
        }
    }
    fn shard_note(&self, stage: &str, note: &str) {
        if let Some(bar) = self.bars.lock().ok().and_then(|b| b.get(stage).cloned()) {
            bar.set_message(note.to_string());
        }
    }
    fn stage_finished(&self, stage: &str, ok: bool) {
        if let Some(bar) = self.bars.lock().ok().and_then(|mut b| b.remove(stage)) {
            bar.finish_with_message(if ok { "done" } else { "FAILED" });
        }
    }
    fn message(&self, text: &str) {
        let _ = self.multi.println(text);
    }
}

/// Log lines at most every two seconds per stage, plus start and end.
#[derive(Default)]
pub struct Lines {
    stages: Mutex<BTreeMap<String, LineState>>,
}

struct LineState {
    total: u64,
    done: u64,
    at_start: u64,
    started: Instant,
    last_line: Instant,
}

impl Progress for Lines {
    fn stage_cached(&self, stage: &str, key: &str) {
        tracing::info!(stage, key, "cached");
    }
    fn stage_started(
        &self,
        stage: &str,
        key: &str,
        total: u64,
        resumed: u64,
        resumed_shards: usize,
    ) {
        tracing::info!(
            stage,
            key,
            items = total,
            resumed_items = resumed,
            resumed_shards,
            "running"
        );
        let now = Instant::now();
        if let Ok(mut s) = self.stages.lock() {
            s.insert(
                stage.into(),
                LineState {
                    total,
                    done: resumed,
                    at_start: resumed,
                    started: now,
                    last_line: now,
                },
            );
        }
    }
    fn shard_done(&self, stage: &str, items: u64) {
        let Ok(mut s) = self.stages.lock() else {
            return;
        };
        let Some(st) = s.get_mut(stage) else { return };
        st.done += items;
        if st.last_line.elapsed() < Duration::from_secs(2) && st.done < st.total {
            return;
        }
        st.last_line = Instant::now();
        let secs = st.started.elapsed().as_secs_f64().max(1e-9);
        let rate = (st.done - st.at_start) as f64 / secs;
        let eta = if rate > 0.0 {
            (st.total - st.done) as f64 / rate
        } else {
            f64::NAN
        };
        tracing::info!(
            stage,
            done = st.done,
            total = st.total,
            rate_per_sec = format!("{rate:.1}"),
            eta_secs = format!("{eta:.0}"),
            "progress"
        );
    }
    fn shard_note(&self, stage: &str, note: &str) {
        tracing::info!(stage, "{note}");
    }
    fn stage_finished(&self, stage: &str, ok: bool) {
        let secs = self
            .stages
            .lock()
            .ok()
            .and_then(|mut s| s.remove(stage))
            .map(|s| s.started.elapsed().as_secs_f64());
        if ok {
            tracing::info!(
                stage,
                wall_secs = format!("{:.2}", secs.unwrap_or(0.0)),
                "done"
            );
        } else {
            tracing::warn!(stage, "stopped");
        }
    }
    fn message(&self, text: &str) {
        tracing::info!("{text}");
    }
}
