//! The tables as Markdown, CSV, a self-contained HTML page with SVG plots, and polars frames
//! for the terminal.

use std::fmt::Write as _;

use crate::tables::{Cell, Table};

/// A learning curve: one training run's validation loss per epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

fn cell_text(c: &Cell) -> String {
    if c.paper.is_some() {
        format!("{} ({}; {})", c.ours(), c.paper_text(), c.diff_text())
    } else {
        c.ours()
    }
}

/// Markdown: each table with "ours (paper; ours − paper)" cells.
pub fn markdown(title: &str, notes: &[String], tables: &[Table]) -> String {
    let mut s = format!("# {title}\n\n");
    for n in notes {
        let _ = writeln!(s, "- {n}");
    }
    s.push_str(
        "\nCells: ours, mean ± std over training seeds (paper's mean ± std; ours − paper).\n",
    );
    for t in tables {
        let _ = write!(s, "\n## {}\n\n| |", t.title);
        for c in &t.columns {
            let _ = write!(s, " {c} |");
        }
        s.push_str("\n|---|");
        for _ in &t.columns {
            s.push_str("---|");
        }
        s.push('\n');
        for (label, cells) in &t.rows {
            let _ = write!(s, "| {label} |");
            for c in cells {
                let _ = write!(s, " {} |", cell_text(c));
            }
            s.push('\n');
        }
    }
    s
}

fn csv_field(x: &str) -> String {
    if x.contains([',', '"', '\n']) {
        format!("\"{}\"", x.replace('"', "\"\""))
    } else {
        x.to_string()
    }
}

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        String::new()
    }
}

/// CSV, one line per cell.
pub fn csv(tables: &[Table]) -> String {
    let mut s = String::from("table,row,column,mean,std,seeds,n,paper_mean,paper_std,diff\n");
    for t in tables {
        for (label, cells) in &t.rows {
            for (col, c) in t.columns.iter().zip(cells) {
                let _ = writeln!(
                    s,
                    "{},{},{},{},{},{},{},{},{},{}",
                    t.id,
                    csv_field(label),
                    csv_field(col),
                    num(c.mean()),
                    if c.values.is_empty() {
                        String::new()
                    } else {
                        num(c.std())
                    },
                    c.values.len(),
                    c.n,
                    c.paper.map_or(String::new(), |p| num(p.mean)),
                    c.paper.map_or(String::new(), |p| num(p.std)),
                    c.diff().map_or(String::new(), num),
                );
            }
        }
    }
    s
}

fn esc(x: &str) -> String {
    x.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

const COLOURS: [&str; 8] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
];

/// Grouped bars: one group per column, one bar per row (ours), a tick at the paper's value.
pub fn bars_svg(t: &Table) -> String {
    let (w, h, left, bottom) = (640.0, 300.0, 50.0, 40.0);
    let groups = t.columns.len().max(1) as f64;
    let n = t.rows.len().max(1) as f64;
    let gw = (w - left - 10.0) / groups;
    let bw = gw * 0.8 / n;
    let y = |v: f64| h - bottom - (v.clamp(0.0, 100.0) / 100.0) * (h - bottom - 10.0);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{}\" font-family=\"sans-serif\" font-size=\"11\">",
        h + 20.0 * n
    );
    for tick in [0.0, 25.0, 50.0, 75.0, 100.0] {
        let _ = write!(
            s,
            "<line x1=\"{left}\" x2=\"{}\" y1=\"{y0}\" y2=\"{y0}\" stroke=\"#ddd\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{tick:.0}</text>",
            w - 10.0,
            left - 4.0,
            y(tick) + 4.0,
            y0 = y(tick)
        );
    }
    for (g, col) in t.columns.iter().enumerate() {
        let x0 = left + g as f64 * gw + gw * 0.1;
        for (r, (_, cells)) in t.rows.iter().enumerate() {
            let c = &cells[g];
            let x = x0 + r as f64 * bw;
            let colour = COLOURS[r % COLOURS.len()];
            let m = c.mean();
            if m.is_finite() {
                let _ = write!(
                    s,
                    "<rect x=\"{x:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{colour}\"><title>{}</title></rect>",
                    y(m),
                    bw * 0.9,
                    h - bottom - y(m),
                    esc(&cell_text(c))
                );
            }
            if let Some(p) = c.paper {
                let _ = write!(
                    s,
                    "<line x1=\"{x:.1}\" x2=\"{:.1}\" y1=\"{yp:.1}\" y2=\"{yp:.1}\" stroke=\"black\" stroke-width=\"2\"/>",
                    x + bw * 0.9,
                    yp = y(p.mean)
                );
            }
        }
        let _ = write!(
            s,
            "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            x0 + gw * 0.4,
            h - bottom + 16.0,
            esc(col)
        );
    }
    for (r, (label, _)) in t.rows.iter().enumerate() {
        let yl = h + 20.0 * r as f64;
        let _ = write!(
            s,
            "<rect x=\"{left}\" y=\"{:.1}\" width=\"12\" height=\"12\" fill=\"{}\"/><text x=\"{}\" y=\"{:.1}\">{}</text>",
            yl - 10.0,
            COLOURS[r % COLOURS.len()],
            left + 18.0,
            yl,
            esc(label)
        );
    }
    s.push_str("<text x=\"400\" y=\"12\">black ticks: the paper</text></svg>");
    s
}

/// Lines of (x, y) curves on linear axes, y on a log scale when every y is positive.
pub fn lines_svg(curves: &[Curve], x_label: &str, y_label: &str) -> String {
    let (w, h, left, bottom) = (640.0, 300.0, 60.0, 40.0);
    let pts: Vec<(f64, f64)> = curves
        .iter()
        .flat_map(|c| c.points.iter().copied())
        .collect();
    let finite: Vec<(f64, f64)> = pts
        .into_iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    if finite.is_empty() {
        return "<p>(no curve)</p>".into();
    }
    let log = finite.iter().all(|(_, y)| *y > 0.0);
    let ty = |y: f64| if log { y.log10() } else { y };
    let (x0, x1) = finite
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (x, _)| {
            (a.min(*x), b.max(*x))
        });
    let (y0, y1) = finite
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, y)| {
            (a.min(ty(*y)), b.max(ty(*y)))
        });
    let (x1, y1) = (
        if x1 > x0 { x1 } else { x0 + 1.0 },
        if y1 > y0 { y1 } else { y0 + 1.0 },
    );
    let px = |x: f64| left + (x - x0) / (x1 - x0) * (w - left - 10.0);
    let py = |y: f64| h - bottom - (ty(y) - y0) / (y1 - y0) * (h - bottom - 10.0);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{}\" font-family=\"sans-serif\" font-size=\"11\">",
        h + 18.0 * curves.len() as f64
    );
    let _ = write!(
        s,
        "<line x1=\"{left}\" x2=\"{left}\" y1=\"10\" y2=\"{yb}\" stroke=\"black\"/><line x1=\"{left}\" x2=\"{}\" y1=\"{yb}\" y2=\"{yb}\" stroke=\"black\"/>",
        w - 10.0,
        yb = h - bottom
    );
    let fmt = |v: f64| {
        if log {
            format!("{:.2e}", 10f64.powf(v))
        } else {
            format!("{v:.3}")
        }
    };
    let _ = write!(
        s,
        "<text x=\"{}\" y=\"14\" text-anchor=\"end\">{}</text><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text>",
        left - 4.0,
        fmt(y1),
        left - 4.0,
        h - bottom,
        fmt(y0)
    );
    let _ = write!(
        s,
        "<text x=\"{left}\" y=\"{}\">{x0}</text><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{x1} {}</text><text x=\"4\" y=\"{}\">{}</text>",
        h - bottom + 14.0,
        w - 10.0,
        h - bottom + 14.0,
        esc(x_label),
        h / 2.0,
        esc(y_label)
    );
    for (i, c) in curves.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let path: Vec<String> = c
            .points
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log || *y > 0.0))
            .map(|(x, y)| format!("{:.1},{:.1}", px(*x), py(*y)))
            .collect();
        let _ = write!(
            s,
            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\" points=\"{}\"/>",
            path.join(" ")
        );
        let yl = h + 18.0 * i as f64;
        let _ = write!(
            s,
            "<rect x=\"{left}\" y=\"{:.1}\" width=\"12\" height=\"3\" fill=\"{colour}\"/><text x=\"{}\" y=\"{:.1}\">{}</text>",
            yl - 6.0,
            left + 18.0,
            yl,
            esc(&c.label)
        );
    }
    s.push_str("</svg>");
    s
}

fn html_table(t: &Table) -> String {
    let mut s = format!("<h2>{}</h2><table><tr><th></th>", esc(&t.title));
    for c in &t.columns {
        let _ = write!(s, "<th>{}</th>", esc(c));
    }
    s.push_str("</tr>");
    for (label, cells) in &t.rows {
        let _ = write!(s, "<tr><th>{}</th>", esc(label));
        for c in cells {
            let _ = write!(
                s,
                "<td><b>{}</b><br><small>paper {} · diff {} · n {}</small></td>",
                esc(&c.ours()),
                esc(&c.paper_text()),
                esc(&c.diff_text()),
                c.n
            );
        }
        s.push_str("</tr>");
    }
    s.push_str("</table>");
    s
}

/// One self-contained page: the tables, success by K per variant, the learning curves and
/// any further figure (title, SVG).
pub fn html(
    title: &str,
    notes: &[String],
    tables: &[Table],
    curves: &[Curve],
    figures: &[(String, String)],
) -> String {
    let mut s = format!(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>{t}</title><style>body{{font-family:sans-serif;margin:2em;max-width:1100px}}table{{border-collapse:collapse;margin-bottom:1em}}td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}}small{{color:#555}}</style></head><body><h1>{t}</h1><ul>",
        t = esc(title)
    );
    for n in notes {
        let _ = write!(s, "<li>{}</li>", esc(n));
    }
    s.push_str("</ul><p>Cells: ours, mean ± std over training seeds; beneath, the paper's value, ours − paper, and the episodes (or skeletons, scenes) behind one seed's value.</p>");
    for t in tables {
        s.push_str(&html_table(t));
        if t.id == "table2" {
            s.push_str("<h3>Success by K per variant</h3>");
            s.push_str(&bars_svg(t));
        }
    }
    if !curves.is_empty() {
        s.push_str("<h2>Learning curves (validation loss per epoch)</h2>");
        s.push_str(&lines_svg(curves, "epoch", "validation loss"));
    }
    for (t, svg) in figures {
        let _ = write!(s, "<h2>{}</h2>{svg}", esc(t));
    }
    s.push_str("</body></html>\n");
    s
}

/// A table as a polars frame, for the terminal: a label column and one text column per
/// table column.
pub fn frame(t: &Table) -> polars::prelude::PolarsResult<polars::prelude::DataFrame> {
    use polars::prelude::*;
    let mut cols = vec![Column::new(
        "".into(),
        t.rows.iter().map(|(l, _)| l.clone()).collect::<Vec<_>>(),
    )];
    for (i, c) in t.columns.iter().enumerate() {
        cols.push(Column::new(
            c.as_str().into(),
            t.rows
                .iter()
                .map(|(_, cells)| cell_text(&cells[i]))
                .collect::<Vec<_>>(),
        ));
    }
    DataFrame::new_infer_height(cols)
}
