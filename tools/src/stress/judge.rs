//! What makes a stress row fail: the deadline contract every scenario must meet (a decision for
//! every batch, received by its deadline, nothing unexpected) and what each scenario must show
//! to have produced its fault at all.

use super::table::Row;
use super::{
    Scenario, BURST_BATCHES, MALFORMED_EVERY, SLOW_LOG_DELAY_MS, SLOW_LOG_QUEUE, TIGHT_DEADLINE_MS,
};
use crate::sim::synth::Damage;
use shm_types::DecisionReason as R;

/// Judges `row`, its counters complete, as a run of `scenario`: adds its problems, its notes
/// and whether the scenario's condition was produced.
pub fn judge(scenario: Scenario, row: &mut Row) {
    contract(row);
    expectations(scenario, row);
}

/// What every scenario must show.
fn contract(row: &mut Row) {
    let s = &row.stats;
    let mut problems = Vec::new();
    // Without batches, or without any decision, every other check holds vacuously.
    if s.batches_sent == 0 {
        problems.push("no batch was sent: the run tested nothing".to_string());
    } else if s.decisions == 0 {
        problems.push(format!(
            "{} batches sent, no decision received",
            s.batches_sent
        ));
    }
    if s.late > 0 {
        problems.push(format!(
            "{} decisions received after their deadline ({} of them published after it by the \
             daemon's own stamp)",
            s.late, s.late_published
        ));
    }
    if row.lost > 0 {
        problems.push(format!("{} batches got no decision", row.lost));
    }
    if s.unexpected > 0 {
        problems.push(format!(
            "{} decisions the simulator did not expect (invalid, a second one for a batch, or \
             one for a batch never sent)",
            s.unexpected
        ));
    }
    row.problems.extend(problems);
    if s.foreign > 0 {
        let note = format!(
            "{} decisions answered a dead predecessor's batches (received by the daemon before \
             this client's first): not this client's, not counted",
            s.foreign
        );
        row.notes.push(note);
    }
}

/// What each scenario must show beyond the contract.
fn expectations(scenario: Scenario, row: &mut Row) {
    let stats = row.stats.clone();
    match scenario {
        Scenario::Malformed => {
            if stats.malformed_sent == 0 {
                row.problems.push(format!(
                    "no malformed batch was sent (one in {MALFORMED_EVERY}): the run is too short"
                ));
            }
            for kind in Damage::ALL {
                if stats.malformed_sent > 0 && stats.malformed_by_kind[kind as usize] == 0 {
                    row.problems.push(format!(
                        "no malformed batch of kind {} was sent",
                        kind.name()
                    ));
                }
            }
            let invalid = stats.by_reason[R::FallbackInvalidInput as usize];
            if invalid != stats.malformed_sent {
                row.problems.push(format!(
                    "{} malformed batches sent, {invalid} fallback_invalid_input decisions",
                    stats.malformed_sent
                ));
            }
        }
        // No batch at all is already the contract's problem.
        Scenario::Burst if (1..BURST_BATCHES).contains(&stats.batches_sent) => {
            row.problems.push(format!(
                "{} batches sent, fewer than one burst of {BURST_BATCHES}",
                stats.batches_sent
            ));
        }
        Scenario::TightDeadlines | Scenario::CpuHogs => {
            let served =
                stats.by_reason[R::Best as usize] + stats.by_reason[R::BestDegraded as usize];
            // Reported, not judged: how much imagination survives depends on the machine's share
            // for us (issue 13 asks for at least half of the cpu-hogs decisions).
            let load = match scenario {
                Scenario::TightDeadlines => format!("deadline {TIGHT_DEADLINE_MS} ms"),
                _ => "CPU hogs".to_string(),
            };
            row.notes.push(format!(
                "{load}: {served} of {} decisions still carried a model choice",
                stats.decisions
            ));
            // Flagged, not failed: a machine that computes within the deadline is no fault.
            if scenario == Scenario::TightDeadlines
                && stats.by_reason[R::FallbackDeadline as usize] == 0
            {
                row.not_produced = Some(format!(
                    "no decision was a deadline fallback: every compute fit the {TIGHT_DEADLINE_MS} \
                     ms deadline on this machine, so the row says nothing about missed computes"
                ));
            }
        }
        Scenario::SlowLogDisk => {
            if row.log_dropped == 0 {
                row.problems.push(
                    "the throttled log disk dropped nothing: the scenario did not fill the queues"
                        .into(),
                );
            }
            row.notes.push(format!(
                "logger stalls {SLOW_LOG_DELAY_MS} ms before every flush, {SLOW_LOG_QUEUE} decision \
                 slots: records are dropped and counted, decisions stay on time"
            ));
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::stats::{DecisionStats, DecisionTiming};
    use shm_types::DecisionReason as R;

    /// A row whose `n` batches all got an on-time decision of `reason`.
    fn served(n: u64, reason: R) -> Row {
        let mut stats = DecisionStats {
            batches_sent: n,
            ..Default::default()
        };
        for _ in 0..n {
            stats.record(Some(reason), &DecisionTiming::new(1_000, 0, 500, 600));
        }
        Row {
            stats,
            log_dropped: 1,
            ..Row::default()
        }
    }

    // A simulator that sent nothing (a run too short for one batch) or got nothing back
    // tested nothing: whatever the scenario, the row must not pass.
    #[test]
    fn a_run_without_batches_or_without_decisions_fails_every_scenario() {
        for scenario in Scenario::ALL {
            let mut row = Row::default();
            judge(scenario, &mut row);
            assert!(!row.passed(), "{}: {:?}", scenario.name(), row.notes);
            let mut row = Row::default();
            row.stats.batches_sent = 3;
            judge(scenario, &mut row);
            assert!(
                row.problems.iter().any(|p| p.contains("no decision")),
                "{}: {:?}",
                scenario.name(),
                row.problems
            );
        }
    }

    #[test]
    fn a_nominal_run_with_every_batch_served_on_time_passes() {
        let mut row = served(5, R::Best);
        judge(Scenario::Nominal, &mut row);
        assert!(row.passed(), "{:?}", row.problems);
    }

    // Judged at the simulator's receipt: the daemon's stamp can be in time for a decision
    // that reached the client after its deadline.
    #[test]
    fn a_decision_received_after_its_deadline_fails_the_row_though_stamped_in_time() {
        let mut row = served(2, R::Best);
        row.stats
            .record(Some(R::Best), &DecisionTiming::new(1_000, 0, 999, 1_001));
        row.stats.batches_sent += 1;
        judge(Scenario::Nominal, &mut row);
        assert!(
            row.problems
                .iter()
                .any(|p| p.contains("after their deadline")),
            "{:?}",
            row.problems
        );
    }

    #[test]
    fn a_duplicate_or_unexpected_decision_fails_the_row() {
        let mut row = served(4, R::Best);
        row.stats.decisions += 1;
        row.stats.unexpected = 1;
        judge(Scenario::Nominal, &mut row);
        assert!(
            row.problems
                .iter()
                .any(|p| p.contains("1 decisions the simulator did not expect")),
            "{:?}",
            row.problems
        );
    }

    #[test]
    fn the_malformed_scenario_needs_every_kind_of_damage_answered() {
        // Nothing malformed sent: the scenario did not run.
        let mut row = served(4, R::Best);
        judge(Scenario::Malformed, &mut row);
        assert!(
            row.problems
                .iter()
                .any(|p| p.contains("no malformed batch")),
            "{:?}",
            row.problems
        );
        // One kind only, though each was answered.
        let mut row = served(4, R::FallbackInvalidInput);
        row.stats.malformed_sent = 4;
        row.stats.malformed_by_kind = [4, 0, 0];
        judge(Scenario::Malformed, &mut row);
        let missing: Vec<_> = row.problems.iter().filter(|p| p.contains("kind")).collect();
        assert_eq!(missing.len(), 2, "{:?}", row.problems);
        assert!(missing[0].contains("candidate_count") && missing[1].contains("bad_magic"));
        // Every kind, each answered by the typed fallback.
        let mut row = served(3, R::FallbackInvalidInput);
        row.stats.malformed_sent = 3;
        row.stats.malformed_by_kind = [1, 1, 1];
        judge(Scenario::Malformed, &mut row);
        assert!(row.passed(), "{:?}", row.problems);
    }

    #[test]
    fn a_burst_run_shorter_than_one_burst_fails() {
        let mut row = served(BURST_BATCHES - 1, R::FallbackDeadline);
        judge(Scenario::Burst, &mut row);
        assert!(
            row.problems.iter().any(|p| p.contains("one burst")),
            "{:?}",
            row.problems
        );
        let mut row = served(BURST_BATCHES, R::FallbackDeadline);
        judge(Scenario::Burst, &mut row);
        assert!(row.passed(), "{:?}", row.problems);
    }

    // A machine fast enough to compute within the tight deadline passes without the
    // condition: flagged on the row, not failed.
    #[test]
    fn tight_deadlines_without_a_deadline_fallback_is_flagged_not_produced() {
        let mut row = served(3, R::Best);
        judge(Scenario::TightDeadlines, &mut row);
        assert!(row.passed(), "{:?}", row.problems);
        assert!(row.not_produced.is_some());
        let mut row = served(3, R::FallbackDeadline);
        judge(Scenario::TightDeadlines, &mut row);
        assert_eq!(row.not_produced, None);
    }

    #[test]
    fn the_cpu_hogs_row_reports_how_many_decisions_kept_a_model_choice() {
        let mut row = served(20, R::Best);
        for (reason, n) in [(R::BestDegraded, 3), (R::FallbackDeadline, 2)] {
            for _ in 0..n {
                row.stats
                    .record(Some(reason), &DecisionTiming::new(1_000, 0, 500, 600));
            }
            row.stats.batches_sent += n;
        }
        judge(Scenario::CpuHogs, &mut row);
        assert_eq!(
            row.notes,
            vec!["CPU hogs: 23 of 25 decisions still carried a model choice".to_string()]
        );
        assert!(row.problems.is_empty(), "{:?}", row.problems);
    }
}
