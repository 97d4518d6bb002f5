//! nmea (in progress)
