//! linein (in progress)
