//! drivers (in progress)
