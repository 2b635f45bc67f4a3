//! Module `kinematics` (being written).
