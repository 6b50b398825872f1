//! Each validation rule, on a pipeline built with the builder.

use super::builder::{ChannelDecl, PipelineBuilder, StageDecl};
use super::{Overflow, Pipeline, PipelineError, TransportKind};
use crate::msg::MsgKind;

fn src(name: &str, channel: &str) -> StageDecl {
    StageDecl::new(name, "pattern_source").output("imu", channel)
}

fn sink(name: &str, channel: &str) -> StageDecl {
    StageDecl::new(name, "stats_sink").input("in", channel)
}

fn build(stages: Vec<StageDecl>, channels: Vec<ChannelDecl>) -> Result<Pipeline, PipelineError> {
    let mut b = PipelineBuilder::new("t");
    for c in channels {
        b.channel(c);
    }
    for s in stages {
        b.stage(s);
    }
    b.build()
}

/// The single problem of an invalid pipeline: (key, message).
fn problem(stages: Vec<StageDecl>, channels: Vec<ChannelDecl>) -> (String, String) {
    let e = build(stages, channels).expect_err("pipeline unexpectedly valid");
    assert_eq!(e.problems.len(), 1, "{e}");
    (e.problems[0].key.clone(), e.problems[0].message.clone())
}

#[test]
fn a_valid_graph_resolves_wildcard_ports_to_the_channel_kind() {
    let p = build(vec![src("a", "x"), sink("b", "x")], vec![]).unwrap();
    assert_eq!(p.channels["x"].kind, MsgKind::Imu);
    assert_eq!(p.channels["x"].publisher, (0, 0));
    assert_eq!(p.channels["x"].consumers, vec![(1, 0)]);
    assert_eq!(p.stages[1].inputs[0].kind, MsgKind::Imu);
    assert_eq!(p.start_order(), vec![1, 0]);
}

#[test]
fn unknown_kinds_are_rejected() {
    let (key, msg) = problem(vec![StageDecl::new("a", "warp_drive")], vec![]);
    assert_eq!(key, "stages.a.kind");
    assert!(msg.contains("unknown stage kind `warp_drive`"), "{msg}");
}

#[test]
fn unknown_ports_are_rejected() {
    let (key, msg) = problem(
        vec![
            StageDecl::new("a", "pattern_source")
                .output("imu", "x")
                .output("gyro", "y"),
            sink("b", "x"),
        ],
        vec![],
    );
    assert_eq!(key, "stages.a.outputs.gyro");
    assert!(msg.contains("unknown output port `gyro`"), "{msg}");
}

#[test]
fn port_and_channel_types_must_match() {
    let (key, msg) = problem(
        vec![
            src("a", "x"),
            StageDecl::new("t", "timesync")
                .input("imu", "x")
                .input("gnss", "x")
                .output("imu", "y"),
            sink("b", "y"),
        ],
        vec![],
    );
    assert_eq!(key, "stages.t.inputs.gnss");
    assert!(msg.contains("channel type mismatch"), "{msg}");
    let (key, _) = problem(
        vec![src("a", "x"), sink("b", "x")],
        vec![ChannelDecl::new("x").kind(MsgKind::Gnss)],
    );
    assert_eq!(key, "channels.x.type");
}

#[test]
fn required_ports_must_be_connected() {
    let (key, msg) = problem(vec![StageDecl::new("a", "pattern_source")], vec![]);
    assert_eq!(key, "stages.a.outputs.imu");
    assert!(msg.contains("required output port `imu`"), "{msg}");
}

#[test]
fn consumed_channels_must_be_published() {
    let (key, msg) = problem(vec![sink("b", "nobody")], vec![]);
    assert_eq!(key, "stages.b.inputs.in");
    assert!(msg.contains("not published by any stage"), "{msg}");
    let (key, _) = problem(
        vec![src("a", "x"), sink("b", "x")],
        vec![ChannelDecl::new("y")],
    );
    assert_eq!(key, "channels.y");
}

#[test]
fn one_publisher_per_channel() {
    let (key, msg) = problem(vec![src("a", "x"), src("b", "x"), sink("c", "x")], vec![]);
    assert_eq!(key, "stages.b.outputs.imu");
    assert!(msg.contains("already published by stage `a`"), "{msg}");
}

#[test]
fn health_is_reserved() {
    let (key, _) = problem(vec![src("a", "health")], vec![]);
    assert_eq!(key, "stages.a.outputs.imu");
}

#[test]
fn the_wildcard_type_must_be_inferable() {
    let (key, msg) = problem(
        vec![
            src("a", "x"),
            StageDecl::new("p", "passthrough")
                .input("i", "x")
                .output("o", "y"),
            sink("b", "y"),
        ],
        vec![],
    );
    assert_eq!(key, "stages.p.outputs.o");
    assert!(
        msg.contains("cannot infer the type of channel `y`"),
        "{msg}"
    );
}

fn relay(name: &str, a: &str, b: &str) -> StageDecl {
    StageDecl::new(name, "passthrough")
        .input("i", a)
        .output("o", b)
}

#[test]
fn a_cycle_is_rejected_unless_a_declared_feedback_input_closes_it() {
    let loop_ = || {
        vec![
            src("s", "x"),
            StageDecl::new("p", "passthrough")
                .input("i", "x")
                .input("back", "z")
                .output("o", "y"),
            relay("q", "y", "z"),
        ]
    };
    let typed = || {
        ["y", "z"]
            .iter()
            .map(|c| ChannelDecl::new(*c).kind(MsgKind::Imu))
            .collect::<Vec<_>>()
    };
    let (key, msg) = problem(loop_(), typed());
    assert!(msg.starts_with("cycle p -> q -> p"), "{msg}");
    assert_eq!(key, "stages.p.inputs.back");
    let mut stages = loop_();
    stages[1] = stages[1].clone().feedback("back");
    build(stages, typed()).unwrap();
}

#[test]
fn the_mech_filter_correction_loop_is_a_declared_feedback() {
    let p = build(
        vec![
            src("imu", "imu"),
            StageDecl::new("mech", "mech")
                .input("imu", "imu")
                .input("correction", "filter.correction")
                .output("nav_ins", "nav.ins"),
            StageDecl::new("filter", "filter")
                .input("nav_ins", "nav.ins")
                .output("correction", "filter.correction"),
        ],
        vec![],
    )
    .unwrap();
    assert!(p.stages[1].inputs[1].feedback);
    assert_eq!(p.start_order(), vec![2, 1, 0]);
}

#[test]
fn record_true_synthesizes_a_recorder_of_those_channels() {
    let p = build(
        vec![src("src", "a"), sink("record", "a")],
        vec![ChannelDecl::new("a").record(true)],
    )
    .unwrap();
    let rec = &p.stages[2];
    assert_eq!(
        (rec.name.as_str(), rec.kind.as_str()),
        ("record_", "recorder")
    );
    assert!(rec.synthesized);
    assert_eq!(rec.inputs[0].channel, "a");
    assert_eq!(p.consumers_of("a"), 2);
}

#[test]
fn the_model_round_trips_through_its_file() {
    let mut b = PipelineBuilder::new("rt");
    b.path(std::path::Path::new("/tmp/rt.toml"))
        .transport(TransportKind::Inproc)
        .settings_mut()
        .spin_us = 0;
    b.channel(
        ChannelDecl::new("a")
            .record(true)
            .buffer(7)
            .overflow(Overflow::DropNewest),
    )
    .channel(ChannelDecl::new("b").kind(MsgKind::Imu))
    .stage(
        src("src", "a")
            .setting("count", 10)
            .setting("rate_hz", 200.0),
    )
    .stage(
        StageDecl::new("p", "passthrough")
            .input("i", "a")
            .output("o", "b")
            .feedback("i"),
    )
    .stage(sink("sink", "b"));
    let p = b.build().unwrap();
    let text = p.to_toml();
    let q = Pipeline::parse(&p.path, &text, false, None).unwrap();
    let shape = |p: &Pipeline| {
        format!(
            "{} {:?} {} {:?} {:?}",
            p.name,
            p.transport,
            p.spin_us,
            p.channels,
            p.stages
                .iter()
                .map(|s| (
                    &s.name,
                    &s.kind,
                    &s.settings,
                    &s.inputs,
                    &s.outputs,
                    s.synthesized
                ))
                .collect::<Vec<_>>()
        )
    };
    assert_eq!(shape(&p), shape(&q), "{text}");
}
