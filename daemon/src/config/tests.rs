use super::*;

const MINIMAL: &str = r#"
    [model]
    config = "m/config.yaml"
    weights = "m/model.safetensors"
    norm_stats = "m/norm.json"
    [adapter]
    weights = "a/adapter.pth"
"#;

fn parse(text: &str) -> Result<DaemonConfig, ConfigError> {
    let dir = std::env::temp_dir().join(format!("weaverd-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Tests run in parallel threads of one process: each parse gets its own file.
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let path = dir.join(format!("c{n}.toml"));
    std::fs::write(&path, text).unwrap();
    DaemonConfig::from_file(&path)
}

#[test]
fn a_minimal_file_gets_the_documented_defaults_and_paths_resolve_beside_it() {
    let c = parse(MINIMAL).unwrap();
    assert_eq!(c.planner.max_candidates, 16);
    assert_eq!(c.planner.horizon_frames, 3);
    // Not set: the reference planner's S = 4, w = 0, whatever the model config says.
    assert_eq!(c.planner.denoise_steps, 4);
    assert_eq!(c.planner.stagger_width, 0);
    assert_eq!(c.planner.advantage_threshold, None);
    assert_eq!(c.adapter.setpoint_period_ns, 1_000_000);
    assert!(!c.runtime.mlockall && c.runtime.sched_fifo_priority.is_none());
    assert!(c.model.weights.is_absolute() && c.model.weights.ends_with("m/model.safetensors"));
}

#[test]
fn log_retention_is_off_by_default_and_parses() {
    let c = parse(MINIMAL).unwrap();
    assert_eq!((c.log.retain_mib, c.log.retain_hours), (0, 0));
    let c = parse(&format!(
        "{MINIMAL}\n[log]\nretain_mib = 100\nretain_hours = 24\n"
    ))
    .unwrap();
    assert_eq!((c.log.retain_mib, c.log.retain_hours), (100, 24));
}

#[test]
fn backend_defaults_to_cpu_and_parses_cuda_and_precision() {
    assert_eq!(parse(MINIMAL).unwrap().model.backend, ModelBackend::Cpu);
    let cuda = MINIMAL.replace(
        "norm_stats = \"m/norm.json\"",
        "norm_stats = \"m/norm.json\"\nbackend = \"cuda\"\nprecision = \"f32\"",
    );
    let c = parse(&cuda).unwrap();
    assert_eq!(c.model.backend, ModelBackend::Cuda);
    assert_eq!(c.model.precision, ModelPrecision::F32);
    let bad = MINIMAL.replace(
        "norm_stats = \"m/norm.json\"",
        "norm_stats = \"m/norm.json\"\nbackend = \"gpu\"",
    );
    let e = parse(&bad).unwrap_err().to_string();
    assert!(e.contains("gpu") && e.contains("cuda"), "{e}");
    assert_eq!(ModelBackend::parse("cuda"), Ok(ModelBackend::Cuda));
    assert!(ModelBackend::parse("rocm").is_err());
}

#[test]
fn out_of_range_settings_name_the_field() {
    let bad = format!("{MINIMAL}\n[planner]\nmax_candidates = 40\n");
    match parse(&bad) {
        Err(ConfigError::Invalid { field, .. }) => assert_eq!(field, "planner.max_candidates"),
        other => panic!("{other:?}"),
    }
    for (section, key, value) in [
        ("ipc", "status_period_ms", "0"),
        ("ipc", "status_period_ms", "9223372036854775807"),
        ("runtime", "worker_threads", "1000000"),
    ] {
        match parse(&format!("{MINIMAL}\n[{section}]\n{key} = {value}\n")) {
            Err(ConfigError::Invalid { field, .. }) => {
                assert_eq!(field, format!("{section}.{key}"))
            }
            other => panic!("{key} = {value}: {other:?}"),
        }
    }
    parse(&format!("{MINIMAL}\n[runtime]\nworker_threads = 256\n")).unwrap();
    let bad = format!("{MINIMAL}\n[ipc]\ndomain = \"no spaces allowed\"\n");
    assert!(matches!(
        parse(&bad),
        Err(ConfigError::Invalid {
            field: "ipc.domain",
            ..
        })
    ));
}

fn invalid_field(text: &str) -> (&'static str, String) {
    match parse(text) {
        Err(ConfigError::Invalid { field, message }) => (field, message),
        other => panic!("expected Invalid, got {other:?}"),
    }
}

// CPU_SET panics (index out of bounds) on a CPU >= CPU_SETSIZE, in the running daemon
// after --check-config passed.
#[test]
fn cpus_beyond_the_affinity_mask_are_refused_by_the_check() {
    for (key, value) in [("io_cpu", "1024"), ("compute_cpus", "[2, 1024]")] {
        let (field, message) = invalid_field(&format!("{MINIMAL}\n[runtime]\n{key} = {value}\n"));
        assert_eq!(field, format!("runtime.{key}"));
        assert!(message.contains("1024"), "{message}");
    }
    let c = parse(&format!(
        "{MINIMAL}\n[runtime]\nio_cpu = 1023\ncompute_cpus = [0, 1023]\n"
    ))
    .unwrap();
    assert_eq!(c.runtime.io_cpu, Some(1023));
}

// Each of these passed the check and then planned nothing: 1e300 ms saturated the margin to
// u64::MAX ns (every decision a fallback at once), 1e-7 ms rounded an age or a window to 0 ns.
#[test]
fn time_settings_that_round_to_zero_or_saturate_are_refused() {
    for (key, value) in [
        ("deadline_margin_ms", "1e300"),
        ("deadline_margin_ms", "60000.0"),
        ("max_frame_age_ms", "1e-7"),
        ("max_frame_age_ms", "1e300"),
        ("max_robot_state_age_ms", "1e-7"),
        ("max_robot_state_age_ms", "1e300"),
        ("max_deadline_ahead_ms", "1e-7"),
    ] {
        let (field, message) = invalid_field(&format!("{MINIMAL}\n[planner]\n{key} = {value}\n"));
        assert_eq!(field, format!("planner.{key}"), "{key} = {value}");
        assert!(message.contains(" ms is outside"), "{message}");
    }
    parse(&format!(
        "{MINIMAL}\n[planner]\ndeadline_margin_ms = 0.0\nmax_frame_age_ms = 1.0\nmax_robot_state_age_ms = 1.0\n"
    ))
    .unwrap();
}

#[test]
fn the_stagger_key_keeps_its_toml_name() {
    // The Rust field is `stagger_width` (one name across model, planner and log); the TOML
    // key stays `stagger`, so existing configuration files keep working.
    let c = parse(&format!("{MINIMAL}\n[planner]\nstagger = 2\n")).unwrap();
    assert_eq!(c.planner.stagger_width, 2);
    let renamed = format!("{MINIMAL}\n[planner]\nstagger_width = 2\n");
    assert!(matches!(parse(&renamed), Err(ConfigError::Parse { .. })));
}

#[test]
fn unknown_keys_are_rejected_not_ignored() {
    let bad = format!("{MINIMAL}\n[planner]\nmax_candidate = 4\n");
    assert!(matches!(parse(&bad), Err(ConfigError::Parse { .. })));
}

// `[planner] stagger` sized the CUDA backend's host schedule buffer (rows = S + w·(h − 1) + 1)
// with nothing bounding it in the check: 2^40 asked for 24 TiB, 2^63 − 1 overflowed.
#[test]
fn a_stagger_beyond_the_planner_limit_is_refused_by_the_check() {
    for value in ["65537", "1099511627776", "9223372036854775807"] {
        let (field, message) = invalid_field(&format!("{MINIMAL}\n[planner]\nstagger = {value}\n"));
        assert_eq!(field, "planner.stagger", "{value}");
        assert!(message.contains(value), "{message}");
    }
    let c = parse(&format!("{MINIMAL}\n[planner]\nstagger = 65536\n")).unwrap();
    assert_eq!(c.planner.stagger_width, 65536);
}

// The logger got `rotate_mib << 20`, which dropped the high bits: 2^44 became 0 bytes (refused
// later as "rotate_bytes must be > 0", a key the file does not have), 2^44 + 1 a silent 1 MiB,
// and 0 a silent 1 MiB.
#[test]
fn rotate_sizes_that_do_not_convert_to_bytes_are_refused_naming_the_key() {
    for value in ["0", "1048577", "17592186044416", "17592186044417"] {
        let (field, message) = invalid_field(&format!("{MINIMAL}\n[log]\nrotate_mib = {value}\n"));
        assert_eq!(field, "log.rotate_mib", "{value}");
        assert!(message.contains(value), "{message}");
    }
    for value in [1, 1_048_576] {
        let c = parse(&format!("{MINIMAL}\n[log]\nrotate_mib = {value}\n")).unwrap();
        assert_eq!(c.log.rotate_mib, value);
    }
}

#[test]
fn a_setpoint_period_the_plugin_refuses_is_a_config_error() {
    // The plugin validates against its default limits (one period: 1 ms); the daemon's own
    // range (0.1–100 ms) would pass 2 ms, and every trajectory would then be refused.
    let plugin = adapters::PluginConfig::default().trajectory;
    assert_eq!(
        plugin,
        weaver_limits::safety::TrajectoryLimits::default(),
        "the check reads the plugin's limits"
    );
    let with =
        |extra: &str| parse(&MINIMAL.replace("[adapter]\n", &format!("[adapter]\n{extra}\n")));
    for period in [2_000_000u64, 999_999, 4_000_000] {
        let e = with(&format!("setpoint_period_ns = {period}")).unwrap_err();
        assert!(
            matches!(
                e,
                ConfigError::Invalid {
                    field: "adapter.setpoint_period_ns",
                    ..
                }
            ),
            "{period}: {e}"
        );
        assert!(e.to_string().contains("simulated_clock"), "{e}");
        // A lockstep simulator opts out.
        let c = with(&format!(
            "setpoint_period_ns = {period}\nsimulated_clock = true"
        ))
        .unwrap();
        assert_eq!(c.adapter.setpoint_period_ns, period);
    }
    let c = with("setpoint_period_ns = 1000000").unwrap();
    assert!(!c.adapter.simulated_clock);
    assert_eq!(c.adapter.setpoint_period_ns, plugin.period_min_ns);
}

#[test]
fn without_overrides_the_reference_planners_steps_and_stagger_apply() {
    // A released config.yaml with the package's val_steps 16 and stagger 1 (training and
    // evaluation settings): the reference planner's steering forces S = 4, w = 0 for every
    // checkpoint, so a TOML without `denoise_steps` / `stagger` plans with those, and the keys
    // override them. Taking the config's values planned 18 staggered evaluations instead of 4.
    let dir = std::env::temp_dir().join(format!("weaverd-steps-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("m")).unwrap();
    let asset = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tools/assets/weaver-tiny-steer/config.yaml"
    );
    let yaml = std::fs::read_to_string(asset)
        .unwrap()
        .replace("val_steps: 4", "val_steps: 16")
        .replace("pyramid_stagger_width: 0", "pyramid_stagger_width: 1");
    assert!(yaml.contains("val_steps: 16") && yaml.contains("pyramid_stagger_width: 1"));
    let without_stagger: String = yaml
        .lines()
        .filter(|l| !l.contains("pyramid_stagger_width"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(dir.join("m/config.yaml"), &yaml).unwrap();
    let toml = dir.join("weaverd.toml");
    let resolved = |extra: &str| {
        std::fs::write(&toml, format!("{MINIMAL}\n[planner]\n{extra}\n")).unwrap();
        let c = DaemonConfig::from_file(&toml).unwrap();
        let (cfg, _) = crate::app::model_config(&c).unwrap();
        (cfg.val_steps, cfg.stagger)
    };
    assert_eq!(resolved(""), (4, 0));
    assert_eq!(resolved("denoise_steps = 8\nstagger = 1"), (8, 1));
    // A config without the stagger key gets the planner's 0, not the package default 1.
    std::fs::write(dir.join("m/config.yaml"), &without_stagger).unwrap();
    assert_eq!(resolved(""), (4, 0));

    // The same file nested under `defaults:` (the reference loader accepts it): the settings go
    // into that namespace. Written at the top level, they were ignored: (16, 1) and (16, 1).
    let nested: String = std::iter::once("defaults:\n".to_string())
        .chain(yaml.lines().map(|l| format!("  {l}\n")))
        .collect();
    std::fs::write(dir.join("m/config.yaml"), &nested).unwrap();
    assert_eq!(resolved(""), (4, 0));
    assert_eq!(resolved("denoise_steps = 8\nstagger = 1"), (8, 1));

    // An empty `inference:` section (YAML null) takes the planner's stagger, not the reference
    // default 1 (the section was skipped as not a mapping).
    let empty_inference: String = without_stagger
        .lines()
        .filter(|l| !l.starts_with("  ") || !in_section(&without_stagger, l, "inference:"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert!(
        empty_inference.contains("inference:\n"),
        "{empty_inference}"
    );
    std::fs::write(dir.join("m/config.yaml"), &empty_inference).unwrap();
    assert_eq!(resolved(""), (4, 0));

    // Both namespaces at once is ambiguous (the converter and the model took different ones).
    std::fs::write(dir.join("m/config.yaml"), format!("{yaml}{nested}")).unwrap();
    std::fs::write(&toml, format!("{MINIMAL}\n")).unwrap();
    let c = DaemonConfig::from_file(&toml).unwrap();
    let e = crate::app::model_config(&c).unwrap_err().to_string();
    assert!(e.contains("keep one namespace"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Whether `line` of `text` lies inside the top-level `section` (its indented body).
fn in_section(text: &str, line: &str, section: &str) -> bool {
    let mut inside = false;
    for l in text.lines() {
        if !l.starts_with(' ') {
            inside = l == section;
        }
        if std::ptr::eq(l, line) {
            return inside;
        }
    }
    false
}

// The advantage scores `horizon_frames` imagined frames while the executor executed a fixed 9
// control steps (3 frames): `--horizon 5` ranked motion in frames 4–5 that was never executed,
// `--horizon 1` looked at one frame of a three-frame execution. The reference ties them
// (h = H = exec_len, 3·h steps executed).
#[test]
fn the_scored_horizon_and_the_executed_steps_must_agree() {
    for h in [1, 2, 4, 5] {
        let (field, message) =
            invalid_field(&format!("{MINIMAL}\n[planner]\nhorizon_frames = {h}\n"));
        assert_eq!(field, "planner.horizon_frames", "{h}");
        assert!(
            message.contains(&format!("executed_steps = {}", 3 * h)),
            "{message}"
        );
    }
    let c = parse(&format!(
        "{MINIMAL}executed_steps = 6\n[planner]\nhorizon_frames = 2\n"
    ))
    .unwrap();
    assert_eq!((c.planner.horizon_frames, c.adapter.executed_steps), (2, 6));
    let c = parse(MINIMAL).unwrap();
    assert_eq!((c.planner.horizon_frames, c.adapter.executed_steps), (3, 9));
    // 15 steps of 66.7 ms at 1 ms do not fit one trajectory with its stop: refused by the span.
    let (field, _) = invalid_field(&format!(
        "{MINIMAL}executed_steps = 15\n[planner]\nhorizon_frames = 5\n"
    ));
    assert_eq!(field, "adapter.control_step_ns");
}

// Each of these passed the check: the kernel clamped the nice value or refused the priority
// (the daemon only warned and ran without real-time priority), a rotation of 0 s became one
// file per second, an hour of simulated write delay per flush hung a stop past systemd's
// timeout, and a schedule typo was reported against the model's config file.
#[test]
fn out_of_range_runtime_log_and_schedule_settings_are_refused() {
    for (section, key, value, field) in [
        ("runtime", "compute_nice", "40", "runtime.compute_nice"),
        ("runtime", "compute_nice", "-21", "runtime.compute_nice"),
        (
            "runtime",
            "sched_fifo_priority",
            "0",
            "runtime.sched_fifo_priority",
        ),
        (
            "runtime",
            "sched_fifo_priority",
            "100",
            "runtime.sched_fifo_priority",
        ),
        ("log", "rotate_s", "0", "log.rotate_s"),
        (
            "log",
            "simulate_write_delay_ms",
            "3600000",
            "log.simulate_write_delay_ms",
        ),
        ("planner", "schedule", "\"cosin\"", "planner.schedule"),
    ] {
        let (got, message) = invalid_field(&format!("{MINIMAL}\n[{section}]\n{key} = {value}\n"));
        assert_eq!(got, field, "{key} = {value}: {message}");
    }
    for (section, key, value) in [
        ("runtime", "compute_nice", "19"),
        ("runtime", "sched_fifo_priority", "99"),
        ("log", "rotate_s", "1"),
        ("planner", "schedule", "\"cosine\""),
    ] {
        parse(&format!("{MINIMAL}\n[{section}]\n{key} = {value}\n"))
            .unwrap_or_else(|e| panic!("{key} = {value}: {e}"));
    }
}

// What the host must offer: CPUs the process may run on (the kernel pinned silently to what was
// left), a log directory and an iceoryx2 root this user can use.
#[test]
fn host_problems_name_missing_cpus_and_unusable_directories() {
    let dir = std::env::temp_dir().join(format!("weaverd-host-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let fine = parse(&format!(
        "{MINIMAL}\n[log]\ndir = \"{}\"\n[ipc]\nroot = \"{}\"\n",
        dir.join("log/nested").display(),
        dir.join("root").display()
    ))
    .unwrap();
    assert!(
        fine.host_problems().is_empty(),
        "{:?}",
        fine.host_problems()
    );
    let bad = parse(&format!(
        "{MINIMAL}\n[runtime]\ncompute_cpus = [0, 1023]\n[log]\ndir = \"{}\"\n[ipc]\nroot = \"{}\"\n",
        file.join("log").display(),
        file.display()
    ))
    .unwrap();
    let fields: Vec<&str> = bad
        .host_problems()
        .iter()
        .map(|p| match p {
            ConfigError::Invalid { field, .. } => *field,
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(fields, ["runtime.compute_cpus", "log.dir", "ipc.root"]);
    let _ = std::fs::remove_dir_all(&dir);
}
