//! recording (in progress)
