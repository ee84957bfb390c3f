//! `XXXX_label.pkl`: the ground truth of one frame, from its pickle.

use nalgebra::{Matrix3, Vector3};

use super::pickle::{self, NdArray, Value};

/// Why a label pickle could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LabelError {
    /// The pickle itself is outside the supported subset or corrupt.
    #[error(transparent)]
    Pickle(#[from] pickle::PickleError),
    /// A required key is missing or has the wrong type or shape.
    #[error("label field {field:?}: {reason}")]
    Field {
        /// The dict key.
        field: &'static str,
        /// What was wrong.
        reason: String,
    },
}

/// One ground-truth instance of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelInstance {
    /// The instance's id in the mask image.
    pub instance_id: i64,
    /// The NOCS class id (1..6).
    pub class_id: i64,
    /// The model's name.
    pub model: String,
    /// Object → camera rotation (columns are the object's axes).
    pub rotation: Matrix3<f64>,
    /// Object centre in the camera frame, metres.
    pub translation: Vector3<f64>,
    /// Metric box size: the normalized model's extent times its scale.
    pub size: Vector3<f64>,
    /// Whether a mug's handle is visible (meaningless for other classes).
    pub handle_visible: bool,
}

/// Decodes a label pickle into its instances, checking every field's shape.
pub fn parse_label(bytes: &[u8]) -> Result<Vec<LabelInstance>, LabelError> {
    let root = pickle::from_slice(bytes)?;
    if !matches!(root, Value::Dict(_)) {
        return Err(LabelError::Field { field: "<root>", reason: format!("a {} instead of a dict", root.kind()) });
    }
    let class_ids = ints(&root, "class_ids")?;
    let n = class_ids.len();
    let instance_ids = ints(&root, "instance_ids")?;
    let models = strings(&root, "model_list")?;
    let size = floats(&root, "size", &[n, 3])?;
    let scales = floats(&root, "scales", &[n])?;
    let rotations = floats(&root, "rotations", &[n, 3, 3])?;
    let translations = floats(&root, "translations", &[n, 3])?;
    let handles = ints(&root, "handle_visibility")?;
    for (field, len) in [("instance_ids", instance_ids.len()), ("model_list", models.len()), ("handle_visibility", handles.len())] {
        if len != n {
            return Err(LabelError::Field { field, reason: format!("{len} entries for {n} class ids") });
        }
    }
    Ok((0..n)
        .map(|i| LabelInstance {
            instance_id: instance_ids[i],
            class_id: class_ids[i],
            model: models[i].clone(),
            rotation: Matrix3::from_row_slice(&rotations[9 * i..9 * i + 9]),
            translation: Vector3::from_row_slice(&translations[3 * i..3 * i + 3]),
            size: Vector3::from_row_slice(&size[3 * i..3 * i + 3]) * scales[i],
            handle_visible: handles[i] != 0,
        })
        .collect())
}

fn field<'a>(root: &'a Value, name: &'static str) -> Result<&'a Value, LabelError> {
    root.get(name).ok_or(LabelError::Field { field: name, reason: "missing".into() })
}

fn wrong(name: &'static str, v: &Value) -> LabelError {
    LabelError::Field { field: name, reason: format!("unexpected {}", v.kind()) }
}

/// A 1-d integer array or a list of ints.
fn ints(root: &Value, name: &'static str) -> Result<Vec<i64>, LabelError> {
    match field(root, name)? {
        Value::Array(a) if a.shape.len() <= 1 => a.to_i64().ok_or_else(|| dtype(name, a)),
        Value::List(items) | Value::Tuple(items) => items
            .iter()
            .map(|v| match v {
                Value::Int(i) => Ok(*i),
                Value::Bool(b) => Ok(i64::from(*b)),
                other => Err(wrong(name, other)),
            })
            .collect(),
        other => Err(wrong(name, other)),
    }
}

fn strings(root: &Value, name: &'static str) -> Result<Vec<String>, LabelError> {
    match field(root, name)? {
        Value::List(items) | Value::Tuple(items) => items
            .iter()
            .map(|v| match v {
                Value::Str(s) => Ok(s.clone()),
                Value::Bytes(b) => Ok(String::from_utf8_lossy(b).into_owned()),
                other => Err(wrong(name, other)),
            })
            .collect(),
        Value::Array(NdArray { data: pickle::ArrayData::Str(s), shape }) if shape.len() == 1 => Ok(s.clone()),
        other => Err(wrong(name, other)),
    }
}

/// A float (or integer) array of exactly `shape`.
fn floats(root: &Value, name: &'static str, shape: &[usize]) -> Result<Vec<f64>, LabelError> {
    match field(root, name)? {
        Value::Array(a) if a.shape == shape => a.to_f64().ok_or_else(|| dtype(name, a)),
        Value::Array(a) => Err(LabelError::Field { field: name, reason: format!("shape {:?}, expected {shape:?}", a.shape) }),
        other => Err(wrong(name, other)),
    }
}

fn dtype(name: &'static str, a: &NdArray) -> LabelError {
    LabelError::Field { field: name, reason: format!("non-numeric array of shape {:?}", a.shape) }
}
