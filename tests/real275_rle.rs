//! COCO RLE decoding against pycocotools: the mini fixture's segmentations and a few
//! masks pycocotools encoded (`tests/python/real275_make_rle.py` wrote the facts).

use georef::real275::depth::read_mask;
use georef::real275::rle::{decode_counts, CocoRle, Counts, Mask, RleError};
use serde::Deserialize;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/real275");
const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/real275_mini");

#[derive(Deserialize)]
struct Entry {
    name: String,
    size: [u32; 2],
    counts: String,
    area: usize,
    bbox: [f64; 4],
    runs: Vec<u64>,
    set_pixels_row_major: usize,
}

fn entries() -> Vec<Entry> {
    serde_json::from_str(&std::fs::read_to_string(format!("{DATA}/rle_pycocotools.json")).unwrap()).unwrap()
}

/// pycocotools' bbox: [x, y, w, h] of the set pixels, zeros when empty.
fn bbox(m: &Mask) -> [f64; 4] {
    let w = m.width as usize;
    let set: Vec<(usize, usize)> = m.pixels.iter().enumerate().filter(|(_, &p)| p).map(|(i, _)| (i % w, i / w)).collect();
    if set.is_empty() {
        return [0.0; 4];
    }
    let (x0, x1) = (set.iter().map(|p| p.0).min().unwrap(), set.iter().map(|p| p.0).max().unwrap());
    let (y0, y1) = (set.iter().map(|p| p.1).min().unwrap(), set.iter().map(|p| p.1).max().unwrap());
    [x0 as f64, y0 as f64, (x1 - x0 + 1) as f64, (y1 - y0 + 1) as f64]
}

#[test]
fn compressed_and_uncompressed_masks_agree_with_pycocotools() {
    let entries = entries();
    assert_eq!(entries.len(), 15 + 4);
    for e in &entries {
        assert_eq!(decode_counts(&e.counts).unwrap(), e.runs, "{}", e.name);
        let compressed = CocoRle { size: e.size, counts: Counts::Compressed(e.counts.clone()) };
        let m = compressed.decode().unwrap();
        assert_eq!((m.height, m.width), (e.size[0], e.size[1]));
        assert_eq!(m.area(), e.area, "{}", e.name);
        assert_eq!(m.area(), e.set_pixels_row_major, "{}", e.name);
        assert_eq!(bbox(&m), e.bbox, "{}", e.name);
        let plain = CocoRle { size: e.size, counts: Counts::Runs(e.runs.clone()) };
        assert_eq!(plain.decode().unwrap(), m, "{}", e.name);
    }
}

#[test]
fn json_segmentations_parse_in_both_encodings() {
    let c: CocoRle = serde_json::from_str(r#"{"size": [2, 3], "counts": [1, 2, 2, 1]}"#).unwrap();
    assert_eq!(c.decode().unwrap().area(), 3);
    let s: CocoRle = serde_json::from_str(r#"{"size": [480, 640], "counts": "Zf4d0\\>0"}"#).unwrap();
    assert!(matches!(s.counts, Counts::Compressed(_)));
}

#[test]
fn fixture_masks_match_the_instance_masks() {
    // Each true detection's mask covers its instance in mask.png with IoU > 0.9; the
    // false positives (the last detection of each frame) overlap no instance.
    let init: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{FIXTURE}/test_init_poses/init_pose_spd_nocs_real.json")).unwrap(),
    )
    .unwrap();
    for (key, dets) in init.as_object().unwrap() {
        let inst = read_mask(format!("{FIXTURE}/REAL/real_test/{key}_mask.png").as_ref()).unwrap();
        let dets = dets.as_array().unwrap();
        for (k, d) in dets.iter().enumerate() {
            let rle: CocoRle = serde_json::from_value(d["segmentation"].clone()).unwrap();
            let m = rle.decode_for(inst.width, inst.height).unwrap();
            let (mut inter, mut area) = ([0usize; 256], [0usize; 256]);
            for (&p, &i) in m.pixels.iter().zip(&inst.ids) {
                area[usize::from(i)] += 1;
                inter[usize::from(i)] += usize::from(p);
            }
            let best = (1..255)
                .filter(|&id| area[id] > 0)
                .map(|id| inter[id] as f64 / (m.area() + area[id] - inter[id]) as f64)
                .fold(0.0, f64::max);
            if k + 1 == dets.len() {
                assert_eq!(best, 0.0, "{key}/{k}");
            } else {
                assert!(best > 0.9, "{key}/{k}: IoU {best}");
            }
        }
    }
}

#[test]
fn a_size_that_disagrees_with_the_image_is_an_error() {
    let e = &entries()[0];
    let rle = CocoRle { size: e.size, counts: Counts::Compressed(e.counts.clone()) };
    let err = rle.decode_for(640, 360).unwrap_err();
    assert_eq!(err, RleError::SizeMismatch { rle_h: 480, rle_w: 640, img_h: 360, img_w: 640 });
    assert_eq!(err.to_string(), "RLE size 480x640 does not match the image's 360x640");
    // Runs that do not add up to the declared size.
    let wrong = CocoRle { size: [480, 600], counts: Counts::Compressed(e.counts.clone()) };
    assert!(matches!(wrong.decode(), Err(RleError::LengthMismatch { .. })));
}
