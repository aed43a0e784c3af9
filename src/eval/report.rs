//! `report.json` (DESIGN.md §3.3, a contract: stable keys, a metric that cannot be computed is
//! `null` with a sibling `"<key>_why"`) and `report.md` (the same numbers for people).

use super::traj_metrics::{BranchMetrics, Metric};
use serde_json::{Map, Value};
use std::fmt::Write as _;

/// Inserts `key: value`, or `key: null` and `key_why: reason`. A non-finite value is
/// reported as missing (JSON has no NaN), never written as a number.
pub fn put(obj: &mut Map<String, Value>, key: &str, m: &Metric) {
    match m {
        Ok(v) if v.is_finite() => {
            obj.insert(key.to_string(), Value::from(*v));
        }
        Ok(v) => {
            obj.insert(key.to_string(), Value::Null);
            obj.insert(
                format!("{key}_why"),
                Value::from(format!("value is not finite ({v})")),
            );
        }
        Err(why) => {
            obj.insert(key.to_string(), Value::Null);
            obj.insert(format!("{key}_why"), Value::from(why.clone()));
        }
    }
}

/// Inserts `key: null` and `key_why: reason`.
pub fn put_missing(obj: &mut Map<String, Value>, key: &str, why: &str) {
    obj.insert(key.to_string(), Value::Null);
    obj.insert(format!("{key}_why"), Value::from(why));
}

/// The `"intra"` / `"extra"` object of the report.
pub fn branch_json(m: &BranchMetrics) -> Value {
    let mut o = Map::new();
    put(&mut o, "coverage", &m.coverage);
    put(&mut o, "ate_sim3_rmse_m", &m.ate_sim3_rmse_m);
    put(&mut o, "ate_se3_rmse_m", &m.ate_se3_rmse_m);
    put(&mut o, "ate_pct_of_length", &m.ate_pct_of_length);
    put(&mut o, "sim3_scale", &m.sim3_scale);
    put(&mut o, "rot_rmse_deg", &m.rot_rmse_deg);
    put(
        &mut o,
        "rot_rmse_deg_rot_aligned",
        &m.rot_rmse_deg_rot_aligned,
    );
    put(&mut o, "rpe_1s_trans_rmse_m", &m.rpe_1s_trans_rmse_m);
    put(&mut o, "rpe_1s_rot_rmse_deg", &m.rpe_1s_rot_rmse_deg);
    put(&mut o, "rpe_1f_rot_rmse_deg", &m.rpe_1f_rot_rmse_deg);
    o.insert("matched_poses".into(), Value::from(m.matched_poses));
    put(&mut o, "path_length_m", &m.path_length_m);
    o.insert("rpe_pairs".into(), Value::from(m.rpe_pairs));
    Value::Object(o)
}

fn fmt_value(v: &Value) -> String {
    match v {
        Value::Null => "—".into(),
        Value::Number(n) => match n.as_f64() {
            Some(f) if n.is_f64() => format!("{f:.6}"),
            _ => n.to_string(),
        },
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn table(md: &mut String, obj: &Map<String, Value>) {
    let _ = writeln!(md, "| metric | value | note |\n|---|---|---|");
    for (k, v) in obj {
        if k.ends_with("_why") || v.is_object() || v.is_array() {
            continue;
        }
        let why = obj
            .get(&format!("{k}_why"))
            .and_then(Value::as_str)
            .unwrap_or("");
        let _ = writeln!(md, "| {k} | {} | {} |", fmt_value(v), why.replace('|', "/"));
    }
    md.push('\n');
}

/// `report.md`: the report's numbers as tables, with the reason beside each missing one.
pub fn markdown(report: &Value) -> String {
    let mut md = String::from("# seer-var evaluation\n\n");
    for k in ["seq", "run"] {
        if let Some(v) = report.get(k) {
            let _ = writeln!(md, "- {k}: `{}`", fmt_value(v));
        }
    }
    md.push('\n');
    let Some(obj) = report.as_object() else {
        return md;
    };
    for (section, v) in obj {
        match v {
            Value::Object(o) => {
                let _ = writeln!(md, "## {section}\n");
                table(&mut md, o);
                for (k, sub) in o {
                    if let Value::Object(so) = sub {
                        let _ = writeln!(md, "### {section}.{k}\n");
                        table(&mut md, so);
                    }
                }
            }
            Value::Array(items) if section == "markers" => {
                let _ = writeln!(md, "## markers\n");
                let cols = [
                    "id",
                    "frame",
                    "frames_seen",
                    "frames_partly_hidden",
                    "frames_scored",
                    "reproj_mean_px",
                    "reproj_std_px",
                    "reproj_mean_px_1408",
                    "reproj_mean_px_1408_gt_poses",
                ];
                let _ = writeln!(
                    md,
                    "| {} | note |\n|{}---|",
                    cols.join(" | "),
                    "---|".repeat(cols.len())
                );
                for it in items {
                    let cells: Vec<String> = cols
                        .iter()
                        .map(|c| fmt_value(it.get(*c).unwrap_or(&Value::Null)))
                        .collect();
                    let why = it
                        .get("reproj_mean_px_why")
                        .and_then(Value::as_str)
                        .unwrap_or("");
                    let _ = writeln!(md, "| {} | {} |", cells.join(" | "), why);
                }
                md.push('\n');
            }
            Value::Null => {
                let why = obj
                    .get(&format!("{section}_why"))
                    .and_then(Value::as_str)
                    .unwrap_or("");
                let _ = writeln!(md, "## {section}\n\nnot available: {why}\n");
            }
            _ => {}
        }
    }
    md
}

/// Numeric leaves of a report, as `path → value` (`intra.ate_sim3_rmse_m`,
/// `markers[7/intra].reproj_mean_px`, …), for side-by-side comparison.
pub fn flatten(v: &Value) -> Vec<(String, f64)> {
    fn rec(prefix: &str, v: &Value, out: &mut Vec<(String, f64)>) {
        match v {
            Value::Number(n) => {
                if let Some(f) = n.as_f64() {
                    out.push((prefix.to_string(), f));
                }
            }
            Value::Object(o) => {
                for (k, x) in o {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    rec(&p, x, out);
                }
            }
            Value::Array(items) => {
                for (i, x) in items.iter().enumerate() {
                    let tag = match (x.get("id"), x.get("frame")) {
                        (Some(id), Some(Value::String(f))) => format!("{id}/{f}"),
                        (_, Some(fr)) => fr.to_string(),
                        _ => i.to_string(),
                    };
                    rec(&format!("{prefix}[{tag}]"), x, out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    rec("", v, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_metrics_are_null_with_reason() {
        let mut o = Map::new();
        put(&mut o, "a", &Ok(1.5));
        put(&mut o, "b", &Err("file missing".into()));
        put(&mut o, "c", &Ok(f64::NAN));
        assert_eq!(o["a"], Value::from(1.5));
        assert!(o["b"].is_null());
        assert_eq!(o["b_why"], Value::from("file missing"));
        assert!(o["c"].is_null() && o.contains_key("c_why"));
        let v = serde_json::json!({"intra": Value::Object(o), "markers": [{"id": 7, "frame": "intra", "reproj_mean_px": 0.5}]});
        let md = markdown(&v);
        assert!(md.contains("file missing"));
        let f = flatten(&v);
        assert!(f.contains(&("intra.a".to_string(), 1.5)));
        assert!(f.contains(&("markers[7/intra].reproj_mean_px".to_string(), 0.5)));
    }
}
