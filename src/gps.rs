//! gps (in progress)
