//! The world model's normalisation statistics (`norm_stats_relabel.json`, reference layout).

use std::path::Path;

use shm_types::limits::STATE_DIM;

use super::error::AdapterError;

/// The reference adds this to every std before dividing.
pub const STD_EPS: f64 = 1e-8;

/// Mean and std of the 8-d WM state (7 joints [rad] + closedness) and the 8-d WM action (5 Hz
/// deltas of the same). Normalised value = `(x − mean) / (std + 1e−8)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormStats {
    pub state_mean: [f64; STATE_DIM],
    pub state_std: [f64; STATE_DIM],
    pub action_mean: [f64; STATE_DIM],
    pub action_std: [f64; STATE_DIM],
}

impl NormStats {
    /// Normalised WM state component `c` of `x`.
    pub fn state_norm(&self, c: usize, x: f64) -> f32 {
        ((x - self.state_mean[c]) / (self.state_std[c] + STD_EPS)) as f32
    }

    /// Normalised WM action component `c` of the 5 Hz delta `a`.
    pub fn action_norm(&self, c: usize, a: f64) -> f32 {
        ((a - self.action_mean[c]) / (self.action_std[c] + STD_EPS)) as f32
    }

    /// The normalised WM action `[8]` of a frame in which nothing moved: `−μ/(σ + 1e−8)`, not 0
    /// (which is the mean action).
    pub fn no_motion_action_norm(&self) -> [f32; STATE_DIM] {
        std::array::from_fn(|c| self.action_norm(c, 0.0))
    }

    /// Identity normalisation (mean 0, std 1); the §7.3 golden vector uses it.
    pub fn identity() -> Self {
        Self {
            state_mean: [0.0; STATE_DIM],
            state_std: [1.0 - STD_EPS; STATE_DIM],
            action_mean: [0.0; STATE_DIM],
            action_std: [1.0 - STD_EPS; STATE_DIM],
        }
    }

    /// Reads `{"norm_stats": {"state": {"mean", "std"}, "actions": {"mean", "std"}}}`; other keys
    /// (e.g. quantiles) are ignored.
    pub fn from_json_file(path: &Path) -> Result<Self, AdapterError> {
        let text = Self::read_json_file(path)?;
        Self::from_json_str(&text).map_err(|reason| AdapterError::MalformedNormStats {
            path: path.to_path_buf(),
            reason,
        })
    }

    /// The file's text, for [`Self::from_json_str`].
    pub fn read_json_file(path: &Path) -> Result<String, AdapterError> {
        std::fs::read_to_string(path).map_err(|source| AdapterError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Parses the JSON text; the error string names the offending key.
    pub fn from_json_str(text: &str) -> Result<Self, String> {
        let root = serde_json::from_str::<UniqueKeys>(text)
            .map_err(|e| {
                if e.is_data() {
                    e.to_string()
                } else {
                    format!("not JSON: {e}")
                }
            })?
            .0;
        let stats = root.get("norm_stats").ok_or("missing key \"norm_stats\"")?;
        let vector = |group: &str, key: &str| -> Result<[f64; STATE_DIM], String> {
            let path = format!("norm_stats.{group}.{key}");
            let values = stats
                .get(group)
                .and_then(|g| g.get(key))
                .and_then(|v| v.as_array())
                .ok_or_else(|| format!("missing array {path}"))?;
            if values.len() != STATE_DIM {
                return Err(format!(
                    "{path} has {} values, expected {STATE_DIM}",
                    values.len()
                ));
            }
            let mut out = [0.0; STATE_DIM];
            for (i, v) in values.iter().enumerate() {
                // The planner normalises in f32: 1e39 is finite here and +inf there.
                out[i] = v
                    .as_f64()
                    .filter(|x| x.is_finite() && (*x as f32).is_finite())
                    .ok_or_else(|| format!("{path}[{i}] = {v} is not a finite f32 number"))?;
            }
            Ok(out)
        };
        let s = Self {
            state_mean: vector("state", "mean")?,
            state_std: vector("state", "std")?,
            action_mean: vector("actions", "mean")?,
            action_std: vector("actions", "std")?,
        };
        for (name, std) in [("state", &s.state_std), ("actions", &s.action_std)] {
            if let Some(i) = std.iter().position(|v| *v < 0.0) {
                return Err(format!("norm_stats.{name}.std[{i}] is negative"));
            }
        }
        Ok(s)
    }
}

/// A JSON value whose objects never repeat a key: serde_json's own `Value` keeps the last of
/// two equal keys silently.
struct UniqueKeys(serde_json::Value);

impl<'de> serde::Deserialize<'de> for UniqueKeys {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(UniqueKeysVisitor)
    }
}

struct UniqueKeysVisitor;

impl<'de> serde::de::Visitor<'de> for UniqueKeysVisitor {
    type Value = UniqueKeys;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E>(self, v: bool) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_i64<E>(self, v: i64) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_u64<E>(self, v: u64) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_f64<E>(self, v: f64) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_str<E>(self, v: &str) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_unit<E>(self) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(serde_json::Value::Null))
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<UniqueKeys, A::Error> {
        let mut out = Vec::new();
        while let Some(UniqueKeys(v)) = seq.next_element()? {
            out.push(v);
        }
        Ok(UniqueKeys(serde_json::Value::Array(out)))
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<UniqueKeys, A::Error> {
        let mut out = serde_json::Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if out.contains_key(&key) {
                return Err(serde::de::Error::custom(format!(
                    "duplicate key {key:?} in one object"
                )));
            }
            let UniqueKeys(v) = map.next_value()?;
            out.insert(key, v);
        }
        Ok(UniqueKeys(serde_json::Value::Object(out)))
    }
}

#[cfg(test)]
mod tests {
    use super::NormStats;

    fn stats(state_mean0: &str) -> String {
        format!(
            r#"{{"norm_stats":{{"state":{{"mean":[{state_mean0},0,0,0,0,0,0,0],"std":[1,1,1,1,1,1,1,1]}},"actions":{{"mean":[0,0,0,0,0,0,0,0],"std":[1,1,1,1,1,1,1,1]}}}}}}"#
        )
    }

    // 1e39 passed the f64 finiteness check and became +inf in the planner's f32 mean, so every
    // normalised state was -inf and every decision fell back.
    #[test]
    fn values_beyond_f32_are_refused_with_their_key() {
        let e = NormStats::from_json_str(&stats("1e39")).unwrap_err();
        assert!(e.contains("norm_stats.state.mean[0]"), "{e}");
        assert_eq!(
            NormStats::from_json_str(&stats("3e38")).unwrap().state_mean[0],
            3e38
        );
    }

    // serde_json keeps the last of two equal keys in an object: a second "mean" (or a second
    // "norm_stats") replaced the first silently, where another reader may take the first.
    #[test]
    fn a_key_twice_in_one_object_is_refused_naming_it() {
        let good = stats("0");
        let doubled_mean = good.replacen(
            r#""mean":[0,0,0,0,0,0,0,0]"#,
            r#""mean":[0,0,0,0,0,0,0,0],"mean":[5,0,0,0,0,0,0,0]"#,
            1,
        );
        let doubled_root = format!(r#"{},"norm_stats":{{}}}}"#, &good[..good.len() - 1]);
        for (text, key) in [(doubled_mean, "mean"), (doubled_root, "norm_stats")] {
            assert_ne!(text, good);
            let e = NormStats::from_json_str(&text).unwrap_err();
            assert!(e.contains(&format!("duplicate key \"{key}\"")), "{e}");
        }
        // The same key in different objects is no repetition.
        NormStats::from_json_str(&good).unwrap();
    }
}
