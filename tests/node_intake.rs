//! The node's intake over real DDS (in a private network namespace): pairing by each
//! half's own arrival, and every input sample accounted for in `/diagnostics`
//! (issue 14, items 6–8).

#[path = "node_support/mod.rs"]
mod support;

use georef::msgs::georef_msgs::RefinementStatus;
use georef::status::StatusCode;
use std::time::{Duration, Instant};
use support::*;

/// Every status received within `limit`, in order.
fn statuses(rig: &Rig, limit: Duration, until: impl Fn(&[RefinementStatus]) -> bool) -> Vec<RefinementStatus> {
    let mut got = Vec::new();
    let start = Instant::now();
    while start.elapsed() < limit && !until(&got) {
        match rig.status.take() {
            Ok(Some((s, _))) => got.push(s),
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    got
}

/// The counters of the next `/diagnostics` message (all from one message).
fn next_diagnostics(rig: &Rig, limit: Duration) -> Option<impl Fn(&str) -> u64> {
    let start = Instant::now();
    while start.elapsed() < limit {
        if let Ok(Some((d, _))) = rig.diagnostics.take() {
            let values: std::collections::BTreeMap<String, u64> =
                d.status.into_iter().flat_map(|s| s.values).filter_map(|kv| Some((kv.key, kv.value.parse().ok()?))).collect();
            return Some(move |k: &str| values.get(k).copied().unwrap_or(0));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

fn of<'a>(s: &'a [RefinementStatus], id: &str) -> Vec<&'a RefinementStatus> {
    s.iter().filter(|s| s.id == id).collect()
}

#[test]
fn halves_expire_by_their_own_arrival_and_every_sample_is_accounted_for() {
    if !enter_netns("halves_expire_by_their_own_arrival_and_every_sample_is_accounted_for") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (mut node, log) = start_node_with_random_model(dir.path(), &["pair_timeout_ms:=500", "diagnostics_period:=0.2"]);
    let rig = Rig::new();
    assert!(rig.wait_matched(Duration::from_secs(20)), "no DDS match:\n{}", std::fs::read_to_string(&log).unwrap());
    // wait_matched sent one camera_info.
    let mut sent_infos = 1u64;
    let mut sent_dets = 0u64;
    let mut sent_clouds = 0u64;

    // Item 6: a Detection3DArray superseded by another with the same stamp; the second
    // must time out after its own pairing wait, not linger until clouds come.
    let a = good_frame(1, "first", 1);
    let mut b = good_frame(1, "second", 1);
    b.dets.header = a.dets.header.clone();
    rig.dets.publish(a.dets.clone()).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let sent_b = Instant::now();
    rig.dets.publish(b.dets.clone()).unwrap();
    sent_dets += 2;
    let s = statuses(&rig, Duration::from_secs(5), |s| !of(s, "first-0").is_empty() && !of(s, "second-0").is_empty());
    let waited = sent_b.elapsed();
    assert_eq!(of(&s, "first-0").iter().map(|s| s.code).collect::<Vec<_>>(), [StatusCode::Timeout as u8], "{s:?}");
    assert!(of(&s, "first-0")[0].reason.contains("superseded"), "{s:?}");
    assert_eq!(of(&s, "second-0").iter().map(|s| s.code).collect::<Vec<_>>(), [StatusCode::Timeout as u8], "{s:?}");
    assert!(waited < Duration::from_secs(4), "the superseding array timed out only after {waited:?}");

    // Item 7: a lone array with a stamp far in the future, then a good frame whose
    // halves come 400 and 650 ms later: the good frame is refined, once.
    let mut stray = good_frame(2, "stray", 1);
    stray.dets.header.stamp.sec = 2_000_000_000;
    rig.dets.publish(stray.dets.clone()).unwrap();
    std::thread::sleep(Duration::from_millis(400));
    let good = good_frame(5, "good", 1);
    rig.clouds.publish(good.clouds.clone()).unwrap();
    std::thread::sleep(Duration::from_millis(250));
    rig.dets.publish(good.dets.clone()).unwrap();
    sent_dets += 2;
    sent_clouds += 1;
    let s = statuses(&rig, Duration::from_secs(20), |s| !of(s, "good-0").is_empty() && !of(s, "stray-0").is_empty());
    // Anything else about good-0 would come within the pairing wait.
    let mut s = s;
    s.extend(statuses(&rig, Duration::from_millis(1200), |_| false));
    assert_eq!(of(&s, "stray-0").iter().map(|s| s.code).collect::<Vec<_>>(), [StatusCode::Timeout as u8], "{s:?}");
    assert_eq!(of(&s, "good-0").iter().map(|s| s.code).collect::<Vec<_>>(), [StatusCode::Ok as u8], "{s:?}");

    // Item 8: a burst far faster than the intake's readers hold; whatever the reader's
    // keep-last history overwrites is counted, so received + lost + rejected equals
    // what was published.
    let info = good_frame(6, "burst", 1).info;
    let t = Instant::now();
    for _ in 0..2000 {
        rig.info.publish(info.clone()).unwrap();
    }
    sent_infos += 2000;
    eprintln!("burst of 2000 camera_info published in {:?}", t.elapsed());
    let sent = sent_infos + sent_dets + sent_clouds;
    let start = Instant::now();
    let mut last = (0, 0, 0);
    while start.elapsed() < Duration::from_secs(15) {
        if let Some(d) = next_diagnostics(&rig, Duration::from_secs(2)) {
            last = (d("samples_received"), d("samples_lost"), d("messages_rejected"));
            if last.0 + last.1 >= sent {
                break;
            }
        }
    }
    let (received, lost, rejected) = last;
    eprintln!("sent {sent}: received {received} (rejected {rejected}), lost {lost}");
    assert_eq!(received + lost, sent, "received {received} + lost {lost} != sent {sent} (rejected {rejected})");
    assert_eq!(rejected, 0);

    let (code, _) = node.signal_and_wait("TERM", Duration::from_secs(5));
    assert_eq!(code, Some(0), "{}", std::fs::read_to_string(&log).unwrap());
}

/// At start-up a frame can overtake the first camera_info (they travel on different
/// topics): a complete frame waits for it within the pairing wait, and only a frame
/// whose wait passes without any camera_info fails with NO_CAMERA_INFO.
#[test]
fn a_frame_before_the_first_camera_info_waits_for_it() {
    if !enter_netns("a_frame_before_the_first_camera_info_waits_for_it") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (mut node, log) = start_node_with_random_model(dir.path(), &["pair_timeout_ms:=500"]);
    let rig = Rig::new();
    assert!(rig.wait_matched_without_camera_info(Duration::from_secs(20)), "no DDS match:\n{}", std::fs::read_to_string(&log).unwrap());

    let lonely = good_frame(1, "lonely", 1);
    rig.clouds.publish(lonely.clouds.clone()).unwrap();
    rig.dets.publish(lonely.dets.clone()).unwrap();
    let s = statuses(&rig, Duration::from_secs(5), |s| !of(s, "lonely-0").is_empty());
    assert_eq!(of(&s, "lonely-0").iter().map(|s| s.code).collect::<Vec<_>>(), [StatusCode::NoCameraInfo as u8], "{s:?}");
    assert!(of(&s, "lonely-0")[0].reason.contains("camera_info"), "{s:?}");

    let early = good_frame(2, "early", 2);
    rig.clouds.publish(early.clouds.clone()).unwrap();
    rig.dets.publish(early.dets.clone()).unwrap();
    std::thread::sleep(Duration::from_millis(150));
    rig.info.publish(early.info.clone()).unwrap();
    let s = statuses(&rig, Duration::from_secs(10), |s| s.len() >= 2);
    let codes: Vec<(String, u8)> = s.iter().map(|s| (s.id.clone(), s.code)).collect();
    assert_eq!(codes, [("early-0".to_string(), StatusCode::Ok as u8), ("early-1".to_string(), StatusCode::Ok as u8)], "{s:?}");

    let (code, _) = node.signal_and_wait("TERM", Duration::from_secs(5));
    assert_eq!(code, Some(0), "{}", std::fs::read_to_string(&log).unwrap());
}
