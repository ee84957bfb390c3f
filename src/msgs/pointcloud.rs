//! PointCloud2 ↔ `Vec<Point3<f32>>`: the x, y, z channels, whatever the layout.
//!
//! Publishers differ in field order, offsets, float width, padding, row padding and byte
//! order; the decoder accepts all of them but validates the layout against the data
//! before touching (or allocating for) a single point, so a corrupt message is refused
//! with a reason instead of being read out of bounds or turned into garbage.

use super::sensor_msgs::{PointCloud2, PointField};
use super::std_msgs::Header;
use nalgebra::Point3;

/// Why a PointCloud2 cannot be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CloudError {
    /// No field of that name.
    #[error("PointCloud2 has no field {0:?}")]
    MissingField(&'static str),
    /// Two fields share the name.
    #[error("PointCloud2 has field {0:?} more than once")]
    DuplicateField(String),
    /// x, y or z is not FLOAT32/FLOAT64, or has no element.
    #[error("PointCloud2 field {name:?} has datatype {datatype} and count {count}; x, y and z must be FLOAT32 (7) or FLOAT64 (8) with count >= 1")]
    UnsupportedCoordinate {
        /// The field.
        name: String,
        /// Its datatype.
        datatype: u8,
        /// Its count.
        count: u32,
    },
    /// A datatype outside the PointField constants, so its extent is unknown.
    #[error("PointCloud2 field {name:?} has undefined datatype {datatype}")]
    UnknownDatatype {
        /// The field.
        name: String,
        /// Its datatype.
        datatype: u8,
    },
    /// A field reaches past the end of the point record.
    #[error("PointCloud2 field {name:?} spans bytes {start}..{end}, past point_step {point_step}")]
    FieldPastPointStep {
        /// The field.
        name: String,
        /// Its first byte.
        start: u64,
        /// One past its last byte.
        end: u64,
        /// The record size.
        point_step: u32,
    },
    /// Two fields share bytes.
    #[error("PointCloud2 fields {a:?} and {b:?} overlap")]
    OverlappingFields {
        /// One field.
        a: String,
        /// The other.
        b: String,
    },
    /// Points but a zero-sized record.
    #[error("PointCloud2 has {points} points but point_step 0")]
    ZeroPointStep {
        /// width × height.
        points: u64,
    },
    /// A row shorter than its points.
    #[error(
        "PointCloud2 row_step {row_step} is less than width {width} × point_step {point_step}"
    )]
    RowStepTooSmall {
        /// Bytes per row.
        row_step: u32,
        /// Points per row.
        width: u32,
        /// Bytes per point.
        point_step: u32,
    },
    /// Less data than the header promises.
    #[error("PointCloud2 needs {needed} bytes (row_step × height) but carries {actual}")]
    DataTooShort {
        /// row_step × height.
        needed: u64,
        /// data length.
        actual: usize,
    },
}

/// Where x, y and z sit in each record and how wide they are.
#[derive(Debug, Clone, Copy)]
struct XyzLayout {
    offsets: [usize; 3],
    float64: [bool; 3],
}

/// Checks the layout against the data. The cost is O(n log n) in the field count n (a
/// hash set for names, one sort for overlaps) and independent of width and height, so a
/// message cannot buy more work than its own size.
fn validate(cloud: &PointCloud2) -> Result<XyzLayout, CloudError> {
    let point_step = cloud.point_step;
    let mut names = std::collections::HashSet::with_capacity(cloud.fields.len());
    let mut extents: Vec<(u64, u64, usize)> = Vec::with_capacity(cloud.fields.len());
    for (i, f) in cloud.fields.iter().enumerate() {
        if !names.insert(f.name.as_str()) {
            return Err(CloudError::DuplicateField(f.name.clone()));
        }
        let size =
            PointField::datatype_size(f.datatype).ok_or_else(|| CloudError::UnknownDatatype {
                name: f.name.clone(),
                datatype: f.datatype,
            })?;
        let start = f.offset as u64;
        let end = start + size as u64 * f.count as u64;
        if end > point_step as u64 {
            return Err(CloudError::FieldPastPointStep {
                name: f.name.clone(),
                start,
                end,
                point_step,
            });
        }
        // A field of count 0 occupies no bytes and cannot overlap anything.
        if end > start {
            extents.push((start, end, i));
        }
    }
    // Sorted by start, any overlap shows between neighbours.
    extents.sort_unstable();
    if let Some(w) = extents.windows(2).find(|w| w[1].0 < w[0].1) {
        let (a, b) = (w[0].2.min(w[1].2), w[0].2.max(w[1].2));
        return Err(CloudError::OverlappingFields {
            a: cloud.fields[a].name.clone(),
            b: cloud.fields[b].name.clone(),
        });
    }
    let mut layout = XyzLayout {
        offsets: [0; 3],
        float64: [false; 3],
    };
    for (axis, name) in ["x", "y", "z"].into_iter().enumerate() {
        let f = cloud
            .fields
            .iter()
            .find(|f| f.name == name)
            .ok_or(CloudError::MissingField(name))?;
        if !(f.datatype == PointField::FLOAT32 || f.datatype == PointField::FLOAT64) || f.count == 0
        {
            return Err(CloudError::UnsupportedCoordinate {
                name: f.name.clone(),
                datatype: f.datatype,
                count: f.count,
            });
        }
        layout.offsets[axis] = f.offset as usize;
        layout.float64[axis] = f.datatype == PointField::FLOAT64;
    }
    let points = cloud.width as u64 * cloud.height as u64;
    if points > 0 && point_step == 0 {
        return Err(CloudError::ZeroPointStep { points });
    }
    if (cloud.row_step as u64) < cloud.width as u64 * point_step as u64 {
        return Err(CloudError::RowStepTooSmall {
            row_step: cloud.row_step,
            width: cloud.width,
            point_step,
        });
    }
    let needed = cloud.row_step as u64 * cloud.height as u64;
    if needed > cloud.data.len() as u64 {
        return Err(CloudError::DataTooShort {
            needed,
            actual: cloud.data.len(),
        });
    }
    Ok(layout)
}

/// The number of points a valid cloud holds (width × height), after the same checks
/// as [`decode_xyz`].
pub fn point_count(cloud: &PointCloud2) -> Result<usize, CloudError> {
    validate(cloud)?;
    Ok(cloud.width as usize * cloud.height as usize)
}

/// Decodes the x, y, z of every point, row by row. Invalid (NaN) points of a non-dense
/// cloud are kept: the refiner drops and counts them.
pub fn decode_xyz(cloud: &PointCloud2) -> Result<Vec<Point3<f32>>, CloudError> {
    let layout = validate(cloud)?;
    let big = cloud.is_bigendian;
    let read = |rec: &[u8], axis: usize| -> f32 {
        let o = layout.offsets[axis];
        if layout.float64[axis] {
            let b: [u8; 8] = rec[o..o + 8].try_into().expect("validated extent");
            (if big {
                f64::from_be_bytes(b)
            } else {
                f64::from_le_bytes(b)
            }) as f32
        } else {
            let b: [u8; 4] = rec[o..o + 4].try_into().expect("validated extent");
            if big {
                f32::from_be_bytes(b)
            } else {
                f32::from_le_bytes(b)
            }
        }
    };
    let (width, step, row_step) = (
        cloud.width as usize,
        cloud.point_step as usize,
        cloud.row_step as usize,
    );
    // With no points the row loop would still walk up to 2^32 empty rows.
    if width == 0 || cloud.height == 0 {
        return Ok(Vec::new());
    }
    let mut out = Vec::with_capacity(width * cloud.height as usize);
    for row in 0..cloud.height as usize {
        let row_bytes = &cloud.data[row * row_step..row * row_step + width * step];
        for rec in row_bytes.chunks_exact(step) {
            out.push(Point3::new(read(rec, 0), read(rec, 1), read(rec, 2)));
        }
    }
    Ok(out)
}

/// How [`encode_xyz_with`] lays the points out; the default is the common
/// `x, y, z` FLOAT32 record of 12 bytes, one row, little endian.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EncodeLayout {
    /// `PointField::FLOAT32` or `PointField::FLOAT64`.
    pub datatype: u8,
    /// Byte offsets of x, y and z within a record.
    pub offsets: [u32; 3],
    /// Record size (≥ the end of every field; the rest is zero padding).
    pub point_step: u32,
    /// Extra zero bytes at the end of each row.
    pub row_padding: u32,
    /// Rows; the points are split evenly (their count must divide by it).
    pub height: u32,
    /// Byte order.
    pub is_bigendian: bool,
}

impl Default for EncodeLayout {
    fn default() -> Self {
        EncodeLayout {
            datatype: PointField::FLOAT32,
            offsets: [0, 4, 8],
            point_step: 12,
            row_padding: 0,
            height: 1,
            is_bigendian: false,
        }
    }
}

/// Encodes points as an unordered FLOAT32 x, y, z cloud (`is_dense` tells whether all
/// points are finite).
pub fn encode_xyz(header: Header, points: &[Point3<f32>]) -> PointCloud2 {
    encode_xyz_with(header, points, &EncodeLayout::default())
        .expect("the default layout is valid for any number of points")
}

/// Why [`encode_xyz_with`] refused a layout.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid PointCloud2 layout: {0}")]
pub struct LayoutError(pub String);

/// Encodes points with an explicit layout (for publishers that need one, and for
/// exercising decoders).
pub fn encode_xyz_with(
    header: Header,
    points: &[Point3<f32>],
    layout: &EncodeLayout,
) -> Result<PointCloud2, LayoutError> {
    let size = match layout.datatype {
        PointField::FLOAT32 => 4u32,
        PointField::FLOAT64 => 8,
        d => {
            return Err(LayoutError(format!(
                "datatype {d} is not FLOAT32 or FLOAT64"
            )))
        }
    };
    if layout.height == 0 || !points.len().is_multiple_of(layout.height as usize) {
        return Err(LayoutError(format!(
            "{} points do not split into {} rows",
            points.len(),
            layout.height
        )));
    }
    let fields: Vec<PointField> = ["x", "y", "z"]
        .iter()
        .zip(layout.offsets)
        .map(|(n, offset)| PointField {
            name: n.to_string(),
            offset,
            datatype: layout.datatype,
            count: 1,
        })
        .collect();
    let width = (points.len() / layout.height as usize) as u32;
    let row_step = width * layout.point_step + layout.row_padding;
    let cloud = PointCloud2 {
        header,
        height: layout.height,
        width,
        fields,
        is_bigendian: layout.is_bigendian,
        point_step: layout.point_step,
        row_step,
        data: Vec::new(),
        is_dense: points
            .iter()
            .all(|p| p.coords.iter().all(|v| v.is_finite())),
    };
    // Check the layout with the decoder's own rules (overlap, extent) before writing.
    let probe = PointCloud2 {
        width: 0,
        height: 0,
        ..cloud.clone()
    };
    validate(&probe).map_err(|e| LayoutError(e.to_string()))?;
    let mut data = vec![0u8; row_step as usize * layout.height as usize];
    for (i, p) in points.iter().enumerate() {
        let (row, col) = (i / width as usize, i % width as usize);
        let base = row * row_step as usize + col * layout.point_step as usize;
        for axis in 0..3 {
            let o = base + layout.offsets[axis] as usize;
            let v = p[axis];
            match (size, layout.is_bigendian) {
                (4, false) => data[o..o + 4].copy_from_slice(&v.to_le_bytes()),
                (4, true) => data[o..o + 4].copy_from_slice(&v.to_be_bytes()),
                (_, false) => data[o..o + 8].copy_from_slice(&(v as f64).to_le_bytes()),
                (_, true) => data[o..o + 8].copy_from_slice(&(v as f64).to_be_bytes()),
            }
        }
    }
    Ok(PointCloud2 { data, ..cloud })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pts() -> Vec<Point3<f32>> {
        (0..6)
            .map(|i| Point3::new(i as f32 * 0.5, -(i as f32), 1.0 + i as f32 * 0.25))
            .collect()
    }

    #[test]
    fn every_layout_round_trips() {
        let p = pts();
        for datatype in [PointField::FLOAT32, PointField::FLOAT64] {
            for is_bigendian in [false, true] {
                let w = if datatype == PointField::FLOAT32 {
                    4
                } else {
                    8
                };
                // z first, then x, padding between and after, padded rows.
                let layout = EncodeLayout {
                    datatype,
                    offsets: [2 * w + 4, 3 * w + 4, 0],
                    point_step: 4 * w + 8,
                    row_padding: 5,
                    height: 2,
                    is_bigendian,
                };
                let c = encode_xyz_with(Header::default(), &p, &layout).unwrap();
                assert_eq!(c.row_step, 3 * c.point_step + 5);
                assert_eq!(decode_xyz(&c).unwrap(), p, "{layout:?}");
            }
        }
    }

    #[test]
    fn nan_points_are_kept_and_not_dense() {
        let mut p = pts();
        p[2].y = f32::NAN;
        let c = encode_xyz(Header::default(), &p);
        assert!(!c.is_dense);
        let d = decode_xyz(&c).unwrap();
        assert!(d[2].y.is_nan());
        assert_eq!(d[3], p[3]);
    }

    #[test]
    fn extra_fields_are_ignored() {
        let mut c = encode_xyz_with(
            Header::default(),
            &pts(),
            &EncodeLayout {
                point_step: 16,
                ..Default::default()
            },
        )
        .unwrap();
        c.fields.insert(
            0,
            PointField {
                name: "rgb".into(),
                offset: 12,
                datatype: PointField::UINT32,
                count: 1,
            },
        );
        assert_eq!(decode_xyz(&c).unwrap(), pts());
    }

    #[test]
    fn corrupt_layouts_are_refused_with_a_reason() {
        let good = encode_xyz(Header::default(), &pts());
        let check = |c: PointCloud2, want: &str| {
            let e = decode_xyz(&c).unwrap_err();
            assert!(e.to_string().contains(want), "{e} should mention {want}");
        };
        let mut c = good.clone();
        c.data.truncate(40);
        check(c, "needs 72 bytes");
        let mut c = good.clone();
        c.width = u32::MAX;
        c.height = u32::MAX;
        c.row_step = u32::MAX;
        check(c, "row_step");
        let mut c = good.clone();
        c.fields[1].offset = 2;
        check(c, "overlap");
        let mut c = good.clone();
        c.fields[2].offset = 10;
        check(c, "past point_step");
        let mut c = good.clone();
        c.fields[2].datatype = PointField::INT16;
        check(c, "FLOAT32");
        let mut c = good.clone();
        c.fields[0].datatype = 42;
        check(c, "undefined datatype");
        let mut c = good.clone();
        c.fields.remove(1);
        check(c, "no field \"y\"");
        let mut c = good.clone();
        c.fields[1].name = "x".into();
        check(c, "more than once");
        let mut c = good.clone();
        c.point_step = 0;
        c.fields.clear();
        check(c, "no field");
        let mut c = good;
        c.row_step = 20;
        check(c, "row_step 20");
    }

    /// Runs `f` on another thread and fails if it takes longer than a generous bound:
    /// the work is bounded by construction, the watchdog only turns a regression into a
    /// failure instead of a hung test run.
    fn within_watchdog<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(f());
        });
        rx.recv_timeout(std::time::Duration::from_secs(20))
            .expect("decoding a hostile cloud did not finish within 20 s")
    }

    #[test]
    fn many_unique_zero_count_fields_are_checked_in_near_linear_time() {
        // Issue 14 item 1: x, y, z plus 200 000 extra fields (unique names, count 0), about
        // 4 MB on the wire; the pairwise checks took minutes.
        let mut c = encode_xyz(Header::default(), &pts());
        c.fields.extend((0..200_000).map(|i| PointField {
            name: format!("pad{i}"),
            offset: 0,
            datatype: PointField::UINT8,
            count: 0,
        }));
        let got = within_watchdog(move || decode_xyz(&c));
        assert_eq!(got.unwrap(), pts());
    }

    #[test]
    fn many_overlapping_or_duplicate_fields_are_refused_quickly() {
        let mut c = encode_xyz_with(
            Header::default(),
            &pts(),
            &EncodeLayout {
                point_step: 200_012,
                ..Default::default()
            },
        )
        .unwrap();
        c.data = vec![0; (c.row_step * c.height) as usize];
        let mut dup = c.clone();
        c.fields.extend((0..200_000).map(|i| PointField {
            name: format!("f{i}"),
            offset: 12 + i,
            datatype: PointField::UINT8,
            count: 1,
        }));
        // The last one reaches into its neighbour.
        c.fields.last_mut().unwrap().datatype = PointField::UINT16;
        c.fields.last_mut().unwrap().offset = 12 + 199_998;
        let e = within_watchdog(move || decode_xyz(&c)).unwrap_err();
        assert!(
            matches!(&e, CloudError::OverlappingFields { a, b } if a == "f199998" && b == "f199999"),
            "{e}"
        );
        dup.fields.extend((0..200_000).map(|i| PointField {
            name: format!("f{}", i % 199_999),
            offset: 12 + i,
            datatype: PointField::UINT8,
            count: 1,
        }));
        let e = within_watchdog(move || decode_xyz(&dup)).unwrap_err();
        assert_eq!(e, CloudError::DuplicateField("f0".into()));
    }

    #[test]
    fn zero_width_with_huge_height_is_empty_at_once() {
        // Issue 14 item 2: width 0, height 2^32-1, row_step 0 walked 2^32 empty rows.
        let mut c = encode_xyz(Header::default(), &[]);
        c.width = 0;
        c.height = u32::MAX;
        c.row_step = 0;
        let clouds: Vec<PointCloud2> = (0..30).map(|_| c.clone()).collect();
        let got = within_watchdog(move || {
            clouds
                .iter()
                .map(|c| decode_xyz(c).map(|p| p.len()))
                .collect::<Vec<_>>()
        });
        assert!(got.iter().all(|r| *r == Ok(0)), "{got:?}");
        assert_eq!(point_count(&c), Ok(0));
    }

    #[test]
    fn huge_claims_are_checked_against_the_data_without_overflow() {
        let good = encode_xyz(Header::default(), &pts());
        let mut c = good.clone();
        c.height = u32::MAX;
        assert!(matches!(decode_xyz(&c), Err(CloudError::DataTooShort { .. })));
        let mut c = good.clone();
        c.width = u32::MAX;
        c.row_step = u32::MAX;
        assert!(matches!(decode_xyz(&c), Err(CloudError::RowStepTooSmall { .. })));
        let mut c = good;
        c.width = 1;
        c.height = u32::MAX;
        c.point_step = 12;
        c.row_step = u32::MAX;
        assert_eq!(
            decode_xyz(&c),
            Err(CloudError::DataTooShort {
                needed: u32::MAX as u64 * u32::MAX as u64,
                actual: 72
            })
        );
    }

    #[test]
    fn encoder_refuses_bad_layouts() {
        let e = encode_xyz_with(
            Header::default(),
            &pts(),
            &EncodeLayout {
                offsets: [0, 2, 8],
                ..Default::default()
            },
        );
        assert!(e.is_err());
        let e = encode_xyz_with(
            Header::default(),
            &pts(),
            &EncodeLayout {
                height: 4,
                ..Default::default()
            },
        );
        assert!(e.is_err());
    }
}
