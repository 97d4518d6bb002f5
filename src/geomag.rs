//! geomag (in progress)
