//! Module `observer` (being written).
