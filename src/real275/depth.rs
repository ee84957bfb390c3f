//! Depth and instance-mask PNGs of the NOCS layout.

use std::path::Path;

use image::DynamicImage;

/// The value of the 3-channel encoding that means "no reading".
const ENCODED_NONE: u16 = 32001;

/// Why an image could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// The file is missing, unreadable or not a valid PNG.
    #[error("{path}: {source}")]
    Decode {
        /// The file.
        path: String,
        /// The decoder's reason.
        source: image::ImageError,
    },
    /// A pixel format the NOCS tooling does not produce.
    #[error("{path}: unsupported {what} pixel format {format:?}")]
    Format {
        /// The file.
        path: String,
        /// `depth` or `mask`.
        what: &'static str,
        /// The decoded colour type.
        format: image::ColorType,
    },
}

/// A depth image in millimetres, row-major; 0 means no reading.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DepthImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height` depths in millimetres (index `v * width + u`).
    pub mm: Vec<u16>,
}

/// An instance-id image, row-major; 255 is background.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InstanceMask {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height` instance ids (index `v * width + u`).
    pub ids: Vec<u8>,
}

fn open(path: &Path) -> Result<DynamicImage, ImageError> {
    let decode = |source| ImageError::Decode { path: path.display().to_string(), source };
    image::ImageReader::open(path)
        .map_err(|e| decode(image::ImageError::IoError(e)))?
        .with_guessed_format()
        .map_err(|e| decode(image::ImageError::IoError(e)))?
        .decode()
        .map_err(decode)
}

/// Reads `XXXX_depth.png`: 16-bit grey in millimetres, or the NOCS 3-channel
/// encoding.
///
/// The encoding is the one the NOCS `load_depth` decodes: OpenCV reads the file as
/// BGR and computes `channel[1] * 256 + channel[2]`, i.e. green is the high byte and
/// red (the file's first channel) the low byte; 32001 means no reading.
pub fn read_depth(path: &Path) -> Result<DepthImage, ImageError> {
    let img = open(path)?;
    let (width, height) = (img.width(), img.height());
    let mm = match img {
        DynamicImage::ImageLuma16(g) => g.into_raw(),
        DynamicImage::ImageRgb8(rgb) => rgb.pixels().map(|p| encoded_depth(p.0[0], p.0[1])).collect(),
        DynamicImage::ImageRgba8(rgba) => rgba.pixels().map(|p| encoded_depth(p.0[0], p.0[1])).collect(),
        other => {
            return Err(ImageError::Format { path: path.display().to_string(), what: "depth", format: other.color() })
        }
    };
    Ok(DepthImage { width, height, mm })
}

/// One pixel of the 3-channel encoding: red is the low byte, green the high one.
fn encoded_depth(red: u8, green: u8) -> u16 {
    let d = u16::from(green) * 256 + u16::from(red);
    if d == ENCODED_NONE { 0 } else { d }
}

/// Reads `XXXX_mask.png`: 8-bit instance ids (a 3-channel file uses its red channel,
/// as the object-deformnet tooling does with OpenCV's channel 2).
pub fn read_mask(path: &Path) -> Result<InstanceMask, ImageError> {
    let img = open(path)?;
    let (width, height) = (img.width(), img.height());
    let ids = match img {
        DynamicImage::ImageLuma8(g) => g.into_raw(),
        DynamicImage::ImageRgb8(rgb) => rgb.pixels().map(|p| p.0[0]).collect(),
        DynamicImage::ImageRgba8(rgba) => rgba.pixels().map(|p| p.0[0]).collect(),
        other => {
            return Err(ImageError::Format { path: path.display().to_string(), what: "mask", format: other.color() })
        }
    };
    Ok(InstanceMask { width, height, ids })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoded_depth_matches_nocs_load_depth() {
        // green 0x04, red 0xd2 → 0x04d2 = 1234 mm
        assert_eq!(encoded_depth(0xd2, 0x04), 1234);
        // 32001 = 0x7d01: green 0x7d, red 0x01 → no reading
        assert_eq!(encoded_depth(0x01, 0x7d), 0);
    }

    #[test]
    fn three_channel_depth_and_mask_files_decode() {
        let dir = tempfile::tempdir().unwrap();
        let depth = dir.path().join("d.png");
        let mut img = image::RgbImage::new(3, 2);
        img.put_pixel(0, 0, image::Rgb([0xd2, 0x04, 0x99]));
        img.put_pixel(2, 1, image::Rgb([0x01, 0x7d, 0x00]));
        img.put_pixel(1, 1, image::Rgb([0x00, 0x01, 0x00]));
        img.save(&depth).unwrap();
        let d = read_depth(&depth).unwrap();
        assert_eq!((d.width, d.height), (3, 2));
        assert_eq!(d.mm, vec![1234, 0, 0, 0, 256, 0]);

        let grey = dir.path().join("g.png");
        image::GrayImage::from_raw(2, 1, vec![255, 3]).unwrap().save(&grey).unwrap();
        assert_eq!(read_mask(&grey).unwrap().ids, vec![255, 3]);
        assert!(matches!(read_depth(&grey), Err(ImageError::Format { what: "depth", .. })));
    }

    #[test]
    fn missing_and_corrupt_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let missing = read_depth(&dir.path().join("none.png")).unwrap_err();
        assert!(missing.to_string().contains("none.png"), "{missing}");
        let bad = dir.path().join("bad.png");
        std::fs::write(&bad, b"\x89PNG\r\n\x1a\n garbage").unwrap();
        assert!(matches!(read_depth(&bad), Err(ImageError::Decode { .. })));
    }
}
