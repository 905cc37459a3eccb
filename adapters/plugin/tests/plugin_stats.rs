//! The plugin's counters: valid decisions without setpoints have their own counter, every
//! forwarded trajectory ends counted once (activated, refused or superseded), and the C
//! layout of `WeaverPluginStats` only grows at its end, with `weaver_plugin_stats` writing the
//! first layout's bytes only (a binary built against that header is not written past its struct)
//! and `weaver_plugin_stats_sized` as many as the caller has; and every `WEAVER_REFUSAL_*` /
//! `WEAVER_PLUGIN_*` constant of the header is the Rust code of the same name; the time base's
//! counters reach a C caller.

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use std::collections::BTreeMap;
use std::ffi::CString;
use std::mem::{offset_of, size_of};
use std::path::PathBuf;
use std::process::Command;

use adapters::ffi::{
    weaver_plugin_close, weaver_plugin_open, weaver_plugin_refusal_name,
    weaver_plugin_report_state, weaver_plugin_setpoint, weaver_plugin_stats,
    weaver_plugin_stats_sized,
};
use adapters::{PluginStats, PluginStatus, StateFault};
use safety_common::*;
use shm_types::limits::ARM_JOINTS;
use shm_types::{SetpointTrajectory, WeaverIpc};
use weaver_limits::safety::RefusalReason;

fn without_setpoints(seq: u64) -> Box<shm_types::PlanDecision> {
    let mut d = decision(seq, &zeroed::<SetpointTrajectory>());
    d.trajectory.n_samples = 0;
    d
}

#[test]
fn decisions_without_setpoints_are_counted_apart_from_refusals_and_trajectories() {
    let mut robot = Robot::new(HOME);
    let mut moves = Moves::default();
    let v1 = moves.start_at_rest(HOME, [0.1; 7], T0 + 2 * MS);
    robot.core.deliver(&decision(1, &v1), T0).unwrap();
    robot.run_ms(20);
    for seq in 2..=4 {
        let now = robot.t_ns;
        assert_eq!(robot.core.deliver(&without_setpoints(seq), now), Ok(()));
        robot.run_ms(3);
    }
    // Without setpoints but refused (a repeated sequence, a broken header): not counted there.
    let now = robot.t_ns;
    let stale = robot.core.deliver(&without_setpoints(4), now);
    assert_eq!(
        stale.map_err(|r| r.reason),
        Err(RefusalReason::StaleSequence)
    );
    let mut broken = without_setpoints(5);
    broken.header.magic ^= 1;
    let invalid = robot.core.deliver(&broken, now);
    assert_eq!(
        invalid.map_err(|r| r.reason),
        Err(RefusalReason::InvalidMessage)
    );
    let s = robot.run_ms(5);
    assert_eq!(s.status, PluginStatus::Tracking, "decision 1 still runs");
    let stats = robot.core.stats();
    assert_eq!(stats.decisions_without_setpoints, 3, "{stats:?}");
    assert_eq!(
        (
            stats.decisions_received,
            stats.decisions_rejected,
            stats.trajectories_forwarded
        ),
        (6, 2, 1),
        "{stats:?}"
    );
    assert_eq!(
        stats.decisions_received,
        stats.decisions_rejected + stats.trajectories_forwarded + stats.decisions_without_setpoints
    );
}

#[test]
fn a_trajectory_replaced_before_the_loop_took_it_is_counted_superseded() {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let mut moves = Moves::default();
    // Two decisions in one drain of the I/O thread: the loop never sees decision 1.
    let v1 = moves.start_at_rest(HOME, [0.1; 7], robot.t_ns + 2 * MS);
    let v2 = moves.start_at_rest(HOME, [0.2; 7], robot.t_ns + 3 * MS);
    let now = robot.t_ns;
    robot.core.deliver(&decision(1, &v1), now).unwrap();
    robot.core.deliver(&decision(2, &v2), now).unwrap();
    robot.run_ms(10);
    robot.run_until_holding(5);
    let stats = robot.core.stats();
    assert_eq!(
        (
            stats.trajectories_forwarded,
            stats.trajectories_activated,
            stats.switches_refused,
            stats.trajectories_superseded
        ),
        (2, 1, 0, 1),
        "{stats:?}"
    );
    assert_eq!(
        stats.trajectories_forwarded,
        stats.trajectories_activated + stats.switches_refused + stats.trajectories_superseded
    );

    // And one replaced while pending in the loop, as before.
    let now = robot.t_ns;
    let q = robot.last.unwrap().q_rad;
    let v3 = moves.start_at_rest(q, [0.05; 7], now + 20 * MS);
    robot.core.deliver(&decision(3, &v3), now).unwrap();
    robot.run_ms(2);
    let now = robot.t_ns;
    let v4 = moves.start_at_rest(q, [-0.05; 7], now + 2 * MS);
    robot.core.deliver(&decision(4, &v4), now).unwrap();
    robot.run_ms(10);
    robot.run_until_holding(5);
    let stats = robot.core.stats();
    assert_eq!(
        (stats.trajectories_activated, stats.trajectories_superseded),
        (2, 2),
        "{stats:?}"
    );
    assert_eq!(robot.core.feedback().active_decision_seq, 0);
    robot.assert_within_limits("superseded ones never ran");
}

/// Compiles `main_body` (the body of `main`) against `weaver_plugin.h` and returns what it prints.
fn c_probe(label: &str, main_body: &str) -> String {
    let include = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../include");
    let dir = std::env::temp_dir().join(format!("weaver_{label}_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = dir.join("probe.c");
    std::fs::write(
        &src,
        format!(
            "#include <stddef.h>\n#include <stdio.h>\n#include \"weaver_plugin.h\"\n\
             int main(void) {{\n{main_body}\n    return 0;\n}}\n"
        ),
    )
    .unwrap();
    let exe = dir.join("probe");
    let status = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror"])
        .arg(&src)
        .arg("-I")
        .arg(&include)
        .arg("-o")
        .arg(&exe)
        .status()
        .expect("cc runs");
    assert!(status.success(), "compiling the {label} probe failed");
    common::make_executable(&exe);
    let out = Command::new(&exe).output().unwrap();
    std::fs::remove_dir_all(&dir).ok();
    String::from_utf8(out.stdout).unwrap()
}

/// The C header's view of the struct: `sizeof`, the offsets and the first layout's size, printed
/// by a program compiled against `weaver_plugin.h`.
fn c_layout() -> Vec<usize> {
    c_probe(
        "stats_layout",
        r#"    printf("%zu %zu %zu %zu %zu %zu %zu %zu %zu %zu %zu %zu %zu\n",
           sizeof(WeaverPluginStats),
           offsetof(WeaverPluginStats, refusals_by_reason),
           offsetof(WeaverPluginStats, last_refusal_code),
           offsetof(WeaverPluginStats, active_decision_seq),
           offsetof(WeaverPluginStats, decisions_without_setpoints),
           offsetof(WeaverPluginStats, clock_glitches),
           offsetof(WeaverPluginStats, clock_resyncs),
           offsetof(WeaverPluginStats, cycles_skipped),
           offsetof(WeaverPluginStats, loop_rate_faults),
           offsetof(WeaverPluginStats, states_refused),
           offsetof(WeaverPluginStats, states_dq_zeroed),
           offsetof(WeaverPluginStats, last_state_fault),
           (size_t)WEAVER_PLUGIN_STATS_V1_SIZE);"#,
    )
    .split_whitespace()
    .map(|v| v.parse().unwrap())
    .collect()
}

/// `PositionOutsideLimits` → `POSITION_OUTSIDE_LIMITS` (a Rust variant's name as the header's).
fn upper_snake(camel: &str) -> String {
    let mut out = String::new();
    for (i, c) in camel.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_uppercase());
    }
    out
}

/// Every `#define WEAVER_REFUSAL_*` / `WEAVER_PLUGIN_*` of the header with the value a C compiler
/// gives it: name → value.
fn c_constants() -> BTreeMap<String, u64> {
    let header = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../include/weaver_plugin.h"),
    )
    .unwrap();
    let names: Vec<&str> = header
        .lines()
        .filter_map(|l| l.strip_prefix("#define "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|n| n.starts_with("WEAVER_REFUSAL_") || n.starts_with("WEAVER_PLUGIN_"))
        .filter(|n| *n != "WEAVER_PLUGIN_H")
        .collect();
    let body: String = names
        .iter()
        .map(|n| format!("    printf(\"{n} %llu\\n\", (unsigned long long)({n}));\n"))
        .collect();
    c_probe("constants", &body)
        .lines()
        .map(|l| {
            let (n, v) = l.split_once(' ').unwrap();
            (n.to_string(), v.parse().unwrap())
        })
        .collect()
}

/// Every status, from an exhaustive match: a new variant does not compile until it is listed.
fn all_statuses() -> [PluginStatus; 5] {
    match PluginStatus::NoTrajectory {
        PluginStatus::NoTrajectory
        | PluginStatus::Tracking
        | PluginStatus::HoldingEnd
        | PluginStatus::HoldingStale
        | PluginStatus::NoState => {}
    }
    [
        PluginStatus::NoTrajectory,
        PluginStatus::Tracking,
        PluginStatus::HoldingEnd,
        PluginStatus::HoldingStale,
        PluginStatus::NoState,
    ]
}

#[test]
fn the_header_constants_are_the_rust_codes() {
    let c = c_constants();
    let mut rust = BTreeMap::new();
    rust.insert("WEAVER_REFUSAL_NONE".to_string(), 0);
    rust.insert(
        "WEAVER_REFUSAL_CODES".to_string(),
        RefusalReason::CODES as u64,
    );
    for r in RefusalReason::ALL {
        let suffix = upper_snake(&format!("{r:?}"));
        // The C ABI's stable name is the constant's, lower-case.
        // SAFETY: a static NUL-terminated string.
        let c_name = unsafe { std::ffi::CStr::from_ptr(weaver_plugin_refusal_name(r.code())) };
        assert_eq!(c_name.to_str().unwrap(), suffix.to_ascii_lowercase());
        rust.insert(format!("WEAVER_REFUSAL_{suffix}"), u64::from(r.code()));
    }
    for s in all_statuses() {
        let name = format!("WEAVER_PLUGIN_{}", upper_snake(&format!("{s:?}")));
        rust.insert(name, s as u64);
    }
    for f in StateFault::ALL {
        let name = format!(
            "WEAVER_PLUGIN_STATE_FAULT_{}",
            upper_snake(&format!("{f:?}"))
        );
        rust.insert(name, f as u64);
    }
    rust.insert("WEAVER_PLUGIN_JOINTS".to_string(), ARM_JOINTS as u64);
    rust.insert(
        "WEAVER_PLUGIN_ABI_VERSION".to_string(),
        u64::from(adapters::ffi::ABI_VERSION),
    );
    rust.insert(
        "WEAVER_PLUGIN_STATS_V1_SIZE".to_string(),
        PluginStats::V1_SIZE as u64,
    );
    // Both ways: no constant missing from the header, none the Rust side does not have.
    assert_eq!(
        c, rust,
        "weaver_plugin.h against RefusalReason / PluginStatus"
    );
}

#[test]
fn the_c_struct_matches_and_only_grew_at_its_end() {
    // The first layout, written out: 7 counters, 15 reasons, code + pad, two sequences.
    assert_eq!(offset_of!(PluginStats, active_decision_seq), 192);
    assert_eq!(PluginStats::V1_SIZE, 200);
    assert_eq!(offset_of!(PluginStats, decisions_without_setpoints), 200);
    // Then the time base's counters.
    assert_eq!(offset_of!(PluginStats, clock_glitches), 208);
    assert_eq!(offset_of!(PluginStats, clock_resyncs), 216);
    // The loop rate's, then the published states'.
    assert_eq!(offset_of!(PluginStats, cycles_skipped), 224);
    assert_eq!(offset_of!(PluginStats, loop_rate_faults), 232);
    assert_eq!(offset_of!(PluginStats, states_refused), 240);
    assert_eq!(offset_of!(PluginStats, states_dq_zeroed), 248);
    assert_eq!(offset_of!(PluginStats, last_state_fault), 256);
    assert_eq!(size_of::<PluginStats>(), 264);
    let rust = vec![
        size_of::<PluginStats>(),
        offset_of!(PluginStats, refusals_by_reason),
        offset_of!(PluginStats, last_refusal_code),
        offset_of!(PluginStats, active_decision_seq),
        offset_of!(PluginStats, decisions_without_setpoints),
        offset_of!(PluginStats, clock_glitches),
        offset_of!(PluginStats, clock_resyncs),
        offset_of!(PluginStats, cycles_skipped),
        offset_of!(PluginStats, loop_rate_faults),
        offset_of!(PluginStats, states_refused),
        offset_of!(PluginStats, states_dq_zeroed),
        offset_of!(PluginStats, last_state_fault),
        PluginStats::V1_SIZE,
    ];
    assert_eq!(c_layout(), rust, "weaver_plugin.h against PluginStats");
}

#[test]
fn the_stats_calls_write_no_more_than_the_caller_has() {
    const FILL: u8 = 0xA5;
    let ipc = WeaverIpc::unique_for_test("stats-abi");
    let domain = CString::new(ipc.domain.clone()).unwrap();
    // SAFETY: a NUL-terminated domain name.
    let plugin = unsafe { weaver_plugin_open(domain.as_ptr()) };
    assert!(!plugin.is_null(), "weaver_plugin_open failed");
    let size = size_of::<PluginStats>();
    // A buffer larger than the struct; aligned for it.
    let mut buf = vec![[FILL; 8]; size / 8 + 4];
    let written = |buf: &[[u8; 8]]| -> usize {
        let bytes = buf.as_flattened();
        bytes.iter().position(|b| *b == FILL).unwrap_or(bytes.len())
    };
    let out = buf.as_mut_ptr().cast::<PluginStats>();
    // SAFETY: `plugin` is live and `buf` has more than `size` writable bytes.
    unsafe { weaver_plugin_stats(plugin, out) };
    // The counters are all 0 so far (no byte of them is FILL): what was written is exactly the
    // first layout.
    assert_eq!(written(&buf), PluginStats::V1_SIZE);
    for (n, expect) in [(100, 100), (size, size), (size + 16, size)] {
        buf.iter_mut().for_each(|w| *w = [FILL; 8]);
        let out = buf.as_mut_ptr().cast::<PluginStats>();
        // SAFETY: as above; `n` ≤ the buffer's size.
        let got = unsafe { weaver_plugin_stats_sized(plugin, out, n) };
        assert_eq!((got, written(&buf)), (size, expect), "out_size {n}");
    }
    // SAFETY: NULL handle / NULL output are tolerated.
    unsafe {
        assert_eq!(weaver_plugin_stats_sized(std::ptr::null(), out, size), 0);
        assert_eq!(
            weaver_plugin_stats_sized(plugin, std::ptr::null_mut(), size),
            0
        );
        weaver_plugin_close(plugin);
    }
}

#[test]
fn clock_glitches_and_resyncs_reach_a_c_caller() {
    let ipc = WeaverIpc::unique_for_test("stats-clock");
    let domain = CString::new(ipc.domain.clone()).unwrap();
    // SAFETY: a NUL-terminated domain name.
    let plugin = unsafe { weaver_plugin_open(domain.as_ptr()) };
    assert!(!plugin.is_null(), "weaver_plugin_open failed");
    let mut q = [0.0; ARM_JOINTS];
    let mut tick = |now: u64| {
        // SAFETY: live handle, 7 doubles each.
        unsafe {
            weaver_plugin_report_state(plugin, HOME.as_ptr(), [0.0; 7].as_ptr(), 0.0, now);
            weaver_plugin_setpoint(plugin, now, q.as_mut_ptr(), std::ptr::null_mut())
        }
    };
    for k in 0..5 {
        tick(T0 + k * MS);
    }
    // One error value, then a clock that jumped 10 s ahead for good.
    assert_eq!(tick(u64::MAX), PluginStatus::NoTrajectory as u32);
    for k in 6..20 {
        tick(T0 + 10_000 * MS + k * MS);
    }
    let mut stats = PluginStats::default();
    // SAFETY: live handle, a whole struct.
    let size = unsafe { weaver_plugin_stats_sized(plugin, &mut stats, size_of::<PluginStats>()) };
    assert_eq!(size, size_of::<PluginStats>());
    // The error value, the first two jumped readings; the third restarted the time base.
    assert_eq!(
        (stats.clock_glitches, stats.clock_resyncs),
        (3, 1),
        "{stats:?}"
    );
    // SAFETY: live handle, not used afterwards.
    unsafe { weaver_plugin_close(plugin) };
}
