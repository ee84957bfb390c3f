//! The ICP baseline on rendered REAL275 shapes: it keeps a correct pose, improves bad
//! ones, and fails bad detections one by one with the refiner's status codes.

use georef::geometry::{Category, PoseEstimate};
use georef::icp::{IcpConfig, IcpRefiner};
use georef::priors::Priors;
use georef::refine::{Detection, PoseRefiner, RefineOptions};
use georef::status::StatusCode;
use georef::synth::{Frame, ModelLibrary, ObjectModel, SceneConfig, SceneGenerator, Split};
use nalgebra::{Matrix3, Point3};
use std::io::Write;
use std::path::Path;
use std::sync::OnceLock;

fn library() -> &'static ModelLibrary {
    static LIB: OnceLock<ModelLibrary> = OnceLock::new();
    LIB.get_or_init(|| {
        ModelLibrary::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/nocs_models").as_ref()).unwrap()
    })
}

fn shipped_priors() -> Priors {
    Priors::load_dir(&Priors::shipped_dir()).unwrap()
}

/// Writes the instance's own shape as a unit-box prior (`p = x / size` per axis).
fn write_instance_prior(m: &ObjectModel, path: &Path) {
    let mut f = std::fs::File::create(path).unwrap();
    write!(
        f,
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        m.surfels.points.len()
    )
    .unwrap();
    for p in &m.surfels.points {
        for a in 0..3 {
            f.write_all(&((p[a] as f64 / m.size[a]) as f32).to_le_bytes()).unwrap();
        }
    }
}

/// Rotation error in degrees; for y-symmetric cases the angle between the y axes.
fn rot_err(a: &Matrix3<f64>, b: &Matrix3<f64>, symmetric: bool) -> f64 {
    if symmetric {
        let c = a.column(1).dot(&b.column(1)).clamp(-1.0, 1.0);
        c.acos().to_degrees()
    } else {
        let c = (((a.transpose() * b).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        c.acos().to_degrees()
    }
}

fn detections(f: &Frame) -> Vec<Detection> {
    f.objects
        .iter()
        .enumerate()
        .map(|(i, o)| Detection {
            id: format!("{}-{i}", f.index),
            class: o.category.name().into(),
            initial: o.initial,
            points: o.points.clone(),
        })
        .collect()
}

#[test]
fn from_the_ground_truth_of_a_noise_free_render_icp_stays_within_2mm_and_1deg() {
    let lib = library();
    let gen = SceneGenerator::new(lib, SceneConfig::noise_free(Split::Test, 21)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut checked = 0;
    for i in 0..3 {
        let f = gen.frame(i);
        for (o, det) in f.objects.iter().zip(detections(&f)) {
            // The instance's own shape as the prior: only then is the truth ICP's optimum.
            let model = lib.get(&o.instance).unwrap();
            let path = dir.path().join(format!("{}.ply", o.instance));
            write_instance_prior(model, &path);
            let mut priors = Priors::empty();
            priors.set(o.category, &path).unwrap();
            // Rigid, ending point-to-plane: the precise configuration, used here as a
            // measuring instrument for the render's consistency with the truth.
            let fine = IcpConfig { estimate_scale: false, point_to_point_final: 0.0, ..IcpConfig::default() };
            let icp = IcpRefiner::new(&priors, fine);
            let r = icp.refine_batch(&f.camera, &[det], &RefineOptions::default()).remove(0).unwrap();
            assert_eq!(r.trajectory.len(), 5);
            let last = r.trajectory.last().unwrap();
            let symmetric = o.category.is_y_symmetric() || o.handle_visible == Some(false);
            let dr = rot_err(&last.rotation, &o.gt.rotation, symmetric);
            let dt = (last.translation - o.gt.translation).norm();
            // A laptop's 1024 samples lie 12 mm apart on two flat faces: only their sparse
            // edges hold the slide along the faces, to about 3 mm.
            let tol = if o.category == Category::Laptop { 0.003 } else { 0.002 };
            assert!(dt < tol && dr < 1.0, "{}: moved {:.2} mm, {dr:.2}°", o.instance, dt * 1e3);
            checked += 1;
        }
    }
    assert!(checked >= 8, "only {checked} objects");
}

#[test]
fn with_the_mean_shape_priors_icp_improves_noisy_initial_estimates() {
    let lib = library();
    let gen = SceneGenerator::new(lib, SceneConfig { split: Split::Train, seed: 8, ..SceneConfig::default() }).unwrap();
    let icp = IcpRefiner::new(&shipped_priors(), IcpConfig::default());
    let (mut t0, mut t1, mut r0, mut r1, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..4 {
        let f = gen.frame(i);
        let res = icp.refine_batch(&f.camera, &detections(&f), &RefineOptions::default());
        for (o, r) in f.objects.iter().zip(res) {
            let last = *r.unwrap().trajectory.last().unwrap();
            let sym = o.category.is_y_symmetric() || o.handle_visible == Some(false);
            t0 += (o.initial.translation - o.gt.translation).norm();
            t1 += (last.translation - o.gt.translation).norm();
            r0 += rot_err(&o.initial.rotation, &o.gt.rotation, sym);
            r1 += rot_err(&last.rotation, &o.gt.rotation, sym);
            n += 1.0;
        }
    }
    assert!(n >= 10.0);
    assert!(t1 < 0.8 * t0, "mean translation error {:.1} -> {:.1} mm", t0 / n * 1e3, t1 / n * 1e3);
    assert!(r1 < r0, "mean rotation error {:.1} -> {:.1}°", r0 / n, r1 / n);
}

#[test]
fn bad_detections_fail_alone_with_the_refiners_status_codes() {
    let icp = IcpRefiner::new(&shipped_priors(), IcpConfig::default());
    let gen = SceneGenerator::new(library(), SceneConfig { seed: 3, ..SceneConfig::default() }).unwrap();
    let f = gen.frame(0);
    let good = detections(&f).remove(0);
    let with = |edit: &dyn Fn(&mut Detection)| {
        let mut d = good.clone();
        edit(&mut d);
        d
    };
    let batch = vec![
        with(&|d| d.class = "teapot".into()),
        with(&|d| d.points.clear()),
        with(&|d| d.points = vec![Point3::new(f32::NAN, 0.0, 1.0); 20]),
        with(&|d| d.initial.rotation[(0, 0)] = f64::NAN),
        with(&|d| d.initial.rotation = -Matrix3::identity()),
        with(&|d| d.initial.translation.z = -0.5),
        with(&|d| d.initial.size.y = 0.0),
        good.clone(),
    ];
    let res = icp.refine_batch(&f.camera, &batch, &RefineOptions::default());
    let codes: Vec<Option<StatusCode>> = res.iter().map(|r| r.as_ref().err().map(|e| e.code)).collect();
    use StatusCode::*;
    assert_eq!(
        codes,
        vec![Some(UnknownClass), Some(EmptyCloud), Some(EmptyCloud), Some(BadPose), Some(BadPose), Some(BadPose), Some(BadSize), None]
    );
    for r in &res[..7] {
        let e = r.as_ref().unwrap_err();
        assert_eq!(e.id, good.id);
        assert!(!e.reason.is_empty());
    }
    // Without a prior for the category: unknown class, with a reason.
    let none = IcpRefiner::new(&Priors::empty(), IcpConfig::default());
    let e = none.refine_batch(&f.camera, std::slice::from_ref(&good), &RefineOptions::default()).remove(0).unwrap_err();
    assert_eq!(e.code, UnknownClass);
    assert!(e.reason.contains("prior"), "{}", e.reason);
}

#[test]
fn results_are_reproducible_and_report_one_pose_per_iteration_group() {
    let icp = IcpRefiner::new(&shipped_priors(), IcpConfig::default());
    let gen = SceneGenerator::new(library(), SceneConfig { seed: 4, ..SceneConfig::default() }).unwrap();
    let f = gen.frame(1);
    let dets = detections(&f);
    let opts = RefineOptions { iterations: 3, seed: 9, first_step: 1 };
    let a = icp.refine_batch(&f.camera, &dets, &opts);
    let b = icp.refine_batch(&f.camera, &dets, &opts);
    assert_eq!(icp.name(), "icp");
    for ((ra, rb), d) in a.iter().zip(&b).zip(&dets) {
        let (ra, rb) = (ra.as_ref().unwrap(), rb.as_ref().unwrap());
        assert_eq!(ra.trajectory, rb.trajectory);
        assert_eq!(ra.trajectory.len(), 4);
        // The initial rotation is re-orthonormalized, nothing else changes.
        assert!((ra.trajectory[0].rotation - d.initial.rotation).amax() < 1e-9);
        assert_eq!((ra.trajectory[0].translation, ra.trajectory[0].size), (d.initial.translation, d.initial.size));
        assert_eq!(ra.id, d.id);
        assert_eq!(ra.category, d.class.parse::<Category>().unwrap());
        assert_eq!((ra.points_in, ra.points_dropped), (d.points.len(), 0));
    }
    // Zero iterations: the (checked) initial estimate only.
    let z = icp.refine_batch(&f.camera, &dets[..1], &RefineOptions { iterations: 0, seed: 0, first_step: 1 });
    let only: Vec<PoseEstimate> = z[0].as_ref().unwrap().trajectory.clone();
    assert_eq!(only.len(), 1);
    assert_eq!(only[0].translation, dets[0].initial.translation);
}
