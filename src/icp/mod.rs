//! The ICP baseline (to come).
