//! hardware (in progress)
