use super::ports::make_pub;
use super::*;
use crate::msg::ImuSample;
use crate::pipeline::model::Pipeline;

fn pipeline(name: &str) -> Pipeline {
    let text = format!(
        r#"[pipeline]
name = "{name}"
[channels.imu]
buffer = 64
[channels.fast]
type = "imu"
overflow = "drop_oldest"
[stages.src]
kind = "pattern_source"
outputs = {{ imu = "imu" }}
[stages.relay]
kind = "passthrough"
inputs = {{ in = "imu" }}
outputs = {{ out = "fast" }}
[stages.a]
kind = "stats_sink"
inputs = {{ x = "imu", y = "fast" }}
"#
    );
    Pipeline::parse(std::path::Path::new("t.toml"), &text, false, None).unwrap()
}

#[test]
fn channel_settings_follow_the_overflow_policy() {
    let p = pipeline("descs");
    let d = ChannelDesc::data(&p, "imu").unwrap();
    assert_eq!(d.service, "railnav/descs/imu");
    assert_eq!(
        (d.buffer, d.safe_overflow, d.internal_consumers),
        (64, false, 2)
    );
    assert_eq!(
        d.max_subscribers, 3,
        "block channel: consumers + 1 restart slot, no outsiders"
    );
    let f = ChannelDesc::data(&p, "fast").unwrap();
    assert!(f.safe_overflow);
    assert_eq!(f.max_subscribers, 1 + 8);
    let t = ChannelDesc::tap(&p, "imu").unwrap();
    assert_eq!(t.service, "railnav/descs/imu/tap");
    assert!(t.safe_overflow && t.internal_consumers == 0);
    let h = ChannelDesc::health(&p);
    assert_eq!(h.service, "railnav/descs/health");
    assert!(h.safe_overflow && h.max_publishers >= 2 * 3);
}

#[test]
fn open_channel_round_trip_and_type_check() {
    let name = format!("ut{}-rt", std::process::id());
    let p = pipeline(&name);
    let node = create_node(&node_name(&name, "unit")).unwrap();
    let d = ChannelDesc::data(&p, "imu").unwrap();
    let ch = open_channel::<ImuSample>(&node, &d).unwrap();
    let sub = ch.pubsub.subscriber_builder().create().unwrap();
    let pb = make_pub(&ch, &STOP).unwrap();
    let s = ImuSample {
        dt_s: 0.005,
        ..Default::default()
    };
    assert_eq!(pb.send(&s).unwrap(), 1);
    let got = sub.receive().unwrap().expect("sample");
    assert_eq!(got.payload().dt_s, 0.005);
    // a second participant with the same settings opens the same service
    let node2 = create_node(&node_name(&name, "unit2")).unwrap();
    assert!(open_channel::<ImuSample>(&node2, &d).is_ok());
    // the wrong payload type is refused before iceoryx2 is even asked
    let e = open_channel::<crate::msg::GnssFix>(&node, &d)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("carries imu"), "{e}");
}
