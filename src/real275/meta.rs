//! `XXXX_meta.txt`: one `instance_id class_id model_name` per line.

use crate::geometry::Category;

/// One line of a meta file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetaEntry {
    /// The instance's id in the mask image.
    pub instance_id: u32,
    /// The NOCS class id (1..6 = bottle … mug; 0 is background in some releases).
    pub class_id: u32,
    /// The model's name, e.g. `bowl_shengjun_norm`.
    pub model: String,
}

impl MetaEntry {
    /// The category of the class id, when it is one of the six.
    pub fn category(&self) -> Option<Category> {
        (self.class_id as usize).checked_sub(1).and_then(Category::from_index)
    }
}

/// Why a meta file could not be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}: {reason}")]
pub struct MetaError {
    /// 1-based line number.
    pub line: usize,
    /// What was wrong.
    pub reason: String,
}

/// Parses a meta file's text; blank lines are ignored.
pub fn parse_meta(text: &str) -> Result<Vec<MetaEntry>, MetaError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let err = |reason: String| MetaError { line: i + 1, reason };
        let fields: Vec<&str> = raw.split_whitespace().collect();
        match fields.as_slice() {
            [] => continue,
            [inst, class, model] => {
                let instance_id = inst.parse().map_err(|_| err(format!("instance id {inst:?} is not a number")))?;
                let class_id = class.parse().map_err(|_| err(format!("class id {class:?} is not a number")))?;
                out.push(MetaEntry { instance_id, class_id, model: (*model).to_string() });
            }
            _ => return Err(err(format!("expected `instance_id class_id model_name`, got {raw:?}"))),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lines_and_rejects_garbage() {
        let m = parse_meta("1 2 bowl_a\n\n9 6 mug_b\n").unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!(m[1], MetaEntry { instance_id: 9, class_id: 6, model: "mug_b".into() });
        assert_eq!(m[1].category(), Some(Category::Mug));
        assert_eq!(MetaEntry { instance_id: 1, class_id: 0, model: String::new() }.category(), None);
        assert_eq!(parse_meta("1 2\n").unwrap_err().line, 1);
        assert!(parse_meta("1 2 a\nx 2 b\n").unwrap_err().reason.contains("\"x\""));
    }
}
