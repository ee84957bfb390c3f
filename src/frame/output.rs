//! Turning a frame's refinement results into the output messages: refined
//! detections, one status per detection, wireframe markers.

use super::{detection_message, Frame};
use crate::geometry::PoseEstimate;
use crate::msgs::builtin_interfaces::Duration;
use crate::msgs::geometry_msgs::{Point, Pose, Vector3};
use crate::msgs::georef_msgs::{RefinementStatus, SOURCE_DETECTION};
use crate::msgs::std_msgs::{ColorRGBA, Header};
use crate::msgs::vision_msgs::Detection3DArray;
use crate::msgs::visualization_msgs::{Marker, MarkerArray};
use crate::refine::{RefineError, Refinement};
use crate::status::StatusCode;

/// The messages one frame produces.
#[derive(Debug, Clone)]
pub struct FrameOutput {
    /// `/georef/refined`: the refined detections (only those refined), input header and ids.
    pub refined: Detection3DArray,
    /// `/georef/status`: one per detection and orphan cloud, failures included.
    pub statuses: Vec<RefinementStatus>,
    /// `/georef/markers`: a DELETEALL, then one wireframe box per refined detection.
    pub markers: MarkerArray,
}

/// Rotation angle (degrees) and translation distance (metres) from `a` to `b`.
pub fn pose_change(a: &PoseEstimate, b: &PoseEstimate) -> (f64, f64) {
    let r = a.rotation.transpose() * b.rotation;
    let cos = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    (
        cos.acos().to_degrees(),
        (b.translation - a.translation).norm(),
    )
}

/// Builds a frame's output messages from the refiner's results (one per
/// `frame.detections` entry, in order) and the frame's own failures.
pub fn frame_outputs(
    frame: &Frame,
    results: &[Result<Refinement, RefineError>],
    elapsed: std::time::Duration,
) -> FrameOutput {
    let elapsed = Duration::from(elapsed);
    let header = &frame.header;
    let mut refined = Detection3DArray {
        header: header.clone(),
        detections: vec![],
    };
    let mut statuses = Vec::new();
    let mut markers = MarkerArray {
        markers: vec![Marker {
            header: header.clone(),
            ns: "georef_refined".into(),
            action: Marker::DELETEALL,
            ..Default::default()
        }],
    };
    let status = |id: &str, class: &str, code: StatusCode, reason: &str| RefinementStatus {
        header: header.clone(),
        id: id.to_string(),
        class_id: class.to_string(),
        code: code as u8,
        reason: reason.to_string(),
        iterations: 0,
        rotation_change_deg: vec![],
        translation_change_m: vec![],
        elapsed,
        init_source: SOURCE_DETECTION,
        frames_since_detection: 0,
        fit_inlier_fraction: 0.0,
        fit_mean_distance_m: 0.0,
    };
    for (i, det) in frame.detections.iter().enumerate() {
        let score = frame.scores.get(i).copied().unwrap_or(0.0);
        match results.get(i) {
            Some(Ok(r)) => {
                let Some(last) = r.trajectory.last() else {
                    statuses.push(status(
                        &det.id,
                        &det.class,
                        StatusCode::Internal,
                        "refiner returned an empty trajectory",
                    ));
                    continue;
                };
                let (rot, trans): (Vec<f64>, Vec<f64>) = r
                    .trajectory
                    .windows(2)
                    .map(|w| pose_change(&w[0], &w[1]))
                    .unzip();
                let mut s = status(&det.id, &det.class, StatusCode::Ok, "");
                if let Some(fit) = r.fit.last() {
                    s.fit_inlier_fraction = f64::from(fit.inlier_fraction);
                    s.fit_mean_distance_m = f64::from(fit.mean_distance_m);
                }
                s.iterations = rot.len() as u32;
                s.rotation_change_deg = rot;
                s.translation_change_m = trans;
                statuses.push(s);
                refined.detections.push(detection_message(
                    header,
                    &det.id,
                    r.category.name(),
                    last,
                    score,
                ));
                markers
                    .markers
                    .push(box_marker(header, markers.markers.len() as i32, last));
            }
            Some(Err(e)) => statuses.push(status(&det.id, &det.class, e.code, &e.reason)),
            None => statuses.push(status(
                &det.id,
                &det.class,
                StatusCode::Internal,
                "refiner returned fewer results than detections",
            )),
        }
    }
    for f in &frame.failures {
        statuses.push(status(&f.id, &f.class, f.code, &f.reason));
    }
    FrameOutput {
        refined,
        statuses,
        markers,
    }
}

/// The 12 edges of a posed box as a LINE_LIST in the camera frame.
fn box_marker(header: &Header, id: i32, estimate: &PoseEstimate) -> Marker {
    let c = estimate.box_corners();
    // Corner index bits are the x, y, z signs: edges join corners one bit apart.
    let mut points = Vec::with_capacity(24);
    for a in 0..8usize {
        for bit in [1usize, 2, 4] {
            if a & bit == 0 {
                for p in [c[a], c[a | bit]] {
                    points.push(Point {
                        x: p.x,
                        y: p.y,
                        z: p.z,
                    });
                }
            }
        }
    }
    Marker {
        header: header.clone(),
        ns: "georef_refined".into(),
        id,
        type_: Marker::LINE_LIST,
        action: Marker::ADD,
        pose: Pose::default(),
        scale: Vector3 {
            x: 0.003,
            y: 0.0,
            z: 0.0,
        },
        color: ColorRGBA {
            r: 0.1,
            g: 0.9,
            b: 0.2,
            a: 1.0,
        },
        points,
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::test_util::{clouds, dets, est, info};
    use crate::frame::{parse_detection, Pairer};
    use nalgebra::Vector3 as V3;

    #[test]
    fn outputs_carry_ids_changes_and_failures() {
        let mut p = Pairer::new(4);
        p.push_camera_info(&info());
        p.push_clouds(clouds(5, &["a", "b", "orphan"]));
        let frame = p.push_detections(dets(5, &["a", "b"])).pop().unwrap();
        let mut moved = est();
        moved.translation.x += 0.03;
        moved.rotation =
            nalgebra::Rotation3::from_axis_angle(&V3::y_axis(), 10f64.to_radians()).into_inner();
        let results = vec![
            Ok(Refinement {
                id: "a".into(),
                category: crate::geometry::Category::Mug,
                trajectory: vec![est(), moved, moved],
                fit: vec![crate::refine::Fit::NONE; 3],
                points_in: 3,
                points_dropped: 0,
            }),
            Err(RefineError {
                id: "b".into(),
                code: StatusCode::UnknownClass,
                reason: "no prior".into(),
            }),
        ];
        let out = frame_outputs(&frame, &results, std::time::Duration::from_millis(1500));
        assert_eq!(out.refined.header, frame.header);
        assert_eq!(out.refined.detections.len(), 1);
        let parsed = parse_detection(&out.refined.detections[0]).unwrap();
        assert_eq!(
            (parsed.id.as_str(), parsed.class.as_str(), parsed.score),
            ("a", "mug", 0.8)
        );
        assert!((parsed.estimate.rotation - moved.rotation).abs().max() < 1e-9);
        let s: Vec<(&str, u8)> = out
            .statuses
            .iter()
            .map(|s| (s.id.as_str(), s.code))
            .collect();
        assert_eq!(
            s,
            vec![
                ("a", 0),
                ("b", StatusCode::UnknownClass as u8),
                ("orphan", StatusCode::NoDetection as u8)
            ]
        );
        assert_eq!(out.statuses[0].iterations, 2);
        assert!((out.statuses[0].rotation_change_deg[0] - 10.0).abs() < 1e-9);
        assert!((out.statuses[0].translation_change_m[0] - 0.03).abs() < 1e-12);
        assert_eq!(out.statuses[0].rotation_change_deg[1], 0.0);
        assert_eq!(out.statuses[1].reason, "no prior");
        assert_eq!(
            out.statuses[0].elapsed,
            Duration {
                sec: 1,
                nanosec: 500_000_000
            }
        );
        assert_eq!(out.markers.markers.len(), 2);
        assert_eq!(out.markers.markers[0].action, Marker::DELETEALL);
        assert_eq!(out.markers.markers[1].points.len(), 24);
        let dropped = frame.into_failed(StatusCode::Dropped, "overload");
        let out = frame_outputs(&dropped, &[], std::time::Duration::ZERO);
        let s: Vec<(&str, u8)> = out
            .statuses
            .iter()
            .map(|s| (s.id.as_str(), s.code))
            .collect();
        assert_eq!(
            s,
            vec![
                ("a", 9),
                ("b", 9),
                ("orphan", StatusCode::NoDetection as u8)
            ]
        );
        assert!(out.refined.detections.is_empty());
    }
}
