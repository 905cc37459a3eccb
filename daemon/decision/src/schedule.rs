//! The decision record's schedule codes ([`weaver_log::record::schedule`]): the one mapping
//! between the model's [`ScheduleKind`] and the family a record names. A schedule's parameters
//! (power, steepness) are not in the record but in the attached model config.

use weaver_log::record::schedule;
use weaver_model::{ModelConfig, ScheduleKind};

/// The record's code of a schedule family.
pub fn schedule_code(kind: ScheduleKind) -> u32 {
    match kind {
        ScheduleKind::Linear => schedule::LINEAR,
        ScheduleKind::Cosine => schedule::COSINE,
        ScheduleKind::Power { .. } => schedule::POWER,
        ScheduleKind::Sigmoid { .. } => schedule::SIGMOID,
    }
}

/// The schedule a record's `code` names, with the parameters of the logged config `cfg`: the
/// config's own schedule when the families agree, the parameterless families otherwise; a
/// parameterised family the config does not carry is an error.
pub fn schedule_kind(code: u32, cfg: &ModelConfig) -> Result<ScheduleKind, String> {
    let kind = match (schedule::name(code), cfg.schedule) {
        (name, k) if name == schedule::name(schedule_code(k)) => k,
        ("linear", _) => ScheduleKind::Linear,
        ("cosine", _) => ScheduleKind::Cosine,
        (other, _) => {
            return Err(format!(
                "schedule {other} with parameters not in the config"
            ))
        }
    };
    Ok(kind)
}
