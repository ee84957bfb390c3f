//! The six REAL275 categories, in the release's class-id order.

use std::fmt;
use std::str::FromStr;

/// An object category of the NOCS/REAL275 benchmark.
///
/// The discriminant is the release's class id (0..5); NOCS files use `index() + 1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Category {
    Bottle = 0,
    Bowl = 1,
    Camera = 2,
    Can = 3,
    Laptop = 4,
    Mug = 5,
}

/// The error for a class name outside the six categories.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown category {0:?} (expected one of bottle, bowl, camera, can, laptop, mug)")]
pub struct UnknownCategory(pub String);

impl Category {
    /// All categories in class-id order.
    pub const ALL: [Category; 6] = [
        Category::Bottle,
        Category::Bowl,
        Category::Camera,
        Category::Can,
        Category::Laptop,
        Category::Mug,
    ];

    /// The release's class id (0 = bottle … 5 = mug).
    pub fn index(self) -> usize {
        self as usize
    }

    /// The category of a release class id, if it is one.
    pub fn from_index(i: usize) -> Option<Category> {
        Self::ALL.get(i).copied()
    }

    /// The lowercase name used in class ids, file names and metrics tables.
    pub fn name(self) -> &'static str {
        match self {
            Category::Bottle => "bottle",
            Category::Bowl => "bowl",
            Category::Camera => "camera",
            Category::Can => "can",
            Category::Laptop => "laptop",
            Category::Mug => "mug",
        }
    }

    /// Whether the category is rotationally symmetric about its y axis.
    ///
    /// Mugs are symmetric only when their handle is not visible; that depends on the
    /// view, so callers handle the mug case themselves.
    pub fn is_y_symmetric(self) -> bool {
        matches!(self, Category::Bottle | Category::Bowl | Category::Can)
    }
}

impl fmt::Display for Category {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Category {
    type Err = UnknownCategory;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let lower = s.trim().to_ascii_lowercase();
        Self::ALL
            .iter()
            .copied()
            .find(|c| c.name() == lower)
            .ok_or_else(|| UnknownCategory(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_is_an_error() {
        for c in Category::ALL {
            assert_eq!(c.name().parse::<Category>().unwrap(), c);
            assert_eq!(Category::from_index(c.index()), Some(c));
        }
        assert_eq!("Mug".parse::<Category>().unwrap(), Category::Mug);
        assert!("teapot".parse::<Category>().is_err());
        assert_eq!(Category::from_index(6), None);
    }
}
