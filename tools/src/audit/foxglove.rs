//! The Foxglove layout of the decision channels (`tools/foxglove/weaver-decisions.json`) and its
//! check against a real log: every panel's topic must be a channel of the file that Foxglove can
//! decode (JSON with a JSON Schema), every message path's field must be in that schema (an array
//! where the path indexes it) and present in the logged messages.
//! `weaver-audit foxglove-check LAYOUT FILE…` runs the check.

use std::collections::BTreeMap;
use std::path::Path;

use mcap::records::Record;
use serde_json::Value;
use weaver_log::read::{visit_records, LogReadError};

use super::AuditError;

/// Messages kept per channel to look fields up in.
const SAMPLES_PER_CHANNEL: usize = 64;

/// One topic (and field) a layout panel reads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PanelRef {
    pub panel: String,
    pub topic: String,
    /// Top-level field, `None` for a whole-topic panel (RawMessages, Table).
    pub field: Option<String>,
    /// `[n]` after the field (an array element).
    pub index: Option<usize>,
}

/// `/topic.field[3]` → (topic, field, index); topics contain no '.'.
fn parse_path(path: &str) -> Result<(String, Option<String>, Option<usize>), String> {
    if !path.starts_with('/') {
        return Err(format!("message path {path:?} does not start with a topic"));
    }
    let Some((topic, rest)) = path.split_once('.') else {
        return Ok((path.to_string(), None, None));
    };
    let (field, index) = match rest.split_once('[') {
        Some((f, idx)) => {
            let n = idx
                .strip_suffix(']')
                .and_then(|s| s.parse::<usize>().ok())
                .ok_or_else(|| format!("message path {path:?}: bad index"))?;
            (f, Some(n))
        }
        None => (rest, None),
    };
    if field.is_empty() || field.contains(['.', '{', '[']) {
        return Err(format!(
            "message path {path:?}: only top-level fields are checked"
        ));
    }
    Ok((topic.to_string(), Some(field.to_string()), index))
}

fn layout_leaves(node: &Value, out: &mut Vec<String>) {
    match node {
        Value::String(id) => out.push(id.clone()),
        Value::Object(m) => {
            for key in ["first", "second"] {
                if let Some(child) = m.get(key) {
                    layout_leaves(child, out);
                }
            }
        }
        _ => {}
    }
}

/// Every topic/field the layout's panels read; errors for a malformed layout (a layout leaf
/// without a config, a config no leaf shows, a path that is not `/topic[.field[n]]`).
pub fn references(layout: &Value) -> Result<Vec<PanelRef>, String> {
    let configs = layout["configById"]
        .as_object()
        .ok_or("layout has no configById object")?;
    let mut leaves = Vec::new();
    layout_leaves(&layout["layout"], &mut leaves);
    for id in &leaves {
        if !configs.contains_key(id) {
            return Err(format!("layout shows panel {id} that has no config"));
        }
    }
    let mut out = Vec::new();
    for (panel, config) in configs {
        if !leaves.contains(panel) {
            return Err(format!("panel {panel} is configured but not in the layout"));
        }
        let mut paths: Vec<&str> = config["paths"]
            .as_array()
            .map(|a| a.iter().filter_map(|p| p["value"].as_str()).collect())
            .unwrap_or_default();
        if let Some(t) = config["topicPath"].as_str() {
            paths.push(t);
        }
        if paths.is_empty() {
            return Err(format!("panel {panel} reads no topic"));
        }
        for p in paths {
            let (topic, field, index) = parse_path(p).map_err(|e| format!("panel {panel}: {e}"))?;
            out.push(PanelRef {
                panel: panel.clone(),
                topic,
                field,
                index,
            });
        }
    }
    Ok(out)
}

/// A channel of a log as Foxglove sees it.
#[derive(Debug, Clone, Default)]
pub struct ChannelInfo {
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    /// The schema text parsed as JSON (JSON Schema channels only).
    pub json_schema: Option<Value>,
    /// The first messages, parsed (JSON channels only).
    pub samples: Vec<Value>,
    pub messages: u64,
}

/// The channels of one MCAP file by topic, with schemas and sample messages.
pub fn channels(path: &Path) -> Result<BTreeMap<String, ChannelInfo>, AuditError> {
    let bytes = std::fs::read(path).map_err(|source| AuditError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
    let mut topic_of: BTreeMap<u16, String> = BTreeMap::new();
    let mut out: BTreeMap<String, ChannelInfo> = BTreeMap::new();
    let mut visit = |record: Record<'_>| -> Result<(), LogReadError> {
        match record {
            Record::Schema { header, data } => {
                schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                let (name, encoding, data) = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                let json_schema = (encoding == "jsonschema")
                    .then(|| serde_json::from_slice(&data).ok())
                    .flatten();
                // The summary section repeats every channel: keep the first (and its counts).
                out.entry(c.topic.clone()).or_insert_with(|| ChannelInfo {
                    message_encoding: c.message_encoding,
                    schema_name: name,
                    schema_encoding: encoding,
                    json_schema,
                    samples: Vec::new(),
                    messages: 0,
                });
                topic_of.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                if let Some(info) = topic_of
                    .get(&header.channel_id)
                    .and_then(|t| out.get_mut(t))
                {
                    info.messages += 1;
                    if info.message_encoding == "json" && info.samples.len() < SAMPLES_PER_CHANNEL {
                        if let Ok(v) = serde_json::from_slice(&data) {
                            info.samples.push(v);
                        }
                    }
                }
            }
            _ => {}
        }
        Ok(())
    };
    visit_records(&bytes, false, &mut visit).map_err(|source| AuditError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(out)
}

/// Problems of `refs` against `channels` (empty: the layout fits the log).
pub fn check(refs: &[PanelRef], channels: &BTreeMap<String, ChannelInfo>) -> Vec<String> {
    let mut problems = Vec::new();
    for r in refs {
        let what = format!(
            "panel {}: {}{}",
            r.panel,
            r.topic,
            r.field.as_ref().map_or(String::new(), |f| format!(".{f}"))
        );
        let Some(c) = channels.get(&r.topic) else {
            problems.push(format!("{what}: the log has no channel {}", r.topic));
            continue;
        };
        if c.message_encoding != "json" || c.json_schema.is_none() {
            problems.push(format!(
                "{what}: channel encoding {:?} / schema {:?} is not JSON with a JSON Schema",
                c.message_encoding, c.schema_encoding
            ));
            continue;
        }
        if c.messages == 0 {
            problems.push(format!("{what}: no messages in the log"));
            continue;
        }
        let Some(field) = &r.field else { continue };
        let prop = &c.json_schema.as_ref().unwrap()["properties"][field];
        if prop.is_null() {
            problems.push(format!(
                "{what}: not a property of schema {}",
                c.schema_name
            ));
            continue;
        }
        let is_array = match &prop["type"] {
            Value::String(t) => t == "array",
            Value::Array(ts) => ts.iter().any(|t| t == "array"),
            _ => false,
        };
        if r.index.is_some() != is_array {
            problems.push(format!(
                "{what}: path {} an index but the schema type is {}",
                if r.index.is_some() { "has" } else { "lacks" },
                prop["type"]
            ));
            continue;
        }
        // The key must be in the logged messages (a schema-allowed null, e.g. the margin of a
        // one-candidate decision, counts: Foxglove shows the gap).
        let present = c.samples.iter().any(|m| match (m.get(field), r.index) {
            (Some(v), Some(i)) => v.get(i).is_some(),
            (Some(_), None) => true,
            (None, _) => false,
        });
        if !present {
            problems.push(format!("{what}: no logged message has this field"));
        }
    }
    problems
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_parse_into_topic_field_index() {
        assert_eq!(
            parse_path("/robot/state.q[3]").unwrap(),
            ("/robot/state".into(), Some("q".into()), Some(3))
        );
        assert_eq!(
            parse_path("/log/stats").unwrap(),
            ("/log/stats".into(), None, None)
        );
        assert!(parse_path("robot.q").is_err());
        assert!(parse_path("/a.b.c").is_err());
        assert!(parse_path("/a.q[x]").is_err());
    }

    #[test]
    fn a_layout_leaf_without_config_is_an_error() {
        let layout = serde_json::json!({"configById": {"Plot!a": {"paths": [{"value": "/t.x"}]}},
                                        "layout": {"first": "Plot!a", "second": "Plot!b"}});
        assert!(references(&layout).unwrap_err().contains("Plot!b"));
    }

    #[test]
    fn check_names_missing_topics_fields_and_index_mismatch() {
        let mut chans = BTreeMap::new();
        chans.insert(
            "/t".to_string(),
            ChannelInfo {
                message_encoding: "json".into(),
                schema_name: "S".into(),
                schema_encoding: "jsonschema".into(),
                json_schema: Some(serde_json::json!({"properties": {"x": {"type": "number"}, "v": {"type": "array"}}})),
                samples: vec![serde_json::json!({"x": 1.0, "v": [1, 2]})],
                messages: 1,
            },
        );
        let r = |topic: &str, field: Option<&str>, index: Option<usize>| PanelRef {
            panel: "P".into(),
            topic: topic.into(),
            field: field.map(String::from),
            index,
        };
        assert!(check(
            &[
                r("/t", Some("x"), None),
                r("/t", Some("v"), Some(1)),
                r("/t", None, None)
            ],
            &chans
        )
        .is_empty());
        let problems = check(
            &[
                r("/nope", None, None),
                r("/t", Some("y"), None),
                r("/t", Some("x"), Some(0)),
                r("/t", Some("v"), Some(5)),
            ],
            &chans,
        );
        assert_eq!(problems.len(), 4, "{problems:?}");
    }
}
