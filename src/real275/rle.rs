//! COCO run-length encoded masks, as pycocotools writes them.
//!
//! Runs alternate background/foreground starting with background, over the pixels in
//! column-major order (down each column, then the next column). The compressed form
//! packs each run length into 5-bit groups offset by ASCII 48, with runs from the third
//! on stored as the difference to the run two places earlier.

use serde::Deserialize;

/// Why a mask could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RleError {
    /// A character outside the 64-symbol alphabet, or a group left unfinished.
    #[error("bad compressed RLE string at character {0}")]
    BadString(usize),
    /// A run decoded to a negative length.
    #[error("negative run length {value} (run {index})")]
    NegativeRun {
        /// Which run.
        index: usize,
        /// Its decoded length.
        value: i64,
    },
    /// The runs do not cover the mask's `size` exactly.
    #[error("RLE runs cover {covered} pixels, its size {height}x{width} has {expected}")]
    LengthMismatch {
        /// Sum of the run lengths.
        covered: u64,
        /// `height * width`.
        expected: u64,
        /// The declared height.
        height: u32,
        /// The declared width.
        width: u32,
    },
    /// The declared size is beyond any camera image, so it is refused before allocating.
    #[error("RLE size {height}x{width} exceeds {MAX_PIXELS} pixels")]
    TooLarge {
        /// The declared height.
        height: u32,
        /// The declared width.
        width: u32,
    },
    /// The mask's declared size is not the image's.
    #[error("RLE size {rle_h}x{rle_w} does not match the image's {img_h}x{img_w}")]
    SizeMismatch {
        /// The mask's height.
        rle_h: u32,
        /// The mask's width.
        rle_w: u32,
        /// The image's height.
        img_h: u32,
        /// The image's width.
        img_w: u32,
    },
}

/// The largest mask decoded (8192 x 8192 pixels).
pub const MAX_PIXELS: u64 = 1 << 26;

/// A COCO segmentation as it appears in JSON: `{"size": [h, w], "counts": ...}`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CocoRle {
    /// `[height, width]`.
    pub size: [u32; 2],
    /// The runs, compressed or as a plain list.
    pub counts: Counts,
}

/// The two encodings of the runs.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum Counts {
    /// pycocotools' compressed string.
    Compressed(String),
    /// The uncompressed list of run lengths.
    Runs(Vec<u64>),
}

/// A decoded binary mask, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `height * width` flags, row-major (index `v * width + u`).
    pub pixels: Vec<bool>,
}

impl Mask {
    /// The number of set pixels (pycocotools' `area`).
    pub fn area(&self) -> usize {
        self.pixels.iter().filter(|&&p| p).count()
    }
}

/// Decodes pycocotools' compressed counts string into run lengths.
pub fn decode_counts(s: &str) -> Result<Vec<u64>, RleError> {
    let bytes = s.as_bytes();
    let mut runs: Vec<i64> = Vec::with_capacity(bytes.len());
    let mut p = 0;
    while p < bytes.len() {
        let mut x: i64 = 0;
        let mut k = 0u32;
        loop {
            let c = match bytes.get(p) {
                Some(&b) if (48..48 + 64).contains(&b) => i64::from(b - 48),
                _ => return Err(RleError::BadString(p)),
            };
            // 13 groups of 5 bits fill an i64; more means the string is corrupt.
            if k > 12 {
                return Err(RleError::BadString(p));
            }
            x |= (c & 0x1f) << (5 * k);
            p += 1;
            k += 1;
            if c & 0x20 == 0 {
                if c & 0x10 != 0 && k < 13 {
                    x |= -1i64 << (5 * k);
                }
                break;
            }
        }
        if runs.len() > 2 {
            x = x.checked_add(runs[runs.len() - 2]).ok_or(RleError::BadString(p))?;
        }
        runs.push(x);
    }
    runs.iter()
        .enumerate()
        .map(|(index, &value)| u64::try_from(value).map_err(|_| RleError::NegativeRun { index, value }))
        .collect()
}

impl CocoRle {
    /// Decodes the mask, checking that its runs cover its declared size exactly.
    pub fn decode(&self) -> Result<Mask, RleError> {
        let [height, width] = self.size;
        let runs = match &self.counts {
            Counts::Compressed(s) => decode_counts(s)?,
            Counts::Runs(r) => r.clone(),
        };
        let expected = u64::from(height) * u64::from(width);
        if expected > MAX_PIXELS {
            return Err(RleError::TooLarge { height, width });
        }
        let covered = runs.iter().try_fold(0u64, |a, &r| a.checked_add(r)).unwrap_or(u64::MAX);
        if covered != expected {
            return Err(RleError::LengthMismatch { covered, expected, height, width });
        }
        let (h, w) = (height as usize, width as usize);
        let mut pixels = vec![false; h * w];
        let mut i = 0usize;
        for (n, &run) in runs.iter().enumerate() {
            let run = run as usize;
            if n % 2 == 1 {
                for j in i..i + run {
                    // Column-major index j is row j % h of column j / h.
                    pixels[(j % h) * w + j / h] = true;
                }
            }
            i += run;
        }
        Ok(Mask { height, width, pixels })
    }

    /// Decodes the mask for an image of `width` x `height`, which its size must match.
    pub fn decode_for(&self, width: u32, height: u32) -> Result<Mask, RleError> {
        let [rle_h, rle_w] = self.size;
        if (rle_h, rle_w) != (height, width) {
            return Err(RleError::SizeMismatch { rle_h, rle_w, img_h: height, img_w: width });
        }
        self.decode()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// pycocotools' encoder, written independently from the decoder, for round trips.
    fn encode_counts(runs: &[i64]) -> String {
        let mut out = String::new();
        for (i, &r) in runs.iter().enumerate() {
            let mut x = if i > 2 { r - runs[i - 2] } else { r };
            loop {
                let mut c = x & 0x1f;
                x >>= 5;
                let more = if c & 0x10 != 0 { x != -1 } else { x != 0 };
                if more {
                    c |= 0x20;
                }
                out.push((c as u8 + 48) as char);
                if !more {
                    break;
                }
            }
        }
        out
    }

    #[test]
    fn compressed_round_trip_with_negative_deltas() {
        let runs = [5i64, 3, 1000, 2, 7, 40000, 1, 0, 12];
        let s = encode_counts(&runs);
        assert_eq!(decode_counts(&s).unwrap(), runs.iter().map(|&r| r as u64).collect::<Vec<_>>());
    }

    #[test]
    fn runs_are_column_major() {
        // 2x3 mask; column-major order (r0c0, r1c0, r0c1, r1c1, r0c2, r1c2):
        // 0 1 | 1 0 | 0 1  → runs 1,2,2,1
        let rle = CocoRle { size: [2, 3], counts: Counts::Runs(vec![1, 2, 2, 1]) };
        let m = rle.decode().unwrap();
        assert_eq!(m.pixels, vec![false, true, false, true, false, true]);
        assert_eq!(m.area(), 3);
        let c = CocoRle { size: [2, 3], counts: Counts::Compressed(encode_counts(&[1, 2, 2, 1])) };
        assert_eq!(c.decode().unwrap(), m);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let short = CocoRle { size: [2, 3], counts: Counts::Runs(vec![1, 2]) };
        assert!(matches!(short.decode(), Err(RleError::LengthMismatch { covered: 3, expected: 6, .. })));
        let huge = CocoRle { size: [1 << 20, 1 << 20], counts: Counts::Runs(vec![1 << 40]) };
        assert_eq!(huge.decode().unwrap_err(), RleError::TooLarge { height: 1 << 20, width: 1 << 20 });
        assert_eq!(decode_counts("ab~").unwrap_err(), RleError::BadString(2));
        assert_eq!(decode_counts("1i").unwrap_err(), RleError::BadString(2), "unfinished group");
        let wrong = CocoRle { size: [480, 640], counts: Counts::Runs(vec![480 * 640]) };
        assert!(matches!(wrong.decode_for(640, 400), Err(RleError::SizeMismatch { .. })));
        // A delta that makes a run negative.
        let neg = decode_counts(&encode_counts(&[1, 5, 1, -3]));
        assert_eq!(neg.unwrap_err(), RleError::NegativeRun { index: 3, value: -3 });
    }
}
