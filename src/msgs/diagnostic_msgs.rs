//! `diagnostic_msgs`: the `/diagnostics` topic.

use super::std_msgs::{Header, HEADER};
use super::{ros_message, Definition};
use serde::{Deserialize, Serialize};

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct KeyValue {
    /// What is measured.
    pub key: String,
    /// Its value, as text.
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`: the state of one component.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`DiagnosticStatus::OK`], `WARN`, `ERROR` or `STALE`.
    pub level: u8,
    /// The component (`georef_refiner: refinement`).
    pub name: String,
    /// A one-line summary.
    pub message: String,
    /// The hardware the component runs on.
    pub hardware_id: String,
    /// Measurements.
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    /// Working.
    pub const OK: u8 = 0;
    /// Degraded.
    pub const WARN: u8 = 1;
    /// Failing.
    pub const ERROR: u8 = 2;
    /// No recent report.
    pub const STALE: u8 = 3;
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// When the statuses were collected.
    pub header: Header,
    /// The statuses.
    pub status: Vec<DiagnosticStatus>,
}

/// The definition of [`KeyValue`].
pub static KEY_VALUE: Definition = Definition {
    package: "diagnostic_msgs",
    name: "KeyValue",
    text: "string key\nstring value\n",
    deps: &[],
};

/// The definition of [`DiagnosticStatus`].
pub static DIAGNOSTIC_STATUS: Definition = Definition {
    package: "diagnostic_msgs",
    name: "DiagnosticStatus",
    text: "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\n\
           string message\nstring hardware_id\nKeyValue[] values\n",
    deps: &[&KEY_VALUE],
};

/// The definition of [`DiagnosticArray`].
pub static DIAGNOSTIC_ARRAY: Definition = Definition {
    package: "diagnostic_msgs",
    name: "DiagnosticArray",
    text: "std_msgs/Header header\nDiagnosticStatus[] status\n",
    deps: &[&HEADER, &DIAGNOSTIC_STATUS],
};

ros_message!(KeyValue, KEY_VALUE);
ros_message!(DiagnosticStatus, DIAGNOSTIC_STATUS);
ros_message!(DiagnosticArray, DIAGNOSTIC_ARRAY);
