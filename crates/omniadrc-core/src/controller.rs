//! Module `controller` (being written).
