//! The Python `ctypes` mirrors (`tools/python/weaver_client.py`) against the Rust definitions:
//! every struct's size, alignment and iceoryx2 type name, every field's offset and size, every
//! constant, and the config prefix, service names and QoS of a domain.

mod common;

use std::process::Command;

use common::{compare_struct, python, python_tool, rust_constants, rust_layouts, FieldLayout};
use serde_json::Value;
use shm_types::limits::{
    CHUNK_GRIPPER_MAX, CHUNK_GRIPPER_MIN, CHUNK_JOINT_COMMAND_MAX, MAX_LATENT_ABS,
    MAX_MEASURED_JOINT_RAD, MAX_MEASURED_JOINT_VELOCITY_RAD_S, MAX_TASK_EMBEDDING_ABS,
    MEASURED_GRIPPER_SLACK,
};
use shm_types::services::{Stream, DEFAULT_DOMAIN};
use shm_types::WeaverIpc;

fn python_layout(domain: &str) -> Value {
    let out = Command::new(python())
        .arg(python_tool("weaver_client.py"))
        .args(["layout", "--domain", domain])
        .output()
        .expect("run weaver_client.py");
    assert!(
        out.status.success(),
        "weaver_client.py layout failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("layout JSON")
}

#[test]
fn python_mirrors_match_rust_layout() {
    let py = python_layout(DEFAULT_DOMAIN);
    for rust in rust_layouts() {
        let s = &py["structs"][rust.name];
        assert!(
            s.is_object(),
            "weaver_client.py has no mirror of {}",
            rust.name
        );
        let fields: Vec<FieldLayout> = s["fields"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| FieldLayout {
                name: Box::leak(f[0].as_str().unwrap().to_string().into_boxed_str()),
                offset: f[1].as_u64().unwrap() as usize,
                size: f[2].as_u64().unwrap() as usize,
            })
            .collect();
        compare_struct(
            "Python",
            &rust,
            s["size"].as_u64().unwrap() as usize,
            s["align"].as_u64().unwrap() as usize,
            &fields,
        );
        assert_eq!(
            s["type_name"], rust.type_name,
            "Python type_name() of {}",
            rust.name
        );
    }
    assert_eq!(
        py["structs"].as_object().unwrap().len(),
        rust_layouts().len(),
        "extra Python mirrors"
    );
}

#[test]
fn python_constants_match_rust() {
    let py = python_layout(DEFAULT_DOMAIN);
    for (name, value) in rust_constants() {
        assert_eq!(
            py["constants"][name].as_u64(),
            Some(value),
            "Python constant {name}"
        );
    }
}

/// The command ranges `CandidateBatch::validate` enforces and the measured-state plausibility the
/// daemon's intake applies, which the client checks before it publishes (as `float`s: the layout
/// dump's `float_constants`); a different copy would pass what the daemon refuses.
#[test]
fn python_command_ranges_and_state_limits_match_rust() {
    let py = python_layout(DEFAULT_DOMAIN);
    for (name, value) in [
        (
            "CHUNK_JOINT_COMMAND_MAX",
            f64::from(CHUNK_JOINT_COMMAND_MAX),
        ),
        ("CHUNK_GRIPPER_MIN", f64::from(CHUNK_GRIPPER_MIN)),
        ("CHUNK_GRIPPER_MAX", f64::from(CHUNK_GRIPPER_MAX)),
        ("MAX_MEASURED_JOINT_RAD", MAX_MEASURED_JOINT_RAD),
        ("MEASURED_GRIPPER_SLACK", MEASURED_GRIPPER_SLACK),
        (
            "MAX_MEASURED_JOINT_VELOCITY_RAD_S",
            MAX_MEASURED_JOINT_VELOCITY_RAD_S,
        ),
        ("MAX_LATENT_ABS", f64::from(MAX_LATENT_ABS)),
        ("MAX_TASK_EMBEDDING_ABS", f64::from(MAX_TASK_EMBEDDING_ABS)),
    ] {
        assert_eq!(
            py["float_constants"][name].as_f64(),
            Some(value),
            "Python constant {name}"
        );
    }
}

#[test]
fn python_services_match_weaver_ipc() {
    let domain = "py_layout-1";
    let py = python_layout(domain);
    let ipc = WeaverIpc::new(domain).unwrap();
    assert_eq!(
        py["prefix"],
        ipc.config.global.prefix.to_string(),
        "config file prefix"
    );
    assert_eq!(py["prefix"], "weaver_py_layout-1_");
    assert_eq!(py["streams"].as_object().unwrap().len(), Stream::ALL.len());
    for stream in Stream::ALL {
        let s = &py["streams"][stream.suffix()];
        assert_eq!(
            s["data"],
            ipc.names.data(stream),
            "{stream:?} data service name"
        );
        assert_eq!(
            s["event"],
            ipc.names.event(stream),
            "{stream:?} event service name"
        );
        let qos = stream.qos();
        let q = &s["qos"];
        let pairs = [
            ("max_publishers", qos.max_publishers),
            ("max_subscribers", qos.max_subscribers),
            ("max_nodes", qos.max_nodes),
            ("subscriber_buffer", qos.subscriber_buffer),
            ("history", qos.history),
        ];
        for (key, value) in pairs {
            assert_eq!(q[key].as_u64(), Some(value as u64), "{stream:?} qos.{key}");
        }
    }
    let payloads = [
        (Stream::Frames, "LatentFrame"),
        (Stream::Task, "TaskEmbedding"),
        (Stream::Batches, "CandidateBatch"),
        (Stream::RobotState, "RobotState"),
        (Stream::Decisions, "PlanDecision"),
        (Stream::Status, "Status"),
    ];
    for (stream, payload) in payloads {
        assert_eq!(
            py["streams"][stream.suffix()]["payload"],
            payload,
            "{stream:?} payload type"
        );
    }
}
