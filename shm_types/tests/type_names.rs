//! A published type name fixes what its message may carry, enum values included: a peer built
//! against an older name opens the service only while the names agree, so a new
//! `DecisionReason` must come with a new `PlanDecision` name, or an older plugin or Python
//! client opens the service and then refuses the first decision with the new reason at run time.

use iceoryx2::prelude::ZeroCopySend;
use shm_types::limits::REASON_COUNT;
use shm_types::PlanDecision;

/// Every `PlanDecision` name ever published, with the number of reasons it carries. Append a
/// row with the new name when a reason is added.
const REASONS_PER_NAME: &[(&str, usize)] = &[
    ("weaver.PlanDecision.v1", 11),
    ("weaver.PlanDecision.v2", 12),
    ("weaver.PlanDecision.v3", 13),
];

#[test]
fn the_decision_type_name_changes_with_the_reason_set() {
    // SAFETY: type_name only returns a static string.
    let name = unsafe { <PlanDecision as ZeroCopySend>::type_name() };
    let (_, reasons) = REASONS_PER_NAME
        .iter()
        .find(|(n, _)| *n == name)
        .unwrap_or_else(|| panic!("{name} is not in the table of published names"));
    assert_eq!(
        *reasons, REASON_COUNT,
        "{name} was published with {reasons} reasons; REASON_COUNT is {REASON_COUNT}: bump the name"
    );
    // The newest row is the current name, and every version added reasons.
    assert_eq!(REASONS_PER_NAME.last().unwrap().0, name);
    assert!(REASONS_PER_NAME.windows(2).all(|w| w[0].1 < w[1].1));
}
