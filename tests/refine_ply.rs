//! PLY reading and category priors: every supported encoding written here byte by
//! byte, and the malformed files a user may hand us.

use georef::geometry::ply::{parse_vertices, read_vertices, PlyError};
use georef::geometry::Category;
use georef::priors::{PriorError, Priors};
use std::io::Write;

const POINTS: [[f64; 3]; 3] = [[0.125, -0.25, 0.5], [-0.375, 0.0625, 0.25], [0.1, 0.2, -0.3]];

fn header(format: &str, count: usize, props: &str, extra: &str) -> Vec<u8> {
    format!("ply\nformat {format} 1.0\ncomment test\nelement vertex {count}\n{props}{extra}end_header\n").into_bytes()
}

fn assert_points(got: &[nalgebra::Point3<f64>], tol: f64) {
    assert_eq!(got.len(), POINTS.len());
    for (g, w) in got.iter().zip(POINTS) {
        for k in 0..3 {
            assert!((g[k] - w[k]).abs() <= tol, "{g:?} vs {w:?}");
        }
    }
}

#[test]
fn ascii_with_extra_properties_and_faces() {
    let mut f = header(
        "ascii",
        3,
        "property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty list uchar int idx\n",
        "element face 1\nproperty list uchar int vertex_indices\n",
    );
    for p in POINTS {
        f.extend(format!("{} {} {} 200 2 7 8\n", p[0], p[1], p[2]).bytes());
    }
    f.extend(b"3 0 1 2\n");
    assert_points(&parse_vertices(&f).unwrap(), 1e-7);
}

#[test]
fn binary_little_endian_float_with_skipped_properties() {
    let mut f = header(
        "binary_little_endian",
        3,
        "property float x\nproperty float y\nproperty float z\nproperty ushort flags\nproperty double quality\n",
        "",
    );
    for p in POINTS {
        for c in p {
            f.extend((c as f32).to_le_bytes());
        }
        f.extend(7u16.to_le_bytes());
        f.extend(0.5f64.to_le_bytes());
    }
    assert_points(&parse_vertices(&f).unwrap(), 1e-7);
}

#[test]
fn binary_little_endian_double() {
    let mut f = header("binary_little_endian", 3, "property double x\nproperty double y\nproperty double z\n", "");
    for p in POINTS {
        for c in p {
            f.extend(c.to_le_bytes());
        }
    }
    assert_points(&parse_vertices(&f).unwrap(), 0.0);
}

#[test]
fn binary_big_endian_with_an_element_before_the_vertices() {
    let mut f = b"ply\nformat binary_big_endian 1.0\nelement camera 1\nproperty list uchar float k\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    f.push(2);
    f.extend(1.5f32.to_be_bytes());
    f.extend(2.5f32.to_be_bytes());
    for p in POINTS {
        for c in p {
            f.extend((c as f32).to_be_bytes());
        }
    }
    assert_points(&parse_vertices(&f).unwrap(), 1e-7);
}

#[test]
fn truncated_binary_is_refused_before_reading() {
    let mut f = header("binary_little_endian", 3, "property float x\nproperty float y\nproperty float z\n", "");
    for p in POINTS {
        for c in p {
            f.extend((c as f32).to_le_bytes());
        }
    }
    f.truncate(f.len() - 5);
    let err = parse_vertices(&f).unwrap_err();
    assert!(matches!(err, PlyError::Truncated { available: 31, .. }), "{err}");
}

#[test]
fn absurd_vertex_count_is_refused_without_allocating() {
    let f = header(
        "binary_little_endian",
        usize::MAX / 2,
        "property float x\nproperty float y\nproperty float z\n",
        "",
    );
    assert!(matches!(parse_vertices(&f).unwrap_err(), PlyError::Truncated { .. }));
}

#[test]
fn truncated_ascii_is_an_error() {
    let mut f = header("ascii", 3, "property float x\nproperty float y\nproperty float z\n", "");
    f.extend(b"0.1 0.2 0.3\n0.1 0.2 0.3\n0.1 0.2\n");
    let err = parse_vertices(&f).unwrap_err();
    assert!(matches!(err, PlyError::Payload(_)), "{err}");
}

#[test]
fn bad_headers_are_errors_with_a_reason() {
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (b"PLX\nformat ascii 1.0\nend_header\n".to_vec(), "magic"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n".to_vec(), "no end_header"),
        (b"ply\nformat weird 1.0\nelement vertex 0\nend_header\n".to_vec(), "format"),
        (b"ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int i\nend_header\n".to_vec(), "no vertex"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n".to_vec(), "no z"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty int x\nproperty int y\nproperty int z\nend_header\n0 0 0\n".to_vec(), "int x"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\nproperty float y\nproperty float z\nend_header\n1 0 0 0\n".to_vec(), "list x"),
    ];
    for (bytes, what) in cases {
        match parse_vertices(&bytes) {
            Err(e) => assert!(!e.to_string().is_empty(), "{what}"),
            Ok(v) => panic!("{what}: accepted {v:?}"),
        }
    }
}

#[test]
fn missing_file_names_the_path() {
    let err = read_vertices(std::path::Path::new("/nonexistent/prior.ply")).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/prior.ply"), "{err}");
}

#[test]
fn priors_load_the_shipped_mean_shapes_and_refuse_bad_replacements() {
    let mut priors = Priors::load_dir(&Priors::shipped_dir()).unwrap();
    let before: Vec<_> = priors.get(Category::Mug).unwrap().to_vec();
    assert_eq!(before.len(), 1024);

    let dir = tempfile::tempdir().unwrap();
    // A model in millimetres is not a unit-box prior.
    let mm = dir.path().join("mm.ply");
    let mut f = std::fs::File::create(&mm).unwrap();
    f.write_all(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n10 20 30\n1 2 3\n").unwrap();
    let err = priors.set(Category::Mug, &mm).unwrap_err();
    assert!(matches!(err, PriorError::Invalid { .. }) && err.to_string().contains("unit box"), "{err}");
    // An unreadable file.
    let err = priors.set(Category::Mug, &dir.path().join("absent.ply")).unwrap_err();
    assert!(matches!(err, PriorError::Ply { .. }), "{err}");
    assert_eq!(priors.get(Category::Mug).unwrap(), &before[..], "the old prior is kept");

    // A good replacement is taken, in file order.
    let good = dir.path().join("good.ply");
    std::fs::write(&good, b"ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nend_header\n0.1 0.2 0.3\n-0.4 -0.5 0.5\n").unwrap();
    priors.set(Category::Mug, &good).unwrap();
    let p = priors.get(Category::Mug).unwrap();
    assert_eq!(p.len(), 2);
    assert!((p[1].y + 0.5).abs() < 1e-7);
}

#[test]
fn load_dir_fails_when_a_category_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(Priors::shipped_dir().join("mug.ply"), dir.path().join("mug.ply")).unwrap();
    let err = Priors::load_dir(dir.path()).unwrap_err();
    assert!(err.to_string().contains("bottle"), "{err}");
}

#[test]
fn ascii_with_crlf_line_ends_and_a_binary_list_in_the_vertex_element() {
    let crlf = b"ply\r\nformat ascii 1.0\r\nelement vertex 1\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\nend_header\r\n0.5 -0.5 0.25\r\n";
    assert_eq!(parse_vertices(crlf).unwrap(), vec![nalgebra::Point3::new(0.5, -0.5, 0.25)]);
    let mut f = header(
        "binary_little_endian",
        2,
        "property list uchar ushort tags\nproperty float x\nproperty float y\nproperty float z\n",
        "",
    );
    for (n, p) in [(2u8, POINTS[0]), (0u8, POINTS[1])] {
        f.push(n);
        for k in 0..n {
            f.extend(u16::from(k).to_le_bytes());
        }
        for c in p {
            f.extend((c as f32).to_le_bytes());
        }
    }
    let got = parse_vertices(&f).unwrap();
    assert_eq!(got.len(), 2);
    assert!((got[1].x - POINTS[1][0]).abs() < 1e-7);
}
