//! Promise: a broken pipeline file is rejected before anything starts, and
//! every error names the file, the line and the key.

use std::path::Path;

use railnav::pipeline::Pipeline;

const FILE: &str = "broken.toml";

/// Validate `text`; return the error message (panics if it is valid).
fn error_of(text: &str) -> String {
    match Pipeline::parse(Path::new(FILE), text, false, None) {
        Ok(_) => panic!("pipeline unexpectedly valid:\n{text}"),
        Err(e) => e.to_string(),
    }
}

fn assert_names(msg: &str, line: usize, key: &str, what: &str) {
    let prefix = format!("{FILE}:{line}: `{key}`");
    assert!(msg.contains(&prefix), "expected `{prefix}` in:\n{msg}");
    assert!(msg.contains(what), "expected `{what}` in:\n{msg}");
}

const GOOD: &str = r#"[pipeline]
name = "ok"

[stages.src]
kind = "pattern_source"
outputs = { imu = "imu" }
count = 10

[stages.relay]
kind = "passthrough"
inputs = { in = "imu" }
outputs = { out = "nav" }

[channels.nav]
type = "nav"

[stages.sink]
kind = "stats_sink"
inputs = { nav = "nav" }
"#;

#[test]
fn a_valid_file_is_accepted_with_resolved_kinds() {
    let p = Pipeline::parse(Path::new(FILE), GOOD, true, Some(&std::env::temp_dir())).unwrap();
    assert_eq!(p.stages.len(), 3);
    assert_eq!(p.channels["nav"].kind.name(), "nav");
    assert_eq!(p.channels["imu"].kind.name(), "imu");
    let sink = &p.stages[p.stage_index("sink").unwrap()];
    assert_eq!(sink.inputs[0].kind.name(), "nav");
    // sinks start first, sources last
    let order: Vec<&str> = p
        .start_order()
        .iter()
        .map(|&i| p.stages[i].name.as_str())
        .collect();
    assert_eq!(order, vec!["sink", "relay", "src"]);
}

#[test]
fn unknown_top_level_key_is_named() {
    let t = format!("{GOOD}\n[extra]\nx = 1\n");
    let line = t.lines().position(|l| l == "[extra]").unwrap() + 1;
    assert_names(&error_of(&t), line, "extra", "unknown key");
}

#[test]
fn unknown_pipeline_key_is_named() {
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\ntick = 10");
    assert_names(&error_of(&t), 3, "pipeline.tick", "unknown key");
}

#[test]
fn unknown_channel_key_is_named() {
    let t = GOOD.replace("type = \"nav\"", "type = \"nav\"\nbuffr = 10");
    let line = t.lines().position(|l| l.starts_with("buffr")).unwrap() + 1;
    assert_names(&error_of(&t), line, "channels.nav.buffr", "unknown key");
    assert_names(
        &error_of(&t),
        line,
        "channels.nav.buffr",
        "did you mean `buffer`?",
    );
}

#[test]
fn unknown_stage_setting_is_named_by_the_stage_builder() {
    let t = GOOD.replace("count = 10", "count = 10\ncuont = 5");
    let line = t.lines().position(|l| l.starts_with("cuont")).unwrap() + 1;
    let e = match Pipeline::parse(Path::new(FILE), &t, true, Some(&std::env::temp_dir())) {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    };
    assert_names(&e, line, "stages.src.cuont", "unknown key");
    assert_names(&e, line, "stages.src.cuont", "did you mean `count`?");
}

#[test]
fn a_missing_file_names_the_file_and_its_cause_once() {
    let e = Pipeline::load(Path::new("/nope/missing.toml"), false).unwrap_err();
    assert_eq!(
        e.to_string(),
        "cannot read pipeline file /nope/missing.toml: No such file or directory"
    );
}

#[test]
fn the_builder_gives_the_pipeline_the_file_describes() {
    use railnav::msg::MsgKind;
    use railnav::pipeline::model::{ChannelDecl, PipelineBuilder, StageDecl};
    let mut b = PipelineBuilder::new("ok");
    b.path(Path::new(FILE))
        .channel(ChannelDecl::new("nav").kind(MsgKind::Nav))
        .stage(
            StageDecl::new("src", "pattern_source")
                .output("imu", "imu")
                .setting("count", 10),
        )
        .stage(
            StageDecl::new("relay", "passthrough")
                .input("in", "imu")
                .output("out", "nav"),
        )
        .stage(StageDecl::new("sink", "stats_sink").input("nav", "nav"));
    let built = b.build().unwrap();
    let parsed = Pipeline::parse(Path::new(FILE), GOOD, false, None).unwrap();
    assert_eq!(built.to_toml(), parsed.to_toml());
    assert_eq!(
        format!("{:?}", built.channels),
        format!("{:?}", parsed.channels)
    );
}

#[test]
fn unknown_port_name_is_named() {
    let t = GOOD.replace(
        "outputs = { imu = \"imu\" }",
        "outputs = { imu = \"imu\", gyro = \"g\" }",
    );
    assert_names(
        &error_of(&t),
        6,
        "stages.src.outputs.gyro",
        "unknown output port `gyro`",
    );
}

#[test]
fn missing_input_channel_nobody_publishes() {
    let t = GOOD.replace(
        "inputs = { nav = \"nav\" }",
        "inputs = { nav = \"nav\", x = \"nobody\" }",
    );
    let line = t.lines().position(|l| l.contains("nobody")).unwrap() + 1;
    assert_names(
        &error_of(&t),
        line,
        "stages.sink.inputs.x",
        "missing input: channel `nobody` is not published by any stage",
    );
}

#[test]
fn missing_input_required_port_unconnected() {
    let t = r#"[pipeline]
name = "p"

[stages.src]
kind = "pattern_source"
outputs = { imu = "imu" }

[stages.sync]
kind = "timesync"
inputs = { gnss = "imu" }
outputs = { imu = "imu2" }
"#;
    let e = error_of(t);
    assert_names(
        &e,
        10,
        "stages.sync.inputs.imu",
        "missing input: required input port `imu`",
    );
}

#[test]
fn cycle_without_feedback_is_rejected() {
    let t = r#"[pipeline]
name = "p"

[stages.a]
kind = "passthrough"
inputs = { in = "y" }
outputs = { out = "x" }

[stages.b]
kind = "passthrough"
inputs = { in = "x" }
outputs = { out = "y" }

[channels.x]
type = "nav"
[channels.y]
type = "nav"
"#;
    let e = error_of(t);
    assert!(e.contains("cycle "), "{e}");
    assert!(
        e.contains("a -> b -> a") || e.contains("b -> a -> b"),
        "{e}"
    );
    assert!(e.contains("feedback"), "{e}");
    assert!(
        e.contains(&format!("{FILE}:6: `stages.a.inputs.in`"))
            || e.contains(&format!("{FILE}:11: `stages.b.inputs.in`")),
        "{e}"
    );
}

#[test]
fn channel_type_mismatch_between_publisher_and_consumer() {
    let t = r#"[pipeline]
name = "p"

[stages.src]
kind = "kfgins_source"
outputs = { imu = "imu", gnss = "gnss" }
imu_file = "imu.txt"

[stages.sync]
kind = "timesync"
inputs = { imu = "gnss" }
outputs = { imu = "out" }
"#;
    let e = error_of(t);
    assert_names(
        &e,
        11,
        "stages.sync.inputs.imu",
        "channel type mismatch: `gnss` carries gnss",
    );
    assert!(e.contains("expects imu"), "{e}");
}

#[test]
fn channel_type_mismatch_with_declared_type() {
    let t = GOOD.replace(
        "[channels.nav]\ntype = \"nav\"",
        "[channels.imu]\ntype = \"gnss\"\n[channels.nav]\ntype = \"nav\"",
    );
    let line = t.lines().position(|l| l == "type = \"gnss\"").unwrap() + 1;
    assert_names(
        &error_of(&t),
        line,
        "channels.imu.type",
        "channel type mismatch: declared gnss",
    );
}

#[test]
fn unknown_stage_kind_is_named() {
    let t = GOOD.replace("kind = \"passthrough\"", "kind = \"teleport\"");
    assert_names(
        &error_of(&t),
        10,
        "stages.relay.kind",
        "unknown stage kind `teleport`",
    );
}

#[test]
fn two_publishers_on_one_channel_are_rejected() {
    let t = format!(
        "{GOOD}\n[stages.src2]\nkind = \"pattern_source\"\noutputs = {{ imu = \"imu\" }}\n"
    );
    let line = t
        .lines()
        .collect::<Vec<_>>()
        .iter()
        .rposition(|l| l.starts_with("outputs = { imu"))
        .unwrap()
        + 1;
    assert_names(
        &error_of(&t),
        line,
        "stages.src2.outputs.imu",
        "already published by stage `src`",
    );
}

#[test]
fn out_of_range_tick_is_named() {
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\ntick_ms = 5");
    assert_names(&error_of(&t), 3, "pipeline.tick_ms", "10..=50");
}

#[test]
fn out_of_range_stall_and_ready_timeouts_are_named() {
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\nstall_timeout_ms = 10");
    assert_names(
        &error_of(&t),
        3,
        "pipeline.stall_timeout_ms",
        "500..=3600000",
    );
    let t = GOOD.replace(
        "name = \"ok\"",
        "name = \"ok\"\nready_timeout_ms = \"soon\"",
    );
    assert_names(
        &error_of(&t),
        3,
        "pipeline.ready_timeout_ms",
        "100..=600000",
    );
    let ok = GOOD.replace(
        "name = \"ok\"",
        "name = \"ok\"\nstall_timeout_ms = 2500\nready_timeout_ms = 400",
    );
    let p = Pipeline::parse(Path::new(FILE), &ok, false, None).unwrap();
    assert_eq!((p.stall_timeout_ms, p.ready_timeout_ms), (2500, 400));
}

#[test]
fn bad_overflow_value_is_named() {
    let t = GOOD.replace("type = \"nav\"", "type = \"nav\"\noverflow = \"sometimes\"");
    let line = t.lines().position(|l| l.starts_with("overflow")).unwrap() + 1;
    assert_names(
        &error_of(&t),
        line,
        "channels.nav.overflow",
        "\"block\", \"drop_oldest\" or \"drop_newest\"",
    );
}

#[test]
fn missing_input_file_is_named_at_its_setting() {
    let t = r#"[pipeline]
name = "p"

[stages.src]
kind = "kfgins_source"
outputs = { imu = "imu" }
imu_file = "/nonexistent/imu.txt"

[stages.sink]
kind = "stats_sink"
inputs = { imu = "imu" }
"#;
    let e = match Pipeline::parse(Path::new(FILE), t, true, Some(&std::env::temp_dir())) {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    };
    assert_names(
        &e,
        7,
        "stages.src.imu_file",
        "/nonexistent/imu.txt: cannot open",
    );
}

#[test]
fn toml_syntax_error_names_the_line() {
    let t = "[pipeline]\nname = \"p\"\n[stages.a\nkind = 1\n";
    let e = error_of(t);
    assert!(e.contains(&format!("{FILE}:3:")), "{e}");
    assert!(e.contains("TOML syntax error"), "{e}");
}

#[test]
fn all_problems_are_reported_at_once() {
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\nfoo = 1\nbar = 2");
    let e = error_of(&t);
    assert!(
        e.contains("pipeline.foo") && e.contains("pipeline.bar"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 2, "{e}");
}

#[test]
fn the_shipped_pipelines_are_valid() {
    for f in ["pipelines/demo.toml", "pipelines/live-view.toml"] {
        let p = Pipeline::load(Path::new(f), true).unwrap_or_else(|e| panic!("{e}"));
        assert!(!p.stages.is_empty());
    }
}

#[test]
fn cycle_through_a_feedback_port_is_accepted() {
    let t = r#"[pipeline]
name = "p"

[stages.src]
kind = "pattern_source"
outputs = { imu = "imu" }

[stages.mech]
kind = "passthrough"
inputs = { imu = "imu", correction = "corr" }
outputs = { out = "nav.ins" }
feedback = ["correction"]

[stages.filter]
kind = "passthrough"
inputs = { nav = "nav.ins" }
outputs = { out = "corr" }

[channels."nav.ins"]
type = "nav"
[channels.corr]
type = "nav"
"#;
    let p = Pipeline::parse(Path::new(FILE), t, true, Some(&std::env::temp_dir()))
        .unwrap_or_else(|e| panic!("{e}"));
    let m = &p.stages[p.stage_index("mech").unwrap()];
    assert!(m.inputs[1].feedback && !m.inputs[0].feedback);
    // the same loop without the declaration is a cycle error
    let e = error_of(&t.replace("feedback = [\"correction\"]\n", ""));
    assert!(e.contains("cycle"), "{e}");
}

#[test]
fn feedback_on_a_fixed_port_kind_is_rejected() {
    let t = GOOD.replace("count = 10", "count = 10\nfeedback = [\"imu\"]");
    assert_names(
        &error_of(&t),
        8,
        "stages.src.feedback",
        "only stages with wildcard inputs",
    );
}

/// docs/runtime.md lists every stage kind with its ports exactly as the
/// registry has them (`railnav stages`).
#[test]
fn a_bad_simulator_setting_names_its_own_line_and_a_hint() {
    // sim_source reads through its declaration, so its errors carry the key
    let text = r#"[pipeline]
name = "ok"

[stages.src]
kind = "sim_source"
outputs = { imu = "imu" }
sed = 3

[stages.sink]
kind = "stats_sink"
inputs = { imu = "imu" }
"#;
    let line = text.lines().position(|l| l.starts_with("sed")).unwrap() + 1;
    let e = match Pipeline::parse(Path::new(FILE), text, true, Some(&std::env::temp_dir())) {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    };
    assert_names(&e, line, "stages.src.sed", "did you mean `seed`?");
    let text = text.replace("sed = 3", "rate = \"fast\"");
    let e = match Pipeline::parse(Path::new(FILE), &text, true, Some(&std::env::temp_dir())) {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    };
    assert_names(&e, line, "stages.src.rate", "expected \"max\" or \"Nx\"");
}

#[test]
fn docs_list_every_stage_kind_as_the_registry_has_it() {
    let doc =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/runtime.md")).unwrap();
    let table = railnav::stages::kinds_table();
    assert!(
        doc.contains(&table),
        "docs/runtime.md's stage table is out of date: paste `railnav stages`:\n{table}"
    );
    for k in railnav::stages::kinds() {
        assert!(railnav::stages::spec(k).is_some(), "{k}");
        assert!(table.contains(&format!("| `{k}` |")), "{k}");
    }
    assert_eq!(railnav::stages::kinds().len(), 17);
}

#[test]
fn spin_settings_are_validated_and_named() {
    // default (docs/runtime.md): 500 µs, lead 100 µs; 0 = off
    let p = Pipeline::parse(Path::new(FILE), GOOD, false, None).unwrap();
    assert_eq!((p.spin_us, p.spin_lead_us), (500, 100));
    assert!(p.spin_config().enabled());
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\nspin_us = 0");
    let p = Pipeline::parse(Path::new(FILE), &t, false, None).unwrap();
    assert!(!p.spin_config().enabled());
    // out of range
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\nspin_us = 5");
    assert_names(
        &error_of(&t),
        3,
        "pipeline.spin_us",
        "0 (off) or an integer 10..=2000",
    );
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\nspin_us = 5000");
    assert_names(&error_of(&t), 3, "pipeline.spin_us", "10..=2000");
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\nspin_us = \"fast\"");
    assert_names(&error_of(&t), 3, "pipeline.spin_us", "10..=2000");
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\nspin_lead_us = -1");
    assert_names(&error_of(&t), 3, "pipeline.spin_lead_us", "0..=1000");
    // the lead must be shorter than the spin (named on the lead's line)
    let t = GOOD.replace(
        "name = \"ok\"",
        "name = \"ok\"\nspin_us = 200\nspin_lead_us = 200",
    );
    assert_names(
        &error_of(&t),
        4,
        "pipeline.spin_lead_us",
        "less than spin_us (200)",
    );
    // ... or on spin_us's line when the lead is the default
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\nspin_us = 100");
    assert_names(
        &error_of(&t),
        3,
        "pipeline.spin_lead_us",
        "less than spin_us (100)",
    );
    // a misspelt key stays an error
    let t = GOOD.replace("name = \"ok\"", "name = \"ok\"\nspin = 300");
    assert_names(&error_of(&t), 3, "pipeline.spin", "unknown key");
    // accepted
    let ok = GOOD.replace(
        "name = \"ok\"",
        "name = \"ok\"\nspin_us = 300\nspin_lead_us = 100",
    );
    let p = Pipeline::parse(Path::new(FILE), &ok, false, None).unwrap();
    assert_eq!((p.spin_us, p.spin_lead_us), (300, 100));
    let c = p.spin_config();
    assert!(c.enabled());
    assert_eq!((c.budget.as_micros(), c.lead.as_micros()), (300, 100));
}
